"""Train the animation model (paper Sec. 4) from the face artifacts' per-frame parameters.

Three stages, each its own checkpoint in the run directory (``checkpoints.py``), each resumed
where it stopped and skipped once done:

1. ``priors``: the eye prior (a ``SequenceVAE`` over z_eyes, N=2) and the pose prior (over T,
   N=4), loss ``MSE + lambda_prior KL`` on standardized parameters, Adam 1e-3.
2. ``animation``: the style encoder and the animation net end to end, with the priors frozen:
   ``MSE(X_mouth) + MSE(Z_eyes) + MSE(Z_pose) + lambda_style KL``, where the Z targets are the
   priors' encoder means of the true eye and pose sequences; Adam 5e-4.
3. ``style2d``: the 2D style VAE on the style encoder's means of random training windows.

All stages draw windows of 2.5 to 10 s (one length per batch), batch 32, ExponentialLR 0.96
every ``decay_every`` steps, forward passes under bf16 autocast (losses in fp32). The animation
and style2d stages clip the gradient norm at ``clip_grad`` and log the unclipped norm as
``grad_norm``. The validation frames are never drawn; the Z targets come from the fp32 prior
encoders.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from training.animation_infer import load_weights, models_for
from training.checkpoints import has_checkpoint, load_checkpoint, save_checkpoint
from training.configs import AnimationTrainConfig, config_from_dict, to_dict
from training.data.param_sequences import SequenceSampler, split_segments
from training.face_params import POSE, Z_EYES, Z_MOUTH, FaceParams
from training.models.sequence_vae import sequence_kl
from training.plots import plot_history
from training.step_loop import use_bf16

STAGES = ("priors", "animation", "style2d")

_PRIOR_FIELDS = ("eyes_prior", "pose_prior", "prior_steps", "batch", "lr_prior", "gamma",
                 "decay_every", "min_s", "max_s", "w_kl_prior", "seed", "autocast_bf16")
STAGE_FIELDS: dict[str, tuple[str, ...]] = {
    "priors": _PRIOR_FIELDS,
    "animation": _PRIOR_FIELDS + ("style", "anim", "anim_steps", "lr_anim", "w_kl_style",
                                  "clip_grad", "use_style"),
    "style2d": _PRIOR_FIELDS + ("style", "anim", "anim_steps", "lr_anim", "w_kl_style",
                                "clip_grad", "use_style", "style2d", "style2d_steps",
                                "lr_style2d", "w_kl_2d"),
}
"""The config fields each stage's result depends on: a finished stage is reused by a run whose
config differs elsewhere (the no-style ablation starts from the main run's priors), and the
checkpoint interval never matters."""

STAGE_MODELS: dict[str, tuple[str, ...]] = {
    "priors": ("eyes_prior", "pose_prior"),
    "animation": ("eyes_prior", "pose_prior", "style_encoder", "animation_net"),
    "style2d": ("eyes_prior", "pose_prior", "style_encoder", "animation_net", "style_vae_2d"),
}
"""The models a stage's checkpoint restores: those it and the stages before it trained (the
others keep their seeded initial weights, which is what they held when the stage ran)."""


def build_models(config: AnimationTrainConfig, params: FaceParams) -> dict[str, nn.Module]:
    """Fresh models (seeded), with the training frames' statistics in their buffers."""
    torch.manual_seed(config.seed)
    train, _ = split_segments(params)
    x = torch.from_numpy(np.concatenate([s.x for s in train]))  # (N, 518)
    mean, std = x.mean(dim=0), x.std(dim=0)
    models = models_for(config)
    models["eyes_prior"].stats.set(mean[Z_EYES], std[Z_EYES])
    models["pose_prior"].stats.set(mean[POSE], std[POSE])
    models["style_encoder"].stats.set(mean, std)
    models["animation_net"].mouth_stats.set(mean[Z_MOUTH], std[Z_MOUTH])
    return models


