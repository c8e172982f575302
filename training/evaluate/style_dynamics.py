"""A style probe that can fail (issue 23): evaluation takes whose styles differ in dynamics alone.

    .venv/bin/python -m training.evaluate.style_dynamics [--takes 6] [--seconds 20] [--json F]

The probe of ``animation_eval`` scores 95 %, but so does (100 %) a randomly initialised encoder:
the actor's styles shift the mean of the parameters (a smile moves z_mouth) and any pooling over
time exposes a shift. Here the actor performs new takes, each in one style at intensity 1, with
the ``dynamics_only`` style table: every offset channel (smile, frown, brows, lids, posture,
...) stays neutral, so styles differ only in articulation amplitude, speaking rate, blinks, gaze
and head rhythm. Then every 4 s window's per-parameter mean is replaced by the evaluation set's
mean (``match_means``), so no mean tells the styles apart, whatever the encoder pools.

A linear probe (``probe_accuracy``, whole takes held out) names each window's style from:

* ``trained``: the bundle's style encoder (its mean z_style);
* ``untrained``: the same architecture, randomly initialised, with the trained input statistics;
* ``window_std``: the per-parameter standard deviation over the window (518 numbers): whether
  the dynamics are there to find at all (a hand-made feature, not a learned one).

The takes are new sentences of the synthetic script with new random streams: nothing trained
on them. Their styles are known because this evaluation made them; they are cached in
``runs/style-dynamics/`` and never written into a dataset.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from training.data.styles import INTENSITY_RANGE, NEUTRAL, STYLES, dynamics_only
from training.evaluate.animation_eval import WINDOW, probe_accuracy

CACHE = Path("runs/style-dynamics")


def evaluation_takes(face: str | Path, takes_per_style: int, seconds: float, seed: int, *,
                     dynamics: bool = True, intensity: float | None = 1.0,
                     cache: Path | None = CACHE,
                     progress: bool = True) -> tuple[list[np.ndarray], np.ndarray]:
    """(x per take (T, 518), style label per take): ``takes_per_style`` takes of every style in
    ``STYLES``, each in one style, encoded by the face model (``perform_params``).

    ``dynamics``: the ``dynamics_only`` style table (else the actor's own); ``intensity``: of
    every styled take (None: uniform in ``INTENSITY_RANGE``, drawn from ``seed``, as the
    actor's segments are). Cached under ``cache`` by face weights and all of the above."""
    from training.performances import perform_params

    n = round(seconds * 25)
    if takes_per_style < 1 or n < WINDOW:
        raise ValueError(f"need at least one take per style of at least {WINDOW / 25:g} s, not "
                         f"{takes_per_style} of {seconds:g} s")
    labels = np.repeat(np.arange(len(STYLES)), takes_per_style)  # (N,)
    drawn = np.random.default_rng(seed).uniform(*INTENSITY_RANGE, len(labels))
    levels = [0.0 if k == NEUTRAL else float(drawn[i] if intensity is None else intensity)
              for i, k in enumerate(labels)]
    face = Path(face)
    weights = b"".join((face / f"{r}.safetensors").read_bytes() for r in ("mouth", "eyes"))
    tag = f"{seed}:{takes_per_style}:{n}:{dynamics}:{intensity}"
    key = hashlib.sha256(weights + tag.encode()).hexdigest()[:16]
    path = None if cache is None else cache / f"takes-{key}.npz"
    if path is not None and path.is_file():
        with np.load(path) as f:
            return [f[f"x{i}"].astype(np.float32) for i in range(len(labels))], f["labels"]
    x, _ = perform_params(face, (n,) * len(labels), seed, progress=progress,
                          force_styles=[(STYLES[k], v) for k, v in zip(labels, levels,
                                                                        strict=True)],
                          style_values=dynamics_only() if dynamics else None)
    xs = list(x.values())
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, labels=labels, **{f"x{i}": v for i, v in enumerate(xs)})
    return xs, labels


def windows_of(xs: list[np.ndarray], labels: np.ndarray,
               stride: int = WINDOW // 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(windows (W, WINDOW, 518), label (W,), take index (W,)): every ``WINDOW``-frame window of
    every take at ``stride``."""
    out, lab, group = [], [], []
    for i, x in enumerate(xs):
        for s in range(0, len(x) - WINDOW + 1, stride):
            out.append(x[s:s + WINDOW])
            lab.append(int(labels[i]))
            group.append(i)
    return np.stack(out), np.array(lab), np.array(group)


def match_means(windows: np.ndarray) -> np.ndarray:
    """Each window with its per-parameter mean over time replaced by the mean over all windows:
    afterwards every window has the same mean, and only its motion about it differs."""
    return windows - windows.mean(axis=1, keepdims=True) + windows.mean(axis=(0, 1))


def match_moments(windows: np.ndarray) -> np.ndarray:
    """``match_means``, and each window's per-parameter standard deviation over time set to the
    mean one (a parameter constant over a window stays constant): only the shape of the motion
    in time (tempo, rhythm, timing) and its coupling across parameters remain."""
    centred = windows - windows.mean(axis=1, keepdims=True)
    std = centred.std(axis=1, keepdims=True)  # (W, 1, D)
    scale = np.divide(std.mean(axis=0, keepdims=True), std, out=np.zeros_like(std), where=std > 0)
    return centred * scale + windows.mean(axis=(0, 1))


CONDITIONS = {"mean_matched": match_means, "moments_matched": match_moments, "raw": None}
"""The windows each probe runs on: ``mean_matched`` is the reported test."""


def probe_table(windows: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                encoders: dict[str, Any], folds: int) -> dict[str, float]:
    """Probe accuracy of each encoder's z_style and of ``window_std``, whole takes held out."""
    from training.animation_infer import style_of

    spans = list(windows)
    out = {name: probe_accuracy(style_of(models, spans), labels, groups, folds)
           for name, models in encoders.items()}
    out["window_std"] = probe_accuracy(windows.std(axis=1), labels, groups, folds)
    return out


def evaluate_dynamics(face: str | Path, run: str | Path, *, takes_per_style: int = 6,
                      seconds: float = 20.0, seed: int = 23, folds: int = 6,
                      untrained_seeds: int = 3, cache: Path | None = CACHE,
                      progress: bool = True) -> dict[str, Any]:
    """The whole evaluation as JSON-ready data: per condition (``CONDITIONS``), the probe's
    accuracy from the trained encoder, from ``untrained_seeds`` random initialisations (each,
    and their mean) and from ``window_std``."""
    from training.animation_infer import load_animation_models
    from training.evaluate.animation_eval import untrained_encoder_like

    if untrained_seeds < 1:
        raise ValueError(f"untrained_seeds must be >= 1, not {untrained_seeds}")
    models, _ = load_animation_models(run)
    encoders = {"trained": models, **{f"untrained_{k}": untrained_encoder_like(models, k)
                                      for k in range(untrained_seeds)}}
    xs, take_labels = evaluation_takes(face, takes_per_style, seconds, seed, cache=cache,
                                       progress=progress)
    windows, labels, groups = windows_of(xs, take_labels)
    folds = min(folds, len(xs))
    result: dict[str, Any] = {
        "styles": list(STYLES), "takes": len(xs), "take_seconds": seconds, "seed": seed,
        "windows": len(windows), "window_frames": WINDOW, "folds": folds,
        "chance": 1.0 / len(STYLES),
    }
    for name, match in CONDITIONS.items():
        table = probe_table(windows if match is None else match(windows), labels, groups,
                            encoders, folds)
        table["untrained"] = float(np.mean([table[f"untrained_{k}"]
                                            for k in range(untrained_seeds)]))
        result[name] = table
    return result


def format_table(result: dict[str, Any]) -> str:
    """The result as a Markdown table (what ``main`` prints)."""
    names = [n for n in result["raw"] if not n.startswith("untrained_")]
    seeds = sorted(n for n in result["raw"] if n.startswith("untrained_"))
    lines = [f"dynamics-only styles: {result['takes']} takes of {result['take_seconds']:g} s "
             f"(seed {result['seed']}), {result['windows']} windows of {result['window_frames']} "
             f"frames, {result['folds']}-fold by take, chance {result['chance']:.0%}", "",
             "| features | " + " | ".join(CONDITIONS) + " |",
             "|---|" + "---|" * len(CONDITIONS)]
    for name in names:
        cells = []
        for cond in CONDITIONS:
            cell = f"{result[cond][name]:.1%}"
            if name == "untrained":
                vals = [result[cond][s] for s in seeds]
                cell += f" ({min(vals):.1%}-{max(vals):.1%} over {len(seeds)} inits)"
            cells.append(cell)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation on committed artifacts (or a run) and print the table."""
    ap = argparse.ArgumentParser(prog="python -m training.evaluate.style_dynamics",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--face", default="artifacts/face", help="face artifacts (decoders)")
    ap.add_argument("--run", default="artifacts/animation", help="animation artifact or run")
    ap.add_argument("--takes", type=int, default=6, help="takes per style")
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds per take")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--untrained-seeds", type=int, default=3, help="random encoders to average")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args(argv)
    try:
        result = evaluate_dynamics(args.face, args.run, takes_per_style=args.takes,
                                   seconds=args.seconds, seed=args.seed,
                                   untrained_seeds=args.untrained_seeds)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
