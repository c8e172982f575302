"""Train the neural renderer (paper Sec. 3.1): a U-Net refines I_orig against the captured frames.

Per step, on a random batch of training pairs (``RenderPairs``), each pair moved by the same
random scale, rotation and translation (I_orig, captured frame and plate together; zeros outside):

    E = w_vgg E_vgg(I_out, captured) + w_adv(step) E_adv + w_pri E_pri(F; M_e, M_d)
        + w_bin(step) E_bin(F) + w_reg |I_corr| + w_clear E_clear(F; M_d)

with I_out = alpha I_orig + beta I_corr + gamma I_backg, F = alpha + beta, M the raster mask,
and w_adv, w_bin ramped in from ``ramp_start`` to ``ramp_end``. The patch discriminator is
conditional (pix2pix): it sees I_orig beside the real or generated frame, and takes one
least-squares step per generator step once w_adv > 0.

A run directory holds the checkpoint ``last`` (weights, optimizer, schedule and RNG states: a
killed run resumes bit-exact) and ``losses.png``. At every checkpoint a fixed set of validation
frames is scored (PSNR of I_out, matte IoU, and the haze: the mean F off the dilated raster
mask, which the IoU's threshold hides); the full evaluation is
``training/evaluate/render_eval.py``. The weights of the best validation PSNR so far are kept
as ``best`` (weights and meta only): ``avatar build`` ships those. On a capture whose frames
the raster is far from, the adversarial term's ramp can cost more than the 500 steps after it
win back (docs/renderer.md, "The kept checkpoint").
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from training.checkpoints import (
    CheckpointError,
    has_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from training.configs import RendererTrainConfig, config_from_dict, to_dict
from training.data.dataset import CaptureDataset
from training.data.render_pairs import RenderPairs
from training.models.patch_discriminator import PatchDiscriminator, lsgan_d_loss, lsgan_g_loss
from training.models.renderer_unet import NeuralRenderer, composite, foreground
from training.plots import plot_history
from training.render_losses import (
    background_clear,
    binarization,
    eroded_dilated,
    mask_prior,
    perceptual_loss,
    ramped,
)
from training.step_loop import bf16_autocast, gan_state, resume_gan, run_steps, use_bf16

CHECKPOINT = "last"
#: The weights of the best validation PSNR so far (``RendererTrainer.save``).
BEST = "best"
LOSS_TERMS = ("perc", "adv_g", "pri", "bin", "reg", "clear", "adv_d")
VAL_METRICS = ("psnr", "iou", "haze")
_RESUME_FREE = ("log_every", "checkpoint_every", "steps")


def build_renderer(config: RendererTrainConfig) -> NeuralRenderer:
    """A fresh renderer seeded by ``config.seed``."""
    torch.manual_seed(config.seed)
    return NeuralRenderer(**to_dict(config.net))


def load_renderer(directory: str | Path, name: str = CHECKPOINT
                  ) -> tuple[NeuralRenderer, dict[str, Any]]:
    """A trained renderer from its checkpoint, in eval mode (fp16 weights load into fp32)."""
    weights, meta, _ = load_checkpoint(directory, name)
    net = {k[4:]: v.float() for k, v in weights.items() if k.startswith("net.")}
    if meta.get("model") != "NeuralRenderer" or not net:
        raise CheckpointError(f"{Path(directory) / name} is not a neural-renderer checkpoint")
    config = config_from_dict(RendererTrainConfig, meta["config"])
    model = NeuralRenderer(**to_dict(config.net))
    model.load_state_dict(net)
    return model.eval(), meta


def to_tensor(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, C) uint8 -> (B, C, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.array(images, copy=True)).permute(0, 3, 1, 2).float() / 255.0


def augment(x: torch.Tensor, config: RendererTrainConfig, gen: torch.Generator) -> torch.Tensor:
    """One random similarity transform per sample of the stacked channels (B, C, H, W);
    bilinear, zeros outside the frame."""
    b = x.shape[0]
    u = torch.rand(b, 4, generator=gen) * 2.0 - 1.0
    s = 1.0 + config.aug_scale * u[:, 0]
    a = torch.deg2rad(config.aug_rotate_deg * u[:, 1])
    t = 2.0 * config.aug_translate * u[:, 2:]
    theta = torch.stack([torch.stack([torch.cos(a), -torch.sin(a), t[:, 0]], 1),
                         torch.stack([torch.sin(a), torch.cos(a), t[:, 1]], 1)], 1)
    theta = theta / s[:, None, None]
    theta[:, :, 2] = t
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class RendererTrainer:
    """Trains one renderer; ``run()`` goes from the current step to ``config.steps``.

    Args:
        config: the run's settings.
        train, val: the pairs to train on and to score at checkpoints.
        out_dir: the run directory.
        data_hash: the dataset's content hash, for the meta.

    ``val_frames`` validation pairs, evenly spaced, are scored at every checkpoint against
    their ground-truth masks (read once here; evaluation only).
    """

    def __init__(self, config: RendererTrainConfig, train: RenderPairs, val: RenderPairs,
                 out_dir: Path, data_hash: str) -> None:
        self.config, self.train, self.val = config, train, val
        self.out_dir, self.data_hash = Path(out_dir), data_hash
        self.model = build_renderer(config)
        self.disc = PatchDiscriminator(6, config.disc_channels)
        self.perc = perceptual_loss(config.vgg_weights or None)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=config.disc_lr, betas=(0.5, 0.999))
        self.sched = torch.optim.lr_scheduler.StepLR(self.opt, config.decay_every, config.gamma)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.step, self.train_s = 0, 0.0
        self.best_psnr = -math.inf
        """The validation PSNR of ``best``, the checkpoint of the best so far."""
        self.history: dict[str, list[float]] = {"step": [], **{k: [] for k in LOSS_TERMS}}
        self.val_history: dict[str, list[float]] = {"step": [], **{k: [] for k in VAL_METRICS}}
        n = min(config.val_frames, len(val))
        self.val_rows = np.linspace(0, len(val) - 1, n).round().astype(int)
        self.val_masks = val.true_masks(self.val_rows)
        size = self.size = int(train.sources[0][0].shape[1])
        self.erode = max(1, round(config.erode_px * size / 256))
        self.dilate = max(1, round(config.dilate_px * size / 256))
        self.bf16 = use_bf16(config.autocast_bf16)
        if self.bf16:
            self.model.bf16 = True
            self.model.to(memory_format=torch.channels_last)
            self.disc.to(memory_format=torch.channels_last)

    def _autocast(self):
        return bf16_autocast(self.bf16)

    def resume(self) -> bool:
        """Load the checkpoint in ``out_dir`` if there is one; True when it did. A run saved
        before ``best`` was kept starts it from the resumed weights."""
        resumed = resume_gan(self, "net", CHECKPOINT,
                             lambda c: to_dict(config_from_dict(RendererTrainConfig, c)),
                             _RESUME_FREE)  # fmt: skip
        for hist, keys in ((self.history, LOSS_TERMS), (self.val_history, VAL_METRICS)):
            for k in keys:  # a run saved before the term or metric: NaN where unrecorded
                hist.setdefault(k, [math.nan] * len(hist["step"]))
        if resumed and has_checkpoint(self.out_dir, BEST):
            self.best_psnr = load_checkpoint(self.out_dir, BEST)[1]["metrics"]["psnr"]
        elif resumed and self.val_history["step"]:
            v = self.val_history
            self._keep_best({k: v[k][-1] for k in v if k != "step"})
        return resumed

    def batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(I_orig RGBA, captured RGB, plate RGB) of a random augmented batch, NCHW in [0, 1]."""
        c = self.config
        rows = torch.randint(len(self.train), (c.batch,), generator=self.gen).numpy()
        iorig, frames, plates = (to_tensor(a) for a in self.train.get(rows))
        x = augment(torch.cat([iorig, frames, plates], 1), c, self.gen)
        rgba = torch.cat([x[:, :3], (x[:, 3:4] > 0.5).float()], 1)
        return rgba, x[:, 4:7], x[:, 7:10]

    def _d_input(self, cond: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        x = torch.cat([cond, image], 1)
        return x.contiguous(memory_format=torch.channels_last) if self.bf16 else x

    def train_step(self) -> dict[str, float]:
        """One generator step (and one discriminator step once w_adv > 0)."""
        c = self.config
        rgba, target, plate = self.batch()
        w_adv = ramped(self.step, c.w_adv, c.ramp_start, c.ramp_end)
        w_bin = ramped(self.step, c.w_bin, c.ramp_start, c.ramp_end)
        m_e, m_d = eroded_dilated(rgba[:, 3:4], self.erode, self.dilate)
        self.model.train()
        out = self.model(rgba)  # the U-Net body in bf16 when configured, the rest fp32
        i_out = composite(out, plate)
        f = foreground(out)
        perc = self.perc(i_out, target)
        pri, binar, clear = mask_prior(f, m_e, m_d), binarization(f), background_clear(f, m_d)
        if self.model.head == "weights":
            reg = out["i_corr_raw"].abs().mean()
        else:  # the direct head's colour is not a correction: regularize its change
            reg = 2.0 * (out["i_corr"] - out["i_in"]).abs().mean()
        loss = c.w_vgg * perc + c.w_pri * pri + w_bin * binar + c.w_reg * reg + c.w_clear * clear
        adv_g = torch.zeros(())
        if w_adv > 0:
            with self._autocast():
                adv_g = lsgan_g_loss(self.disc(self._d_input(out["i_in"], i_out)).float())
            loss = loss + w_adv * adv_g
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.sched.step()
        adv_d = torch.zeros(())
        if w_adv > 0:
            cond = out["i_in"].detach()
            with self._autocast():
                adv_d = lsgan_d_loss(self.disc(self._d_input(cond, target)).float(),
                                     self.disc(self._d_input(cond, i_out.detach())).float())
            self.opt_d.zero_grad(set_to_none=True)
            adv_d.backward()
            self.opt_d.step()
        self.step += 1
        return {"perc": perc.item(), "adv_g": adv_g.item(), "pri": pri.item(),
                "bin": binar.item(), "reg": reg.item(), "clear": clear.item(),
                "adv_d": adv_d.item()}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """PSNR (dB) of I_out against the captured frames, matte IoU (F > 0.5) and the haze
        (mean F off the raster mask dilated as for E_pri) on the fixed validation frames."""
        self.model.eval()
        se, inter, union, haze, off = [], 0.0, 0.0, 0.0, 0.0
        for i in range(0, len(self.val_rows), 8):
            rows = self.val_rows[i:i + 8]
            iorig, frames, plates = (to_tensor(a) for a in self.val.get(rows))
            out = self.model(iorig)
            i_out = composite(out, plates).clamp(0, 1)
            se += (i_out - frames).square().mean(dim=(1, 2, 3)).tolist()
            f = foreground(out)
            outside = 1.0 - eroded_dilated((iorig[:, 3:4] > 0.5).float(), 0, self.dilate)[1]
            haze += float((f * outside).sum())
            off += float(outside.sum())
            fg = f[:, 0] > 0.5
            true = torch.from_numpy(self.val_masks[i:i + 8])
            inter += float((fg & true).sum())
            union += float((fg | true).sum())
        psnr = float(np.mean([10 * math.log10(1.0 / max(e, 1e-10)) for e in se]))
        return {"psnr": psnr, "iou": inter / max(union, 1.0), "haze": haze / max(off, 1.0)}

    def save(self, metrics: dict[str, float]) -> None:
        """Write ``best`` where the validation PSNR is the best so far (first: a run killed
        between the two resumes from the older ``last``), the checkpoint, and the loss-curve
        picture."""
        if metrics["psnr"] > self.best_psnr:
            self._keep_best(metrics)
        weights, state = gan_state(self, "net")
        save_checkpoint(self.out_dir, CHECKPOINT, weights, self.meta(metrics), train_state=state)
        plot_history(self.history, self.out_dir / "losses.png", "renderer: training losses")
        plot_history(self.val_history, self.out_dir / "validation.png",
                     "renderer: validation PSNR (dB) and matte IoU")

    def _keep_best(self, metrics: dict[str, float]) -> None:
        weights = {f"net.{k}": v for k, v in self.model.state_dict().items()}
        meta = {k: v for k, v in self.meta(metrics).items() if k != "history"}
        save_checkpoint(self.out_dir, BEST, weights, meta)
        self.best_psnr = metrics["psnr"]

    def meta(self, metrics: dict[str, float]) -> dict[str, Any]:
        """The checkpoint meta (also what the artifacts carry)."""
        return {
            "model": "NeuralRenderer", "config": to_dict(self.config), "data_hash": self.data_hash,
            "perceptual": self.perc.name, "size": self.size, "step": self.step,
            "train_s": round(self.train_s, 1), "bf16": self.bf16,
            "metrics": metrics, "history": self.history, "val_history": self.val_history,
            "n_train": len(self.train), "n_val": len(self.val),
        }  # fmt: skip

    def run(self, *, progress: bool = True) -> dict[str, float]:
        """Train to ``config.steps``; returns the last validation metrics."""
        c = self.config
        return run_steps(self, steps=c.steps, log_every=c.log_every,
                         checkpoint_every=c.checkpoint_every, terms=LOSS_TERMS, name="renderer",
                         shown=("perc",), progress=progress)


def split_pairs(pairs: str | Path, ds: CaptureDataset, config: RendererTrainConfig
                ) -> tuple[RenderPairs, RenderPairs]:
    """(train, validation) pairs: the dataset's split over the training cameras (all, or all
    but ``holdout_camera``)."""
    cams = [c for c in ds.cameras if c != config.holdout_camera]
    if config.holdout_camera and config.holdout_camera not in ds.cameras:
        raise KeyError(f"holdout camera {config.holdout_camera!r} is not one of {list(ds.cameras)}")
    train_ranges, val_ranges = ds.split()
    return RenderPairs(pairs, ds, train_ranges, cams), RenderPairs(pairs, ds, val_ranges, cams)


def train_renderer(data: str | Path, pairs: str | Path, out: str | Path,
                   config: RendererTrainConfig, *, fresh: bool = False,
                   progress: bool = True) -> dict[str, float]:
    """Train (or resume) a renderer run; returns its validation metrics."""
    ds = CaptureDataset(data)
    out = Path(out)
    if fresh:
        for f in [*out.glob(f"{CHECKPOINT}.*"), *out.glob(f"{BEST}.*")]:
            f.unlink()
    train, val = split_pairs(pairs, ds, config)
    trainer = RendererTrainer(config, train, val, out, ds.content_hash)
    trainer.resume()
    return trainer.run(progress=progress)