class Stage:
    """One training stage over some of the models: Adam, the step schedule, checkpoints.

    Args:
        name: the stage (its checkpoint's name).
        out_dir: the run directory.
        models: every model of the run (all are saved; ``trained`` are optimized).
        trained: the names of the models this stage trains.
        lr, steps: Adam's learning rate and the stage's steps.
        clip: the gradient-norm clip, or None.
        config: the run config (for the meta and the decay schedule).
        data_hash: the parameters' data hash.
    """

    def __init__(self, name: str, out_dir: Path, models: dict[str, nn.Module],
                 trained: tuple[str, ...], lr: float, steps: int, clip: float | None,
                 config: AnimationTrainConfig, data_hash: str) -> None:
        self.name, self.out_dir, self.models, self.trained = name, out_dir, models, trained
        self.steps, self.config, self.data_hash = steps, config, data_hash
        self.params = [p for n in trained for p in models[n].parameters()]
        self.clip = clip
        self.opt = torch.optim.Adam(self.params, lr=lr)
        self.sched = torch.optim.lr_scheduler.ExponentialLR(self.opt, config.gamma)
        self.gen = torch.Generator().manual_seed(config.seed + STAGES.index(name))
        self.step = 0
        self.history: dict[str, list[float]] = {"step": []}

    def resume(self) -> bool:
        """Load this stage's checkpoint if there is one (all models' weights)."""
        if not has_checkpoint(self.out_dir, self.name):
            return False
        weights, meta, state = load_checkpoint(self.out_dir, self.name, train_state=True)
        if meta["data_hash"] != self.data_hash:
            raise ValueError(f"{self.out_dir} was trained on other parameters; use --fresh")
        # checkpoints from before ``clip_grad`` existed were trained without a clip
        saved = config_from_dict(AnimationTrainConfig, {"clip_grad": None, **meta["config"]})
        changed = [f for f in STAGE_FIELDS[self.name]
                   if getattr(saved, f) != getattr(self.config, f)]
        if changed:
            raise ValueError(f"{self.out_dir}: stage {self.name} was trained with another "
                             f"{', '.join(changed)}; use --fresh")
        load_weights({n: self.models[n] for n in STAGE_MODELS[self.name]}, weights)
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.gen.set_state(state["rng"])
        # Dropout draws from the global generator; checkpoints older than this field lack it and
        # resume with the current global state (exactly only if their stage had no dropout).
        if "torch_rng" in state:
            torch.set_rng_state(state["torch_rng"])
        self.step, self.history = meta["step"], meta["history"]
        return True

    def save(self) -> None:
        weights = {f"{m}.{k}": v for m, mod in self.models.items()
                   for k, v in mod.state_dict().items()}
        meta: dict[str, Any] = {"model": "animation", "stage": self.name,
                                "config": to_dict(self.config), "data_hash": self.data_hash,
                                "step": self.step, "steps": self.steps, "history": self.history}
        state = {"opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
                 "rng": self.gen.get_state(), "torch_rng": torch.get_rng_state()}
        save_checkpoint(self.out_dir, self.name, weights, meta, train_state=state)
        plot_history(self.history, self.out_dir / f"losses_{self.name}.png", self.name)

    def validate(self, val_fn: Callable[[], dict[str, torch.Tensor]] | None) -> None:
        """Log ``val_fn()``'s terms as ``val_<term>`` (models in eval mode, no gradients)."""
        if val_fn is None:
            return
        for m in self.models.values():
            m.eval()
        with torch.no_grad():
            terms = val_fn()
        self.history.setdefault("val_step", []).append(self.step)
        for k, v in terms.items():
            self.history.setdefault(f"val_{k}", []).append(float(v))
        for n, m in self.models.items():
            m.train(n in self.trained)

    def run(self, loss_fn: Callable[[torch.Generator], dict[str, torch.Tensor]],
            val_fn: Callable[[], dict[str, torch.Tensor]] | None = None,
            *, progress: bool = True, log_every: int = 25) -> None:
        """Train to ``steps``; ``loss_fn(gen)`` returns the terms, "loss" being their sum;
        ``val_fn()`` the validation terms, logged at every checkpoint."""
        for n, m in self.models.items():
            m.train(n in self.trained)
        bar = tqdm(total=self.steps, initial=self.step, desc=f"animation/{self.name}",
                   unit="step", disable=not progress, mininterval=5.0, file=sys.stderr)
        sums: dict[str, float] = {}
        count = 0
        while self.step < self.steps:
            losses = loss_fn(self.gen)
            self.opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            if self.clip is not None:  # the norm before the clip is logged as a term
                losses["grad_norm"] = nn.utils.clip_grad_norm_(self.params, self.clip)
            self.opt.step()
            self.step += 1
            if self.step % self.config.decay_every == 0:
                self.sched.step()
            for k, v in losses.items():
                value = float(v.detach())
                if value != value or abs(value) == float("inf"):
                    raise FloatingPointError(f"{self.name}: {k} = {value} at step {self.step}")
                sums[k] = sums.get(k, 0.0) + value
            count += 1
            bar.update(1)
            if self.step % log_every == 0 or self.step == self.steps:
                self.history["step"].append(self.step)
                for k, v in sums.items():
                    self.history.setdefault(k, []).append(v / count)
                bar.set_postfix(loss=f"{sums['loss'] / count:.4f}")
                sums, count = {}, 0
            if self.step % self.config.checkpoint_every == 0 or self.step == self.steps:
                self.validate(val_fn)
                self.save()
        bar.close()
        for m in self.models.values():
            m.eval()


def _validation_windows(val: list, longest: int) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """The validation frames as consecutive windows of 100 frames (or the longest training
    length, if shorter), batched; (None, None) without validation frames."""
    size = min(100, longest)
    xs, vs = [], []
    for seg in val:
        for a in range(0, len(seg.x) - size + 1, size):
            xs.append(seg.x[a:a + size])
            vs.append(seg.visemes[a:a + size])
    if not xs:
        return None, None
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(vs))


