"""Train the face model (paper Sec. 3): one ``FaceVAE`` per region against a patch discriminator.

Per step, on a random batch of training frames: the VAE reconstructs the texture (at its
working size) and its own blendshape weights from a sampled z; the loss is

    w_l1 * L1(tex) + w_b * MSE(b_owned) + w_kl * KL + w_adv(step) * LSGAN_G(D(tex_hat))

and the discriminator takes one least-squares step on real vs reconstructed textures whenever
w_adv(step) > 0 (it is 0 for the first ``adv_start`` of the run and ramps in over 10%).

A run directory holds one folder per region with the checkpoint ``last`` (``checkpoints.py``;
saved every ``checkpoint_every`` steps and at the end, with the optimizer and RNG states, so a
killed run resumes where it stopped) and ``losses.png``. Validation L1 and b RMSE at the working
size are logged at every checkpoint; the full evaluation is ``training/evaluate/face_eval.py``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from avatar_runtime.render.head import HeadModel
from training.checkpoints import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from training.configs import FaceTrainConfig, face_config_from_dict, to_dict
from training.data.dataset import CaptureDataset
from training.data.face_frames import RegionFrames, load_region
from training.models.face_vae import REGIONS, FaceVAE, b_owners, kl_divergence, working_shape
from training.models.patch_discriminator import PatchDiscriminator, lsgan_d_loss, lsgan_g_loss
from training.step_loop import bf16_autocast, gan_state, resume_gan, run_steps, use_bf16

CHECKPOINT = "last"
LOSS_TERMS = ("l1", "b_mse", "kl", "adv_g", "adv_d")
_RESUME_FREE = ("log_every", "checkpoint_every")


def adv_weight(config: FaceTrainConfig, step: int) -> float:
    """w_adv at ``step``: 0 before ``adv_start * steps``, then a linear ramp over 10% of steps."""
    start = config.adv_start * config.steps
    ramp = max(1.0, 0.1 * config.steps)
    return config.w_adv * min(1.0, max(0.0, (step - start) / ramp))


def tex_shapes(ds: CaptureDataset) -> dict[str, tuple[int, int]]:
    """Region -> (h, w) of its atlas rectangle, from the dataset manifest."""
    m = ds.manifest
    return {"mouth": tuple(m["mouth_shape"]), "eyes": tuple(m["eyes_shape"])}


def build_model(
    config: FaceTrainConfig, tex_shape: tuple[int, int], b_owned: tuple[bool, ...]
) -> FaceVAE:
    """A fresh ``FaceVAE`` seeded by ``config.seed``."""
    torch.manual_seed(config.seed)
    return FaceVAE(config.model, tex_shape, b_owned)


def load_face_model(directory: str | Path, name: str = CHECKPOINT) -> tuple[FaceVAE, dict]:
    """Rebuild a trained region model from its checkpoint; returns (model in eval mode, meta).
    fp16 weights (committed artifacts) load into the fp32 model."""
    weights, meta, _ = load_checkpoint(directory, name)
    vae = {k.removeprefix("vae."): v.float() for k, v in weights.items() if k.startswith("vae.")}
    if not vae or "tex_shape" not in meta or "b_owned" not in meta:
        raise CheckpointError(f"{Path(directory) / name} is not a face-model checkpoint")
    config = face_config_from_dict(meta["config"])
    model = FaceVAE(config.model, tuple(meta["tex_shape"]), tuple(meta["b_owned"]))
    model.load_state_dict(vae)
    return model.eval(), meta


class RegionTrainer:
    """Trains one region; ``run()`` goes from the current step (0, or the checkpoint's) to
    ``config.steps``.

    Args:
        config: the run's settings.
        region: "mouth" or "eyes".
        train, val: the region's frames at the working size (``load_region``).
        tex_shape: (h, w) of the full atlas rectangle.
        b_owned: the weights this region owns (``b_owners``).
        out_dir: the region's folder in the run directory.
        data_hash: the dataset's content hash, for the meta.
    """

    def __init__(
        self,
        config: FaceTrainConfig,
        region: str,
        train: RegionFrames,
        val: RegionFrames,
        tex_shape: tuple[int, int],
        b_owned: tuple[bool, ...],
        out_dir: Path,
        data_hash: str,
    ) -> None:
        self.config, self.region, self.train, self.val = config, region, train, val
        self.out_dir, self.data_hash = out_dir, data_hash
        self.tex_shape, self.b_owned = tex_shape, b_owned
        self.model = build_model(config, tex_shape, b_owned)
        self.model.set_mean(train.mean)
        self.disc = PatchDiscriminator(3, config.disc_channels)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.opt_d = torch.optim.Adam(self.disc.parameters(), lr=config.disc_lr, betas=(0.5, 0.999))
        gamma = config.lr_final ** (1.0 / max(1, config.steps))
        self.sched = torch.optim.lr_scheduler.ExponentialLR(self.opt, gamma)
        self.gen = torch.Generator().manual_seed(config.seed)
        self.step = 0
        self.history: dict[str, list[float]] = {"step": [], **{k: [] for k in LOSS_TERMS}}
        self.val_history: dict[str, list[float]] = {"step": [], "l1": [], "b_rmse": []}
        self.train_s = 0.0
        self.bf16 = use_bf16(config.autocast_bf16)
        if self.bf16:
            self.model.to(memory_format=torch.channels_last)
            self.disc.to(memory_format=torch.channels_last)

    def _autocast(self):
        return bf16_autocast(self.bf16)

    def resume(self) -> bool:
        """Load the checkpoint in ``out_dir`` if there is one; True when it did."""
        return resume_gan(self, "vae", CHECKPOINT,
                          lambda c: to_dict(face_config_from_dict(c)), _RESUME_FREE)

    def train_step(self) -> dict[str, float]:
        """One optimizer step of the VAE (and of the discriminator once it is on)."""
        c = self.config
        rows = torch.randint(len(self.train), (c.batch,), generator=self.gen)
        tex, b = self.train.batch(rows)
        if self.bf16:
            tex = tex.contiguous(memory_format=torch.channels_last)
        mask = self.model.b_mask
        w_adv = adv_weight(c, self.step)
        self.model.train()
        with self._autocast():
            b_hat, tex_hat, mu, logvar = self.model(tex, b, generator=self.gen)
            l1 = F.l1_loss(tex_hat.float(), tex)
            b_mse = ((b_hat.float() - b).square() * mask).sum() / (mask.sum() * c.batch)
            kl = kl_divergence(mu, logvar)
            loss = c.w_l1 * l1 + c.w_b * b_mse + c.w_kl * kl
            adv_g = torch.zeros(())
            if w_adv > 0:
                adv_g = lsgan_g_loss(self.disc(tex_hat).float())
                loss = loss + w_adv * adv_g
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.sched.step()
        adv_d = torch.zeros(())
        if w_adv > 0:
            with self._autocast():
                adv_d = lsgan_d_loss(self.disc(tex).float(), self.disc(tex_hat.detach()).float())
            self.opt_d.zero_grad(set_to_none=True)
            adv_d.backward()
            self.opt_d.step()
        self.step += 1
        return {"l1": l1.item(), "b_mse": b_mse.item(), "kl": kl.item(),
                "adv_g": adv_g.item(), "adv_d": adv_d.item()}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """L1 of the texture and RMSE of the owned b on the validation frames (z = mu)."""
        self.model.eval()
        l1, se, n = 0.0, 0.0, 0
        for i in range(0, len(self.val), 64):
            rows = torch.arange(i, min(i + 64, len(self.val)))
            tex, b = self.val.batch(rows)
            b_hat, tex_hat, _, _ = self.model(tex, b, sample=False)
            l1 += F.l1_loss(tex_hat, tex, reduction="sum").item() / tex[0].numel()
            se += ((b_hat - b).square() * self.model.b_mask).sum().item()
            n += len(rows)
        owned = float(self.model.b_mask.sum())
        return {"l1": l1 / n, "b_rmse": math.sqrt(se / (n * owned))}

    def save(self, metrics: dict[str, float]) -> None:
        """Write the checkpoint and the loss-curve picture."""
        weights, state = gan_state(self, "vae")
        save_checkpoint(self.out_dir, CHECKPOINT, weights, self.meta(metrics), train_state=state)
        plot_losses(self.history, self.val_history, self.out_dir / "losses.png", self.region)

    def meta(self, metrics: dict[str, float]) -> dict[str, Any]:
        """The checkpoint meta (also what the artifacts carry)."""
        return {
            "model": "FaceVAE", "region": self.region, "config": to_dict(self.config),
            "data_hash": self.data_hash, "tex_shape": list(self.tex_shape),
            "working_shape": list(self.model.shape), "b_owned": list(self.b_owned),
            "step": self.step, "train_s": round(self.train_s, 1), "bf16": self.bf16,
            "metrics": metrics,
            "history": self.history, "val_history": self.val_history,
            "n_train": len(self.train), "n_val": len(self.val),
        }

    def run(self, *, progress: bool = True) -> dict[str, float]:
        """Train to ``config.steps``; returns the final validation metrics."""
        c = self.config
        return run_steps(self, steps=c.steps, log_every=c.log_every,
                         checkpoint_every=c.checkpoint_every, terms=LOSS_TERMS,
                         name=f"face/{self.region}", shown=("l1", "b_mse"), progress=progress)


def plot_losses(history: dict, val_history: dict, path: Path, title: str) -> None:
    """Loss curves (log scale) of the training terms and the validation L1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for k in LOSS_TERMS:
        if any(v > 0 for v in history[k]):
            axes[0].plot(history["step"], history[k], label=k)
    axes[0].set_yscale("log")
    axes[0].set_title(f"{title}: training losses")
    axes[1].plot(val_history["step"], val_history["l1"], "o-", label="val L1")
    axes[1].plot(val_history["step"], val_history["b_rmse"], "s-", label="val b RMSE")
    axes[1].set_yscale("log")
    axes[1].set_title(f"{title}: validation")
    for ax in axes:
        if ax.lines:  # an early checkpoint may have nothing logged yet
            ax.legend(fontsize=8)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def train_face(
    data: str | Path,
    out: str | Path,
    config: FaceTrainConfig,
    *,
    head: HeadModel,
    regions: tuple[str, ...] = REGIONS,
    fresh: bool = False,
    progress: bool = True,
) -> dict[str, dict[str, float]]:
    """Train (or resume) every region in ``regions``; returns region -> validation metrics."""
    ds = CaptureDataset(data)
    train_ranges, val_ranges = ds.split()
    owners = b_owners(head)
    shapes = tex_shapes(ds)
    results = {}
    for region in regions:
        shape = working_shape(shapes[region], config.model.tex_scale, len(config.model.channels))
        out_dir = Path(out) / region
        if fresh:
            for f in out_dir.glob(f"{CHECKPOINT}.*"):
                f.unlink()
        trainer = RegionTrainer(
            config, region, load_region(ds, train_ranges, region, shape),
            load_region(ds, val_ranges, region, shape), shapes[region], owners[region],
            out_dir, ds.content_hash,
        )
        trainer.resume()
        results[region] = trainer.run(progress=progress)
    return results
