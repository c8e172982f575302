"""Evaluate the animation model (issue 6): lip sync, disentanglement and style transfer.

    .venv/bin/python -m training.evaluate.animation_eval --data runs/synth-cpu [--json out.json]

(``--run`` and ``--ablation`` default to ``artifacts/animation``; the dataset is needed for its
hidden labels only.)

* **Lip sync** on the validation frames (take 3, the first 500), cut into 4 s windows: the
  mouth-landmark error (the head's 272 lip vertices under the predicted vs the true parameters,
  both with the head pose registered away, projected by the frontal serving camera at 256^2,
  mean distance in pixels) and the X_mouth MSE, for three systems: ours (z_style from the
  window's true performance), the viseme-lookup baseline (``LookupBaseline``) and the no-style
  ablation. The truth is the face model's encoding of the capture, decoded by the same decoders,
  so the error is the animation model's alone.
* **Disentanglement**: a linear probe (logistic regression) from z_style of hidden-style
  segments to their labels, cross-validated with whole segments held out (GroupKFold).
* **Transfer**: each style preset speaks several sentences; a classifier trained on motion
  statistics of the ground-truth segments names the style of each result.

Hidden labels are read here only (``hidden.py``); training never sees them.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from training.animation_infer import animate, style_of
from training.data.param_sequences import split_segments
from training.evaluate.hidden import load_hidden_styles
from training.face_params import POSE, Z_EYES, Z_MOUTH, FaceParams

WINDOW = 100
"""Frames per evaluation window (4 s, inside the 2.5-10 s training range)."""
SENTENCES = (
    "The quick brown fox jumps over the lazy dog.",
    "Please call me back when you have a moment to talk.",
    "We should meet at the station around nine tomorrow.",
    "I never expected the weather to change so quickly.",
    "Could you tell me where the nearest library is?",
    "Thank you very much for your patience today.",
)
"""The transfer test's sentences (none is in the synthetic script's training takes as such)."""


@dataclass(frozen=True)
class StyleWindow:
    """A window of frames inside one hidden-style segment."""

    take: str
    start: int
    stop: int
    label: int
    segment: int
    """Global index of the segment (the probe's cross-validation group)."""


def style_windows(root: str | Path, params: FaceParams) -> tuple[list[StyleWindow], list[str]]:
    """Windows of ``WINDOW`` frames (stride half of it) inside each constant-label segment of
    every take; a segment shorter than a window but of at least 2 s is one window."""
    windows, segment, styles = [], 0, []
    for take in params.x:
        hidden = load_hidden_styles(root, take)
        styles = [str(s) for s in hidden["styles"]]
        labels = hidden["labels"]
        cuts = [0, *np.flatnonzero(np.diff(labels)) + 1, len(labels)]
        for a, b in itertools.pairwise(cuts):
            if b - a < 2 * params.fps:
                continue
            starts = range(a, b - WINDOW + 1, WINDOW // 2) if b - a >= WINDOW else [a]
            windows += [StyleWindow(take, s, min(s + WINDOW, b), int(labels[a]), segment)
                        for s in starts]
            segment += 1
    return windows, styles


class LipGeometry:
    """b from parameters (the face decoders' b heads) and the projected lip landmarks."""

    def __init__(self, head: Any, mouth: nn.Module, eyes: nn.Module, size: int = 256) -> None:
        from training.head.build import default_camera

        self.head, self.mouth, self.eyes = head, mouth, eyes
        self.camera = default_camera(size)
        self.lips = np.flatnonzero(head.part_mask("lips"))

    @torch.no_grad()
    def b(self, x: np.ndarray) -> np.ndarray:
        """(T, 6) blendshape weights ``b_mouth + b_eyes`` of parameters x (T, 518)."""
        x = torch.from_numpy(np.asarray(x, np.float32))
        b = sum(m.dec_b(x[:, part]) * m.b_mask
                for m, part in ((self.mouth, Z_MOUTH), (self.eyes, Z_EYES)))
        return b.numpy()

    def landmarks(self, b: np.ndarray) -> np.ndarray:
        """(T, L, 2) pixels of the lip vertices for weights b (T, 6), head pose at rest."""
        base = self.head.vertices[self.lips]
        shapes = self.head.blendshapes[:, self.lips]  # (6, L, 3)
        pts = base[None] + np.einsum("tk,klc->tlc", b, shapes)
        return self.camera.project(pts.reshape(-1, 3)).reshape(len(b), -1, 2)


class LookupBaseline:
    """Rule-based lip sync: the mean X_mouth of each viseme over the training frames, smoothed
    in time by a Gaussian whose width is chosen on the training frames."""

    SIGMAS = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)

    def __init__(self, params: FaceParams) -> None:
        train, _ = split_segments(params)
        vis = np.concatenate([s.visemes for s in train])
        x = np.concatenate([s.x[:, Z_MOUTH] for s in train])
        self.table = np.stack([x[vis == v].mean(0) if (vis == v).any() else x.mean(0)
                               for v in range(15)])
        errors = {s: np.mean([np.square(self._predict(g.visemes, s) - g.x[:, Z_MOUTH]).mean()
                              for g in train]) for s in self.SIGMAS}
        self.sigma = min(errors, key=errors.get)

    def _predict(self, visemes: np.ndarray, sigma: float) -> np.ndarray:
        from scipy.ndimage import gaussian_filter1d

        x = self.table[visemes]
        return gaussian_filter1d(x, sigma, axis=0, mode="nearest") if sigma > 0 else x

    def __call__(self, visemes: np.ndarray) -> np.ndarray:
        """(T, 256) X_mouth for visemes (T,)."""
        return self._predict(visemes, self.sigma)


def lip_sync(params: FaceParams, geometry: LipGeometry,
             systems: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]]) -> dict:
    """system -> {landmark_px, mouth_mse} on the validation windows; each system maps
    (true x window (T, 518), visemes (T,)) -> predicted X_mouth (T, 256)."""
    _, val = split_segments(params)
    if not any(len(seg.x) >= WINDOW // 2 for seg in val):
        raise ValueError(f"no validation segment of {WINDOW // 2} frames or more to score")
    out: dict[str, dict[str, float]] = {}
    for name, system in systems.items():
        px, mse, n = 0.0, 0.0, 0
        for seg in val:
            for s in range(0, len(seg.x) - WINDOW // 2 + 1, WINDOW):
                x, vis = seg.x[s:s + WINDOW], seg.visemes[s:s + WINDOW]
                pred = x.copy()
                pred[:, Z_MOUTH] = system(x, vis)
                true_lm = geometry.landmarks(geometry.b(x))
                pred_lm = geometry.landmarks(geometry.b(pred))
                px += float(np.linalg.norm(pred_lm - true_lm, axis=2).mean(axis=1).sum())
                mse += float(np.square(pred[:, Z_MOUTH] - x[:, Z_MOUTH]).mean(axis=1).sum())
                n += len(x)
        out[name] = {"landmark_px": px / n, "mouth_mse": mse / n, "frames": n}
    return out


def linear_classifier():
    """Standardize, then multinomial logistic regression whose L2 strength C an inner 3-fold
    grid search picks (by log loss)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GridSearchCV
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return GridSearchCV(make_pipeline(StandardScaler(), LogisticRegression(max_iter=5000)),
                        {"logisticregression__C": np.logspace(-3, 2, 6)}, cv=3,
                        scoring="neg_log_loss")


def probe_accuracy(z: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                   folds: int = 5) -> float:
    """Accuracy of a linear probe (standardize + logistic regression whose L2 strength an inner
    3-fold search picks), whole groups held out by the outer folds."""
    from sklearn.model_selection import GroupKFold, cross_val_score

    probe = linear_classifier()
    return float(cross_val_score(probe, z, labels, groups=groups, scoring="accuracy",
                                 cv=GroupKFold(n_splits=folds)).mean())


FEATURES = (*(f"b{k}_mean" for k in range(6)), *(f"b{k}_std" for k in range(6)),
            *(f"pose{k}_mean" for k in range(6)), "head_rot_energy", "head_trans_energy")
"""The motion statistics, in ``motion_features`` order."""
PREDICTABLE = tuple(i for i, f in enumerate(FEATURES)
                    if f != "b4_std" and not f.endswith("_energy"))
"""The statistics a deterministic animation model can reproduce: all but the blink-driven
variance of b4 (blink times are a renewal process) and the head-velocity energies (band-limited
noise); the net predicts their conditional mean, whose energy is far below any performance's."""


def motion_features(x: np.ndarray, geometry: LipGeometry, fps: int) -> np.ndarray:
    """Motion statistics of one sequence (T, 518) (``FEATURES``): mean and std of b, mean
    pose, and the log energies of head rotation and translation velocity."""
    b = geometry.b(x)
    pose = x[:, POSE]
    vel = np.diff(pose, axis=0) * fps
    return np.concatenate([b.mean(0), b.std(0), pose.mean(0),
                           [np.log(np.square(vel[:, :3]).sum(1).mean() + 1e-8),
                            np.log(np.square(vel[:, 3:]).sum(1).mean() + 1e-8)]])


def majority_labels(root: str | Path, spans: list[tuple[str, int, int]]) -> np.ndarray:
    """The most frequent hidden label of each (take, start, stop) span: how the evaluator
    names label-free clusters."""
    cache: dict[str, np.ndarray] = {}
    out = []
    for take, a, b in spans:
        if take not in cache:
            cache[take] = load_hidden_styles(root, take)["labels"]
        out.append(int(np.bincount(cache[take][a:b]).argmax()))
    return np.array(out)


def name_clusters(assign: np.ndarray, labels: np.ndarray, styles: list[str],
                  k: int | None = None) -> list[str]:
    """Each cluster's name: the hidden style most of its windows have; when several clusters
    share a style, the one holding more of that style's windows keeps the bare name and the
    others get ``_2``, ``_3``, ... in that order; a cluster with no labelled window is
    ``unnamed_<i>``. ``k``: the number of clusters (default: the largest index + 1)."""
    k = int(assign.max()) + 1 if k is None else k
    counts = np.zeros((k, len(styles)), int)
    np.add.at(counts, (assign, labels), 1)
    major = counts.argmax(axis=1)
    names = [f"unnamed_{c}" for c in range(k)]
    for s in set(major[counts.sum(axis=1) > 0].tolist()):
        members = sorted(np.flatnonzero((major == s) & (counts.sum(axis=1) > 0)),
                         key=lambda c: -counts[c, s])
        for rank, c in enumerate(members):
            names[c] = styles[s] if rank == 0 else f"{styles[s]}_{rank + 1}"
    return names


def sentence_visemes(sentences: tuple[str, ...] = SENTENCES) -> list[np.ndarray]:
    """Viseme IDs of each sentence from the text frontend (espeak-ng G2P), 0.3 s of silence
    either side."""
    from avatar_runtime.text.frontend import TextFrontend

    frontend = TextFrontend()
    return [frontend.run(s, lead_s=0.3, trail_s=0.3).visemes for s in sentences]


def preset_style(name: str) -> str:
    """The style a preset was named after (``happy_2`` -> ``happy``)."""
    base, _, suffix = name.rpartition("_")
    return base if base and suffix.isdigit() else name


def transfer(models: dict[str, nn.Module], presets: dict[str, np.ndarray], geometry: LipGeometry,
             truth: tuple[np.ndarray, np.ndarray, np.ndarray], styles: list[str],
             fps: int) -> dict[str, Any]:
    """Each preset speaks every sentence; a classifier fitted on the true windows' motion
    statistics (``truth`` = features, labels, groups) names the style of each result. Two
    classifiers: on the ``PREDICTABLE`` statistics (the reported accuracy) and on all."""
    feats, labels, groups = truth
    sentences = sentence_visemes()
    made = {name: np.stack([motion_features(animate(models, v, z), geometry, fps)
                            for v in sentences]) for name, z in presets.items()}
    out: dict[str, Any] = {"sentences": len(sentences)}
    for key, cols in (("predictable", list(PREDICTABLE)), ("all", list(range(len(FEATURES))))):
        clf = linear_classifier().fit(feats[:, cols], labels)
        per = {name: [styles[i] for i in clf.predict(f[:, cols])] for name, f in made.items()}
        hits = [p == preset_style(name) for name, preds in per.items() for p in preds]
        out[key] = {"accuracy": float(np.mean(hits)), "predicted": per,
                    "classifier_cv_accuracy": probe_accuracy(feats[:, cols], labels, groups),
                    "features": [FEATURES[i] for i in cols]}
    out["accuracy"] = out["predictable"]["accuracy"]
    return out


def untrained_encoder_like(models: dict[str, nn.Module], seed: int = 0) -> dict[str, nn.Module]:
    """The probe's baseline: a randomly initialised style encoder (initialised from ``seed``)
    with the trained one's input statistics (what the architecture alone gives)."""
    from training.models.style_encoder import StyleEncoder

    trained = models["style_encoder"]
    torch.manual_seed(seed)
    fresh = StyleEncoder(trained.config)
    fresh.stats.load_state_dict(trained.stats.state_dict())
    return {"style_encoder": fresh.eval()}


def evaluate_animation(root: str | Path, params: FaceParams, models: dict[str, nn.Module],
                       ablation: dict[str, nn.Module] | None, geometry: LipGeometry,
                       presets: dict[str, np.ndarray]) -> dict[str, Any]:
    """The whole evaluation as JSON-ready data (see the module docstring); ``presets`` are the
    named preset vectors; without an ``ablation`` (``avatar build`` trains none) the no-style
    system is left out."""
    lookup = LookupBaseline(params)
    zero = np.zeros(128, np.float32)
    systems = {
        "ours": lambda x, v: animate(models, v, style_of(models, [x])[0])[:, Z_MOUTH],
        "lookup": lambda x, v: lookup(v),
    }
    if ablation is not None:
        systems["no_style"] = lambda x, v: animate(ablation, v, zero)[:, Z_MOUTH]
    lips = lip_sync(params, geometry, systems)
    windows, styles = style_windows(root, params)
    spans = [params.x[w.take][w.start:w.stop] for w in windows]
    z = style_of(models, spans)
    labels = np.array([w.label for w in windows])
    groups = np.array([w.segment for w in windows])
    probe = probe_accuracy(z, labels, groups)
    untrained = probe_accuracy(style_of(untrained_encoder_like(models), spans), labels, groups)
    feats = np.stack([motion_features(x, geometry, params.fps) for x in spans])
    moved = transfer(models, presets, geometry, (feats, labels, groups), styles, params.fps)
    return {
        "lip_sync": lips, "lookup_sigma_frames": lookup.sigma,
        "lip_ratio_vs_lookup": lips["ours"]["landmark_px"] / lips["lookup"]["landmark_px"],
        "lip_ratio_vs_no_style": (lips["ours"]["landmark_px"] / lips["no_style"]["landmark_px"]
                                  if "no_style" in lips else None),
        "probe": {"accuracy": probe, "untrained_encoder_accuracy": untrained,
                  "chance": 1.0 / len(styles),
                  "majority": float(np.bincount(labels).max() / len(labels)),
                  "windows": len(windows), "segments": int(groups.max()) + 1, "folds": 5},
        "transfer": moved, "styles": styles,
    }


def format_table(result: dict[str, Any]) -> str:
    """The evaluation as a Markdown table (what ``main`` prints and scores.md holds)."""
    lines = ["| system | lip landmark error (px at 256^2) | X_mouth MSE |", "|---|---|---|"]
    for name, r in result["lip_sync"].items():
        lines.append(f"| {name} | {r['landmark_px']:.3f} | {r['mouth_mse']:.4f} |")
    p, t = result["probe"], result["transfer"]
    lines += [
        "",
        f"ours / lookup (sigma {result['lookup_sigma_frames']} frames): "
        f"{result['lip_ratio_vs_lookup']:.3f}; ours / no style: "
        + (f"{r:.3f}" if (r := result["lip_ratio_vs_no_style"]) is not None else "no ablation")
        + " (goal <= 0.7 vs lookup)",
        f"probe z_style -> hidden style: {p['accuracy']:.1%} ({p['folds']}-fold over "
        f"{p['segments']} segments, {p['windows']} windows; untrained encoder "
        f"{p['untrained_encoder_accuracy']:.1%}, chance {p['chance']:.0%}, majority "
        f"{p['majority']:.1%}; goal >= 90%)",
    ]
    for key in ("predictable", "all"):
        r = t[key]
        lines.append(f"transfer ({key} statistics): {r['accuracy']:.1%} of {len(r['predicted'])} "
                     f"presets x {t['sentences']} sentences named right (the classifier's own CV "
                     f"accuracy on the truth {r['classifier_cv_accuracy']:.1%}; goal >= 85%)")
        lines += [f"  {name}: {', '.join(preds)}" for name, preds in r["predicted"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Evaluate committed artifacts (or a run) and print the table; optionally write JSON."""
    from training.animation_infer import load_animation_models
    from training.checkpoints import has_checkpoint
    from training.face_params import load_params
    from training.head.build import build_head
    from training.train_face import load_face_model

    ap = argparse.ArgumentParser(prog="python -m training.evaluate.animation_eval",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="the capture dataset (for the hidden labels)")
    ap.add_argument("--run", default="artifacts/animation", help="model (artifact or run dir)")
    ap.add_argument("--ablation", default="artifacts/animation",
                    help="the no-style model: artifact folder (no_style) or run directory")
    ap.add_argument("--face", default="artifacts/face", help="face artifacts (params, decoders)")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args(argv)
    params = load_params(Path(args.face) / "params.npz")
    models, _ = load_animation_models(args.run)
    ab_name = "no_style" if has_checkpoint(args.ablation, "no_style") else "animation"
    ablation = {**models, **load_animation_models(args.ablation, ab_name)[0]}
    presets_file = Path(args.run) / "presets.json"
    if not presets_file.is_file():
        print(f"error: {presets_file} is missing; run 'avatar animation-artifacts'",
              file=sys.stderr)
        return 1
    presets = {k: np.array(v["z_style"], np.float32)
               for k, v in json.loads(presets_file.read_text()).items()}
    geometry = LipGeometry(build_head()[0], load_face_model(args.face, "mouth")[0],
                           load_face_model(args.face, "eyes")[0])
    result = evaluate_animation(args.data, params, models, ablation, geometry, presets)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
