"""The fidelity figures of an ``avatar build``, beside the shipped default's committed ones.

Issue 24 asks that a default rebuilt from a capture keep every fidelity figure of today's
truth-trained default, measured the same way. This scores a build's work folder with the
evaluations the default's artifacts were scored with:

* **lip sync** (``animation_eval.lip_sync``): the animation net against the viseme-lookup
  baseline on the validation windows of the build's own face parameters (the lip vertices of
  the build's fitted head, through the frontal camera at 256^2), and the ratio of the two;
* **probe** (``animation_eval.probe_accuracy``): z_style of the hidden-style segments to their
  labels, beside the same probe on an untrained encoder;
* **transfer** (``animation_eval.transfer``): every shipped preset speaks the six evaluation
  sentences and a classifier of the truth windows' motion statistics names the style. A build's
  presets are numbered clusters (no labels), whatever names ``--preset-name`` gave them; each
  is named here after the hidden style most of its k-means cluster's training windows have
  (``name_clusters``), the evaluator's naming, which it prints as ``--preset-name`` flags. The
  table gives how many presets it scored: the build chooses k by silhouette;
* **renderer** (``render_eval.evaluate_set``): PSNR, SSIM, matte IoU and matte L1 of I_out on
  the validation frames of every camera, beside the raw raster composited by its binary mask
  (the IoU thresholds the matte at 0.5, so a haze over the background shows only in the L1).

The hidden labels come from the shoot's truth folder (``--truth``), which nothing in the build
reads. The matte is scored as the default's was, against the shoot's true mattes
(``training.capture.true_mattes`` replays them from the truth and checks the replay against the
capture's frames), and also against the build's own masks, estimated by plate difference, which
cap the IoU. Two things differ from the default's evaluation and are printed with the table: a
build trains no no-style ablation, and trains on the estimated masks where the default trained
on the synthetic truth's. There is no held-out camera: the build trains on every camera of the
capture.

    .venv/bin/python benchmarks/eval_build.py --work runs/default-rebuilt.build \\
        --truth runs/default-capture.truth [--synth-config cpu] [--json runs/eval-build.json]

``--renderer-only`` scores the renderer alone, where its stage ran, and keeps the figures beside
its weights for the full run on another machine (``RENDERER_FIGURES``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from machine import machine_line, write_json  # noqa: E402


def named_presets(work: Path, models, params, truth: Path) -> tuple[dict[str, np.ndarray], dict]:
    """The shipped presets under their evaluator names, and the naming: cluster
    (``style-<i>``) -> evaluator name, whatever the build named the preset."""
    from training.evaluate.animation_eval import majority_labels, name_clusters
    from training.evaluate.hidden import load_hidden_styles
    from training.style_presets import find_presets

    shipped = json.loads((work / "presets" / "presets.json").read_text())
    z = {p["cluster"]: np.array(p["z_style"], np.float32) for p in shipped.values()}
    # the build's clustering again (seeded): cluster i is the preset of "cluster" i + 1
    found = find_presets(models, params, k=len(z))
    styles = [str(s) for s in load_hidden_styles(truth, next(iter(params.x)))["styles"]]
    names = name_clusters(found.assign, majority_labels(truth, found.spans), styles, k=len(z))
    return ({names[i]: z[i + 1] for i in range(len(z))},
            {f"style-{i + 1}": names[i] for i in range(len(z))})


def animation_figures(work: Path, truth: Path) -> dict[str, Any]:
    from exporters.capture_build import training_params
    from training.animation_infer import load_animation_models
    from training.data.dataset import CaptureDataset
    from training.evaluate.animation_eval import LipGeometry, evaluate_animation
    from training.face_params import load_params
    from training.train_face import load_face_model

    params = load_params(work / "face" / "params.npz")
    models, _ = load_animation_models(work / "animation")
    # the presets are clusters of every training window, the speech takes' too
    trained = training_params(work)
    presets, naming = named_presets(work, models, trained, truth)
    head = CaptureDataset(work / "dataset").head()[0]
    geometry = LipGeometry(head, load_face_model(work / "face", "mouth")[0],
                           load_face_model(work / "face", "eyes")[0])  # fmt: skip
    result = evaluate_animation(truth, params, models, None, geometry, presets)
    seconds = {"takes": sum(len(x) for x in params.x.values()) / params.fps,
               "speech takes": sum(len(x) for k, x in trained.x.items()
                                   if k not in params.x) / params.fps}  # fmt: skip
    return {**result, "preset_names": naming, "trained_on_s": seconds}


RENDERER_FIGURES = "eval_build.json"
"""The renderer's figures, kept beside its weights (``<work>/renderer/``) with their hash: they
read the dataset's frames and the render pairs, which a resumed build on a fresh machine no
longer has once the renderer is done (``scripts/rebuild_default.sh`` keeps the renderer
stage, not the dataset)."""


def renderer_figures(work: Path, truth: Path | None = None, capture: Path | None = None,
                     synth_config: str | None = None) -> dict[str, dict[str, float]]:
    """``evaluate_set`` on the renderer's validation pairs, or the figures kept for these
    weights (``RENDERER_FIGURES``). With the shoot's ``truth`` and ``capture``, the matte is
    also scored against the shoot's true mattes (``iou_true``, ``true_mattes``)."""
    import hashlib

    from training.capture.true_mattes import true_mattes
    from training.configs import RendererTrainConfig, config_from_dict
    from training.data.dataset import CaptureDataset
    from training.evaluate.render_eval import evaluate_set
    from training.renderer_artifacts import validation_loader
    from training.train_renderer import load_renderer, split_pairs

    kept = work / "renderer" / RENDERER_FIGURES
    weights = hashlib.sha256(b"".join(f.read_bytes() for f in
                                      sorted((work / "renderer").glob("*.safetensors"))))
    doc = json.loads(kept.read_text()) if kept.is_file() else {}
    scored_true = "iou_true" in doc.get("figures", {}).get("ours", {})
    pairs = (work / "pairs" / "pairs.json").is_file()
    if doc.get("weights_sha256") == weights.hexdigest() and (scored_true or not pairs
                                                             or truth is None):  # fmt: skip
        print(f"renderer figures: kept in {kept} for these weights", flush=True)
        return doc["figures"]
    if not pairs:
        raise SystemExit(f"error: {work / 'pairs'} is missing and {kept} is not of these "
                         "weights: the renderer is scored on its render pairs and the dataset's "
                         "frames; run this where the renderer stage ran")  # fmt: skip
    ds = CaptureDataset(work / "dataset")
    model, meta = load_renderer(work / "renderer", "renderer")
    _, val = split_pairs(work / "pairs", ds, config_from_dict(RendererTrainConfig,
                                                             meta["config"]))  # fmt: skip
    mattes, replay_db = None, None
    if truth is not None:
        found, replay_db = true_mattes(truth, capture or build_capture(work), ds, ds.split()[1],
                                       synth_config)  # fmt: skip
        print(f"true mattes: the shoot replayed at >= {replay_db:.1f} dB", flush=True)
        mattes = rows_of(val, found)
    figures = evaluate_set({"ours": model}, validation_loader(val), len(val), mattes=mattes)
    write_json(kept, {"weights_sha256": weights.hexdigest(), "machine": machine_line(),
                      "replay_psnr": replay_db, "figures": figures})  # fmt: skip
    return figures