def _mse_std(pred: torch.Tensor, target: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    return ((pred - target) / std).square().mean()


def train_animation(
    params: FaceParams, out: str | Path, config: AnimationTrainConfig, *,
    fresh: bool = False, progress: bool = True,
) -> dict[str, nn.Module]:
    """Run (or resume) the three stages; returns the trained models in eval mode."""
    out = Path(out)
    if fresh:
        for f in out.glob("*.safetensors"):
            f.unlink()
        for f in out.glob("*.json"):
            f.unlink()
    models = build_models(config, params)
    train, val = split_segments(params)
    sampler = SequenceSampler(train, params.fps, config.min_s, config.max_s)
    val_x, val_vis = _validation_windows(val, sampler.max_frames)
    eyes, pose = models["eyes_prior"], models["pose_prior"]
    enc, anim, s2d = models["style_encoder"], models["animation_net"], models["style_vae_2d"]
    c = config
    bf16 = use_bf16(c.autocast_bf16)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16)

    def prior_loss(gen: torch.Generator, batch: tuple | None = None) -> dict[str, torch.Tensor]:
        x, _ = batch if batch is not None else sampler.batch(c.batch, sampler.length(gen), gen)
        terms = {}
        for name, prior, part in (("eyes", eyes, Z_EYES), ("pose", pose, POSE)):
            target = x[:, :, part]
            with autocast():
                hat, mu, logvar = prior(target, sample=batch is None, generator=gen)
            terms[f"{name}_mse"] = _mse_std(hat.float(), target, prior.stats.std)
            terms[f"{name}_kl"] = sequence_kl(mu.float(), logvar.float())
        terms["loss"] = (terms["eyes_mse"] + terms["pose_mse"]
                         + c.w_kl_prior * (terms["eyes_kl"] + terms["pose_kl"]))
        return terms

    def anim_loss(gen: torch.Generator, batch: tuple | None = None) -> dict[str, torch.Tensor]:
        x, vis = batch if batch is not None else sampler.batch(c.batch, sampler.length(gen), gen)
        with torch.no_grad():
            z_eyes, _ = eyes.encode(x[:, :, Z_EYES])
            z_pose, _ = pose.encode(x[:, :, POSE])
        with autocast():
            if c.use_style:
                mu, logvar = enc(x)
                mu, logvar = mu.float(), logvar.float()
                z_style = mu
                if batch is None:  # training samples z_style; validation takes the mean
                    z_style = mu + torch.randn(mu.shape, generator=gen) * torch.exp(0.5 * logvar)
            else:
                z_style = torch.zeros(x.shape[0], c.style.style)
            x_mouth, z_eyes_hat, z_pose_hat = anim(vis, z_style)
        terms = {
            "mouth_mse": _mse_std(x_mouth.float(), x[:, :, Z_MOUTH], anim.mouth_stats.std),
            "z_eyes_mse": (z_eyes_hat.float() - z_eyes).square().mean(),
            "z_pose_mse": (z_pose_hat.float() - z_pose).square().mean(),
        }
        terms["loss"] = terms["mouth_mse"] + terms["z_eyes_mse"] + terms["z_pose_mse"]
        if c.use_style:
            terms["style_kl"] = 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(1).mean()
            terms["loss"] = terms["loss"] + c.w_kl_style * terms["style_kl"]
        return terms

    def style2d_loss(gen: torch.Generator) -> dict[str, torch.Tensor]:
        x, _ = sampler.batch(c.batch, sampler.length(gen), gen)
        with torch.no_grad():
            z_style, _ = enc(x)
        hat, mu, logvar = s2d(z_style, generator=gen)
        terms = {"mse": (hat - z_style).square().mean(),
                 "kl": 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(dim=1).mean()}
        terms["loss"] = terms["mse"] + c.w_kl_2d * terms["kl"]
        return terms

    def on_validation(loss_fn):
        if val_x is None:
            return None
        gen = torch.Generator().manual_seed(0)
        return lambda: loss_fn(gen, (val_x, val_vis))

    anim_trained = ("style_encoder", "animation_net") if c.use_style else ("animation_net",)
    plan = [
        ("priors", ("eyes_prior", "pose_prior"), c.lr_prior, c.prior_steps, None, prior_loss,
         on_validation(prior_loss)),
        ("animation", anim_trained, c.lr_anim, c.anim_steps, c.clip_grad, anim_loss,
         on_validation(anim_loss)),
    ]
    if c.use_style:
        plan.append(("style2d", ("style_vae_2d",), c.lr_style2d, c.style2d_steps, c.clip_grad,
                     style2d_loss, None))
    for name, trained, lr, steps, clip, loss_fn, val_fn in plan:
        stage = Stage(name, out, models, trained, lr, steps, clip, c, params.data_hash)
        stage.resume()
        stage.run(loss_fn, val_fn, progress=progress)
    return models
