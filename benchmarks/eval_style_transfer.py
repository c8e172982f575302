"""Style transfer to new sentences, from motion statistics and from rendered pixels, by intensity.

Does a preset's style reach a new sentence, and does it survive the renderer? The actor performs
labelled truth takes (``style_dynamics.evaluation_takes`` with the actor's own style table: each
take in one style, at an intensity drawn from the actor's range, new script sentences), encoded
by the face model. Two classifiers learn the style from their 4 s windows:

* **statistics**: the transfer evaluation's predictable motion statistics (mean and spread of b,
  mean pose: ``animation_eval.PREDICTABLE``);
* **pixels**: the windows rendered by the avatar (``Engine.render``: decoders, raster, U-Net),
  every second frame; each frame over grey, in grey levels at 48x48, projected on the truth
  frames' 40 principal components; a window is the mean and spread of its frames' components.

Each of the bundle's presets then speaks the evaluation's six sentences (not in the training
script) at intensities 0.5, 1 and 1.5, on the runtime's path (``Animator.whole`` with the
motion bank's latents, as a session speaks; one motion draw per sequence); both classifiers
name the result's style, and a hit is the preset's evaluator name (``happy_2`` counts as
happy). Beside them: the statistics classifier on the animation net alone (the priors' mean
motion, ``animate``: what ``animation_eval``'s transfer measures), the statistics figure over
``--draws`` motion draws (mean and range: one draw of 36 sequences moves it by several points),
and each classifier's own accuracy on truth windows of held-out takes (can the style be read
at all?).

``--strength shipped cycle`` also evaluates the presets pushed from neutral by their
cycle-consistent gains (``style_presets.apply_strength``: the least push at which the style
encoder reads the net's output back as the preset; found without labels), beside the presets
as shipped, in the same run. The bundle keeps no centres, so on a bundle whose presets are
already pushed (the default since 2026-12-22) ``cycle`` pushes them again: the read-back is
not a fixed point (the default's shipped presets would get gains 1 to 2 once more).

    .venv/bin/python benchmarks/eval_style_transfer.py [--takes 4] [--strength shipped cycle]
        [--json runs/transfer.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from machine import machine_line, write_json  # noqa: E402

INTENSITIES = (0.5, 1.0, 1.5)
PIXELS = 48
COMPONENTS = 40


def pixel_frames(rgba: np.ndarray) -> np.ndarray:
    """(N, H, W, 4) uint8 -> (N, PIXELS^2) grey levels in [0, 1], composited over mid-grey."""
    from PIL import Image

    a = rgba[..., 3:].astype(np.float32) / 255.0
    grey = (rgba[..., :3].astype(np.float32) @ np.float32([0.299, 0.587, 0.114]))[..., None]
    over = (grey * a + 127.5 * (1 - a))[..., 0]  # (N, H, W)
    small = [np.asarray(Image.fromarray(f.astype(np.uint8)).resize((PIXELS, PIXELS),
                                                                    Image.BOX)) for f in over]
    return np.stack(small).reshape(len(rgba), -1).astype(np.float32) / 255.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=ROOT / "avatars" / "default")
    p.add_argument("--artifacts", type=Path, default=ROOT / "artifacts")
    p.add_argument("--takes", type=int, default=4, help="truth takes per style")
    p.add_argument("--seconds", type=float, default=20.0, help="seconds per truth take")
    p.add_argument("--seed", type=int, default=24)
    p.add_argument("--strength", nargs="+", choices=("shipped", "cycle"), default=["shipped"],
                   help="the presets to evaluate: as shipped, and/or pushed from neutral by "
                        "their cycle-consistent gains (style_presets.apply_strength)")
    p.add_argument("--draws", type=int, default=5,
                   help="motion-bank draws for the statistics figure's spread (the pixels and "
                        "the main row use the first)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error("--draws must be >= 1")
    from sklearn.decomposition import PCA

    from avatar_runtime.bundle.manifest import Manifest
    from avatar_runtime.session.engine import Engine
    from training.animation_infer import animate, load_animation_models
    from training.data.styles import STYLES
    from training.evaluate.animation_eval import (
        PREDICTABLE,
        WINDOW,
        LipGeometry,
        linear_classifier,
        motion_features,
        preset_style,
        probe_accuracy,
        sentence_visemes,
    )
    from training.evaluate.style_dynamics import evaluation_takes
    from training.head.build import build_head
    from training.train_face import load_face_model

    print(machine_line())
    t0 = time.perf_counter()
    manifest = Manifest.load_json((args.bundle / "manifest.json").read_bytes())
    presets = {n: np.asarray(s.z_style, np.float32) for n, s in manifest.styles.items()}
    neutral = presets.get("neutral", np.zeros(128, np.float32))
    models, _ = load_animation_models(args.artifacts / "animation")
    geometry = LipGeometry(build_head()[0], load_face_model(args.artifacts / "face", "mouth")[0],
                           load_face_model(args.artifacts / "face", "eyes")[0])
    xs, take_labels = evaluation_takes(args.artifacts / "face", args.takes, args.seconds,
                                       args.seed, dynamics=False, intensity=None,
                                       cache=ROOT / "runs" / "style-transfer")
    cols = list(PREDICTABLE)
    spans, labels, groups = [], [], []
    for i, x in enumerate(xs):
        for s in range(0, len(x) - WINDOW + 1, WINDOW // 2):
            spans.append((i, s))
            labels.append(int(take_labels[i]))
            groups.append(i)
    labels, groups = np.array(labels), np.array(groups)
    stats = np.stack([motion_features(xs[i][s:s + WINDOW], geometry, manifest.fps)[cols]
                      for i, s in spans])

    sentences = sentence_visemes()
    variants = {"shipped": presets}
    gains = {}
    if "cycle" in args.strength:
        from training.face_params import load_params
        from training.style_presets import apply_strength, script_visemes

        pushed = apply_strength(models, {n: {"z_style": z} for n, z in presets.items()},
                                script_visemes(load_params(args.artifacts / "face" / "params.npz")))
        gains = {n: p["gain"] for n, p in pushed.items()}
        variants["cycle"] = {n: np.asarray(p["z_style"], np.float32) for n, p in pushed.items()}
        print("cycle-consistent preset gains: " + ", ".join(f"{n} {v:g}"
                                                           for n, v in gains.items()))
    variants = {k: v for k, v in variants.items() if k in args.strength}

    def generate(engine: Engine, chosen: dict[str, np.ndarray]) -> tuple[dict, dict, list]:
        """(net alone, runtime path, the runtime path with the other motion draws)."""
        styles_at = {(name, i): (1 - i) * neutral + i * z
                     for name, z in chosen.items() for i in INTENSITIES}
        net = {k: [animate(models, v, z) for v in sentences] for k, z in styles_at.items()}
        runs = []
        for draw in range(args.draws):
            rng = np.random.default_rng(args.seed + draw)
            runs.append({k: [engine.animator.whole(v, z, engine.motion.latents(z, len(v), rng))
                             for v in sentences] for k, z in styles_at.items()})
        return net, runs[0], runs[1:]

    with Engine(args.bundle) as engine:
        if engine.motion is None:
            raise SystemExit(f"{args.bundle} has no motion bank: the runtime path needs one")
        made = {k: generate(engine, v) for k, v in variants.items()}
        n_seq = len(made) * (1 + args.draws) * len(presets) * len(INTENSITIES) * len(sentences)
        print(f"performed {len(xs)} truth takes and {n_seq} sequences "
              f"({time.perf_counter() - t0:.0f} s)")
        t1 = time.perf_counter()
        frames = [pixel_frames(np.concatenate([engine.render(x[j:j + 50:2])
                                               for j in range(0, len(x), 50)])) for x in xs]
        n_truth = sum(len(f) for f in frames)
        made_px = {var: {k: [pixel_frames(engine.render(x[::2])) for x in seqs]
                         for k, seqs in run.items()} for var, (_, run, _) in made.items()}
        n_made = sum(len(f) for m in made_px.values() for seqs in m.values() for f in seqs)
        render_s = time.perf_counter() - t1
    print(f"rendered {n_truth} truth and {n_made} generated frames at "
          f"{engine.size[0]} px in {render_s:.0f} s")
    pca = PCA(COMPONENTS, random_state=0).fit(np.concatenate(frames))

    def pixel_features(f: np.ndarray) -> np.ndarray:
        c = pca.transform(f)
        return np.concatenate([c.mean(0), c.std(0)])

    def statistics_of(seqs: dict) -> Callable[[tuple[str, float]], list[np.ndarray]]:
        return lambda k: [motion_features(x, geometry, manifest.fps)[cols] for x in seqs[k]]

    pixels = np.stack([pixel_features(frames[i][s // 2:(s + WINDOW) // 2]) for i, s in spans])
    result = {"machine": machine_line(), "truth_takes": len(xs), "truth_windows": len(spans),
              "sentences": len(sentences), "presets": list(presets), "intensities": INTENSITIES,
              "render_s": render_s, "frames_rendered": n_truth + n_made, "styles": list(STYLES),
              "cycle_gains": gains}
    classifiers = {"statistics": stats, "pixels": pixels}
    fitted = {k: linear_classifier().fit(v, labels) for k, v in classifiers.items()}
    result["classifier_cv_accuracy"] = {k: probe_accuracy(v, labels, groups, folds=min(6, len(xs)))
                                        for k, v in classifiers.items()}
    def accuracy(clf: str, of: Callable, i: float) -> tuple[float, dict[str, list[str]]]:
        named = {name: [STYLES[c] for c in fitted[clf].predict(np.stack(of((name, i))))]
                 for name in presets}
        return float(np.mean([s == preset_style(n) for n, got in named.items()
                              for s in got])), named

    rows = []
    for var, (net, run, more) in made.items():
        for kind, clf, of in (
                ("statistics", "statistics", statistics_of(run)),
                ("statistics_net_alone", "statistics", statistics_of(net)),
                ("pixels", "pixels", lambda k, var=var: [pixel_features(f)
                                                         for f in made_px[var][k]])):
            out = {}
            for i in INTENSITIES:
                acc, named = accuracy(clf, of, i)
                out[f"i={i:g}"] = {"accuracy": acc, "predicted": named}
            result[f"{var}/{kind}"] = out
            rows.append((var, kind, clf))
        # the statistics over every motion draw: how much the figure owes to one draw
        result[f"{var}/statistics_draws"] = {
            f"i={i:g}": [result[f"{var}/statistics"][f"i={i:g}"]["accuracy"]]
            + [accuracy("statistics", statistics_of(r), i)[0] for r in more]
            for i in INTENSITIES}

    print(f"\ntruth: {len(xs)} takes of {args.seconds:g} s (seed {args.seed}), {len(spans)} "
          f"windows; {len(presets)} presets x {len(sentences)} sentences")
    print("| presets | classifier | own CV on truth | "
          + " | ".join(f"transfer, i = {i:g}" for i in INTENSITIES) + " |")
    print("|---|---|---|" + "---|" * len(INTENSITIES))
    for var, kind, clf in rows:
        r = result[f"{var}/{kind}"]
        print(f"| {var} | {kind} | {result['classifier_cv_accuracy'][clf]:.1%} | "
              + " | ".join(f"{r[f'i={i:g}']['accuracy']:.1%}" for i in INTENSITIES) + " |")
    for var in made:
        draws = result[f"{var}/statistics_draws"]
        cells = [f"{np.mean(d):.1%} ({min(d):.1%}-{max(d):.1%})" for d in draws.values()]
        print(f"| {var} | statistics, mean of {args.draws} motion draws | | "
              + " | ".join(cells) + " |")
    for var, kind, _ in rows:
        if kind != "statistics_net_alone":
            print(f"\n{var}, {kind}, i = 1:")
            for name, got in result[f"{var}/{kind}"]["i=1"]["predicted"].items():
                print(f"  {name}: {', '.join(got)}")
    print(f"\n({time.perf_counter() - t0:.0f} s in all)")
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