def build_capture(work: Path) -> Path:
    """The capture folder the build in ``work`` was given (its ``state.json``)."""
    return Path(json.loads((work / "state.json").read_text())["capture"])


def rows_of(val, found: dict[tuple[str, str], tuple[int, np.ndarray]]):
    """``evaluate_set``'s ``mattes``: the true mattes of validation pairs ``rows``."""

    def load(rows: np.ndarray) -> np.ndarray:
        out = []
        for i in rows:
            take, cam, f = val.where(i)
            first, masks = found[take, cam]
            out.append(masks[f - first])
        return np.stack(out)

    return load


def default_figures(artifacts: Path) -> dict[str, Any]:
    """Today's default, from its committed evaluations (artifacts/*/eval.json)."""
    anim = json.loads((artifacts / "animation" / "eval.json").read_text())
    rend = json.loads((artifacts / "renderer" / "eval.json").read_text())["results"]
    return {"lip_ratio_vs_lookup": anim["lip_ratio_vs_lookup"],
            "probe": anim["probe"]["accuracy"], "transfer": anim["transfer"]["accuracy"],
            "presets": len(anim["transfer"]["predictable"]["predicted"]),
            "renderer": rend["held-out frames"]}  # fmt: skip


def _scored(figures: dict[str, float], key: str) -> str:
    return f"{figures[key]:.4f}" if key in figures else "not scored"


def _presets(transfer: dict[str, Any]) -> int:
    return len(transfer["predictable"]["predicted"])


