"""The step loop the image trainers share (face VAEs, neural renderer).

A trainer has ``step``, ``train_s``, ``history`` (``{"step": [...], term: [...]}``),
``val_history``, ``train_step() -> {term: float}``, ``validate() -> {metric: float}`` and
``save(metrics)``; ``run_steps`` trains it to ``steps``, averages the terms over every
``log_every`` steps into ``history``, and validates and saves every ``checkpoint_every`` steps
and at the end. A non-finite loss stops the run with the step it happened at.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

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
