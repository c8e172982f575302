"""The step loop and checkpoint state the image trainers share (face VAEs, neural renderer).

A trainer has ``step``, ``train_s``, ``history`` (``{"step": [...], term: [...]}``),
``val_history``, ``train_step() -> {term: float}``, ``validate() -> {metric: float}`` and
``save(metrics)``; ``run_steps`` trains it to ``steps``, averages the terms over every
``log_every`` steps into ``history``, and validates and saves every ``checkpoint_every`` steps
and at the end. A non-finite loss stops the run with the step it happened at.

Both train a model against a patch discriminator; ``gan_state`` / ``restore_gan_state`` turn
their ``model`` (under a weight-key ``prefix``), ``disc``, ``opt``, ``opt_d``, ``sched`` and
``gen`` into a checkpoint and back, so a resumed run continues bit-exact.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from collections.abc import Sequence
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm


def run_steps(trainer: Any, *, steps: int, log_every: int, checkpoint_every: int,
              terms: Sequence[str], name: str, shown: Sequence[str] = (),
              progress: bool = True) -> dict[str, float]:
    """Train ``trainer`` to ``steps``; returns the last validation metrics. ``shown`` terms go
    in the progress bar; with ``progress`` each validation is also written below it."""
    sums, count = dict.fromkeys(terms, 0.0), 0
    bar = tqdm(total=steps, initial=trainer.step, desc=name, unit="step", disable=not progress,
               mininterval=5.0, file=sys.stderr, dynamic_ncols=True)
    metrics = trainer.validate() if trainer.step >= steps else {}
    while trainer.step < steps:
        t0 = time.perf_counter()
        losses = trainer.train_step()
        trainer.train_s += time.perf_counter() - t0
        for k, v in losses.items():
            if not math.isfinite(v):
                raise FloatingPointError(f"{name}: {k} = {v} at step {trainer.step}")
            sums[k] += v
        count += 1
        bar.update(1)
        if trainer.step % log_every == 0 or trainer.step == steps:
            trainer.history["step"].append(trainer.step)
            for k in terms:
                trainer.history[k].append(sums[k] / count)
            bar.set_postfix({k: f"{sums[k] / count:.4f}" for k in shown})
            sums, count = dict.fromkeys(terms, 0.0), 0
        if trainer.step % checkpoint_every == 0 or trainer.step == steps:
            metrics = trainer.validate()
            trainer.val_history["step"].append(trainer.step)
            for k, v in metrics.items():
                trainer.val_history[k].append(v)
            trainer.save(metrics)
            if progress:
                tqdm.write(f"{name} step {trainer.step}: " + ", ".join(
                    f"{k} {v:.4g}" for k, v in metrics.items()), file=sys.stderr)
    bar.close()
    return metrics


def check_resume(out_dir: Any, meta: dict[str, Any], data_hash: str, saved: dict[str, Any],
                 ours: dict[str, Any], free: Sequence[str]) -> None:
    """Refuse to resume a checkpoint trained on other data, or with a config that differs in a
    field outside ``free`` (how often to log and save does not change the result).

    Raises:
        ValueError: with what differs and what to do.
    """
    if meta["data_hash"] != data_hash:
        raise ValueError(f"{out_dir} was trained on other data ({meta['data_hash'][:12]}...); "
                         "use a new run directory or --fresh")
    diff = sorted(k for k in ours if saved.get(k) != ours[k] and k not in free)
    if diff:
        raise ValueError(f"{out_dir} was trained with another config (differs in "
                         f"{', '.join(diff)}); train with the same config, or start again "
                         "with --fresh")


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The words of Linux's /proc/cpuinfo (its ``flags`` among them; empty elsewhere)."""
    try:
        return frozenset(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return frozenset()


def cpu_has_amx() -> bool:
    """Whether the CPU has AMX tiles (the ``amx_tile`` flag)."""
    return "amx_tile" in cpu_flags()


def use_bf16(requested: bool) -> bool:
    """Whether a trainer runs bf16 autocast + channels_last: where its config asks for it and
    the CPU has AMX. Without AMX, bf16 is emulated: on an AVX2-only AMD EPYC a cpu-preset
    renderer step took 5.5 s under bf16 against 0.69 s in fp32 (docs/renderer.md), so the
    trainers run fp32 there."""
    return requested and cpu_has_amx()


def bf16_autocast(enabled: bool) -> AbstractContextManager:
    """bf16 autocast on the CPU when ``enabled``, else nothing."""
    return torch.autocast("cpu", dtype=torch.bfloat16) if enabled else nullcontext()


def gan_state(trainer: Any, prefix: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(weights, train state) of a model + discriminator trainer, for ``save_checkpoint``."""
    weights = {f"{prefix}.{k}": v for k, v in trainer.model.state_dict().items()}
    weights.update({f"disc.{k}": v for k, v in trainer.disc.state_dict().items()})
    state = {"opt": trainer.opt.state_dict(), "opt_d": trainer.opt_d.state_dict(),
             "sched": trainer.sched.state_dict(), "rng": trainer.gen.get_state()}
    return weights, state


def restore_gan_state(trainer: Any, prefix: str, weights: dict[str, torch.Tensor],
                      meta: dict[str, Any], state: dict[str, Any]) -> None:
    """Put a ``gan_state`` checkpoint (and its meta's step, time and histories) back."""
    n = len(prefix) + 1
    trainer.model.load_state_dict({k[n:]: v for k, v in weights.items()
                                   if k.startswith(f"{prefix}.")})
    trainer.disc.load_state_dict({k[5:]: v for k, v in weights.items() if k.startswith("disc.")})
    trainer.opt.load_state_dict(state["opt"])
    trainer.opt_d.load_state_dict(state["opt_d"])
    trainer.sched.load_state_dict(state["sched"])
    trainer.gen.set_state(state["rng"])
    trainer.step, trainer.train_s = meta["step"], meta["train_s"]
    trainer.history, trainer.val_history = meta["history"], meta["val_history"]


def resume_gan(trainer: Any, prefix: str, name: str, saved_config: Any,
               free: Sequence[str]) -> bool:
    """Resume a model + discriminator trainer from checkpoint ``name`` of ``trainer.out_dir``
    when there is one (``check_resume``, then ``restore_gan_state``); True when it did.

    ``saved_config(meta_config)`` rebuilds the checkpoint's config as a dict comparable with
    ``to_dict(trainer.config)``.
    """
    from training.checkpoints import has_checkpoint, load_checkpoint
    from training.configs import to_dict

    if not has_checkpoint(trainer.out_dir, name):
        return False
    weights, meta, state = load_checkpoint(trainer.out_dir, name, train_state=True)
    check_resume(trainer.out_dir, meta, trainer.data_hash, saved_config(meta["config"]),
                 to_dict(trainer.config), free)
    restore_gan_state(trainer, prefix, weights, meta, state)
    return True