def table(build: dict[str, Any], default: dict[str, Any]) -> str:
    r, d = build["renderer"], default["renderer"]
    rows = [
        ("lip error, ours / lookup (lower is better)", f"{default['lip_ratio_vs_lookup']:.3f}",
         f"{build['lip_ratio_vs_lookup']:.3f}"),
        ("probe z_style -> hidden style", f"{default['probe']:.1%}",
         f"{build['probe']['accuracy']:.1%}"),
        ("transfer (predictable statistics)", f"{default['transfer']:.1%}",
         f"{build['transfer']['accuracy']:.1%}"),
        ("presets that transfer scores (6 sentences each)", str(default["presets"]),
         str(_presets(build["transfer"]))),
        ("PSNR, raw raster (validation frames)", f"{d['raster']['psnr']:.2f} dB",
         f"{r['raster']['psnr']:.2f} dB"),
        ("PSNR, renderer (validation frames)", f"{d['ours']['psnr']:.2f} dB",
         f"{r['ours']['psnr']:.2f} dB"),
        ("PSNR gain over the raw raster", f"{d['ours']['psnr'] - d['raster']['psnr']:+.2f} dB",
         f"{r['ours']['psnr'] - r['raster']['psnr']:+.2f} dB"),
        ("matte IoU, raw raster (true mattes)", f"{d['raster']['iou']:.4f}",
         _scored(r["raster"], "iou_true")),
        ("matte IoU, renderer (true mattes)", f"{d['ours']['iou']:.4f}",
         _scored(r["ours"], "iou_true")),
        ("matte IoU, renderer (the build's estimated masks)", "-", _scored(r["ours"], "iou")),
        # IoU thresholds F at 0.5, so a haze over the background shows only in the L1
        ("matte L1, raw raster (true mattes, lower is better)",
         f"{d['raster']['matte_l1']:.4f}", _scored(r["raster"], "matte_l1_true")),
        ("matte L1, renderer (true mattes, lower is better)", f"{d['ours']['matte_l1']:.4f}",
         _scored(r["ours"], "matte_l1_true")),
    ]
    lines = ["| figure | today's default (committed) | this build |", "|---|---|---|"]
    return "\n".join(lines + [f"| {a} | {b} | {c} |" for a, b, c in rows])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, required=True, help="the build's work folder")
    p.add_argument("--truth", type=Path, required=True,
                   help="the shoot's truth folder (its hidden/ style labels)")
    p.add_argument("--artifacts", type=Path, default=ROOT / "artifacts",
                   help="today's default's artifacts (their eval.json)")
    p.add_argument("--capture", type=Path,
                   help="the shoot's capture folder (default: the one the build was given)")
    p.add_argument("--synth-config", metavar="NAME",
                   help="the shoot's config (avatar synth --config), for a truth folder shot "
                   "before it recorded its config (no shoot.json)")
    p.add_argument("--json", type=Path)
    p.add_argument("--renderer-only", action="store_true",
                   help="score the renderer alone and keep its figures beside its weights (run "
                   "it where the renderer stage ran: it reads the render pairs and the frames)")
    args = p.parse_args(argv)
    if args.renderer_only:
        if not (args.work / "renderer" / "renderer.json").is_file():
            print(f"error: {args.work / 'renderer'} is missing; run the renderer stage first "
                  "(avatar build --target renderer)", file=sys.stderr)
            return 1
        print(machine_line(), flush=True)
        figures = renderer_figures(args.work, args.truth, args.capture, args.synth_config)
        print(json.dumps(figures, indent=1))
        return 0
    for need in ("face/params.npz", "presets/presets.json", "renderer/renderer.json"):
        if not (args.work / need).is_file():
            print(f"error: {args.work / need} is missing; finish the build first "
                  "(avatar build resumes)", file=sys.stderr)
            return 1
    if not (args.truth / "hidden").is_dir():
        print(f"error: {args.truth / 'hidden'} is missing; --truth is the shoot's truth folder "
              "(avatar synth writes it beside the capture as <capture>.truth)", file=sys.stderr)
        return 1
    print(machine_line(), flush=True)
    t0 = time.perf_counter()
    build = animation_figures(args.work, args.truth)
    build["renderer"] = renderer_figures(args.work, args.truth, args.capture, args.synth_config)
    default = default_figures(args.artifacts)
    print(table(build, default))
    print(f"\npresets named by their clusters' hidden styles: {build['preset_names']}")
    print("to ship those names: avatar build ... " + " ".join(
        f"--preset-name {k}={v}" for k, v in build["preset_names"].items()))
    print("the animation model trained on (s): " + ", ".join(
        f"{k} {v:.0f}" for k, v in build["trained_on_s"].items()))
    print("not like the default's: no no-style ablation (avatar build trains none); the "
          "build trains on masks estimated by plate difference, the default on the synthetic "
          "truth's (both are scored against the true mattes, the build's replayed from the "
          f"shoot). {time.perf_counter() - t0:.0f} s")
    if args.json:
        write_json(args.json, {"machine": machine_line(), "build": build, "default": default})
    return 0


if __name__ == "__main__":
    sys.exit(main())
