"""The neural renderer's ``avatar`` subcommands (docs/renderer.md):

* ``avatar render-pairs --data DIR --out PAIRS`` renders I_orig for every frame and capture
  camera from the face artifacts, and the synthetic actor's held-out view;
* ``avatar train-renderer --data DIR --pairs PAIRS --out RUN [--config cpu] [--ablation NAME]``
  trains (or resumes) a renderer run; the ablations are the paper's Fig. 8 changes;
* ``avatar renderer-info`` prints each preset's parameters and GFLOP per frame;
* ``avatar renderer-artifacts --run RUN --ablation NAME=RUN ...`` evaluates the runs and writes
  ``artifacts/renderer`` (weights, scores, figures);
* ``avatar distill-renderer --out RUN`` trains the lighter quality tier from the bundle's full
  renderer and writes ``artifacts/renderer_light`` (``training/distill_renderer.py``).
"""

from __future__ import annotations

import argparse

from avatar_runtime.errors import AvatarError


def _render_pairs(args: argparse.Namespace) -> int:
    from training.data.render_pairs import build_render_pairs

    doc = build_render_pairs(args.data, args.face, args.out, heldout=not args.no_heldout,
                             progress=not args.no_progress)
    print(f"wrote {args.out}: {sum(doc['takes'].values())} frames x {len(doc['cameras'])} "
          f"cameras in {doc['build_seconds']} s")
    return 0


def _train_renderer(args: argparse.Namespace) -> int:
    from training.configs import renderer_preset
    from training.train_renderer import train_renderer

    overrides = {k: v for k, v in (("steps", args.steps), ("vgg_weights", args.vgg),
                                   ("holdout_camera", args.holdout_camera)) if v is not None}
    try:
        config = renderer_preset(args.config, ablation=args.ablation or "", **overrides)
        metrics = train_renderer(args.data, args.pairs, args.out, config, fresh=args.fresh,
                                 progress=not args.no_progress)
    except (ValueError, KeyError, OSError) as exc:
        raise AvatarError(str(exc)) from exc
    print(f"renderer trained: val PSNR {metrics['psnr']:.2f} dB, matte IoU "
          f"{metrics['iou']:.4f}; checkpoint in {args.out}")
    return 0


def _renderer_info(args: argparse.Namespace) -> int:
    from training.configs import RENDERER_PRESETS, to_dict
    from training.models.renderer_unet import NeuralRenderer, parameter_count, renderer_flops

    for name, config in RENDERER_PRESETS.items():
        model = NeuralRenderer(**to_dict(config.net))
        flops = ", ".join(f"{renderer_flops(model, s) / 1e9:.2f} GFLOP @{s}^2" for s in args.size)
        print(f"{name}: {config.net.levels} levels, {config.net.filters} filters, factor "
              f"{config.net.factor}: {parameter_count(model) / 1e6:.2f} M parameters, {flops}")
    return 0


def _renderer_artifacts(args: argparse.Namespace) -> int:
    from training.renderer_artifacts import write_renderer_artifacts

    ablations = {}
    for item in args.ablation:
        name, sep, run = item.partition("=")
        if not sep:
            raise AvatarError(f"--ablation wants NAME=RUN, got {item!r}")
        ablations[name] = run
    write_renderer_artifacts(args.data, args.pairs, args.run, ablations, args.out, docs=args.docs)
    print(f"wrote {args.out}" + (f" and figures in {args.docs}" if args.docs else ""))
    return 0


def _distill_renderer(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from training.distill_renderer import distill, evaluate, render_pairs, save_artifact

    cache = Path(args.out) / "pairs.npz"
    if cache.is_file():
        data = dict(np.load(cache))
    else:
        data = render_pairs(args.bundle, Path(args.face) / "params.npz")
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **data)
    print(f"{len(data['train_raster'])} training and {len(data['val_raster'])} held-out frames")
    model = distill(data, args.out, steps=args.steps, report=lambda line: print(line, flush=True))
    metrics = evaluate(model, data)
    data_hash = str(np.load(Path(args.face) / "params.npz")["data_hash"])
    save_artifact(model, args.artifacts, metrics, data_hash=data_hash)
    print(json.dumps(metrics))
    print(f"wrote {args.artifacts}")
    return 0


def add_renderer_commands(sub) -> None:
    """Register the renderer's subcommands on the ``avatar`` parser's subparsers."""
    p = sub.add_parser("render-pairs", help="render I_orig of every captured frame (renderer "
                       "training pairs) and the held-out view")
    p.add_argument("--data", required=True, help="the capture dataset")
    p.add_argument("--face", default="artifacts/face", help="face artifacts (artifacts/face)")
    p.add_argument("--out", required=True, help="the pairs directory to write")
    p.add_argument("--no-heldout", action="store_true",
                   help="no held-out view (a real capture: hold out a camera instead)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=_render_pairs)
    p = sub.add_parser("train-renderer", help="train the neural renderer (resumes a run)")
    p.add_argument("--data", required=True, help="the capture dataset")
    p.add_argument("--pairs", required=True, help="the render-pairs directory")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--config", default="cpu", choices=("tiny", "cpu", "paper"),
                   help="preset (default cpu; training/configs.py)")
    p.add_argument("--ablation", choices=("no-mask-reg", "direct"),
                   help="the paper's ablations: without E_pri and E_bin, or without the "
                   "explicit beta weighting")
    p.add_argument("--steps", type=int, help="override the preset's steps")
    p.add_argument("--vgg", help="torchvision VGG-16 weights file for the perceptual term "
                   "(default: the pyramid SSIM + L1 substitute)")
    p.add_argument("--holdout-camera", help="keep this capture camera out of training")
    p.add_argument("--fresh", action="store_true", help="discard the run's checkpoint first")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train_renderer)
    p = sub.add_parser("renderer-info", help="parameters and GFLOP per frame of each preset")
    p.add_argument("--size", type=int, nargs="+", default=[256, 512], help="frame sizes")
    p.set_defaults(func=_renderer_info)
    p = sub.add_parser("renderer-artifacts",
                       help="evaluate renderer runs; write artifacts/renderer and the figures")
    p.add_argument("--data", required=True, help="the capture dataset")
    p.add_argument("--pairs", required=True, help="the render-pairs directory")
    p.add_argument("--run", required=True, help="the main train-renderer run")
    p.add_argument("--ablation", action="append", default=[], metavar="NAME=RUN",
                   help="an ablation run to compare (repeatable)")
    p.add_argument("--out", default="artifacts/renderer", help="artifact folder")
    p.add_argument("--docs", help="also write the figures and loss curves here")
    p.set_defaults(func=_renderer_artifacts)
    p = sub.add_parser("distill-renderer",
                       help="train the light quality tier from the bundle's renderer (resumes)")
    p.add_argument("--bundle", default="avatars/default", help="the bundle to learn from")
    p.add_argument("--face", default="artifacts/face", help="face artifacts (their params.npz)")
    p.add_argument("--out", required=True, help="run directory (its pairs are cached there)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps (default 3000)")
    p.add_argument("--artifacts", default="artifacts/renderer_light",
                   help="where the fp16 tier goes (artifacts/renderer_light)")
    p.set_defaults(func=_distill_renderer)
