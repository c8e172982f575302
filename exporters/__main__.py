"""``python -m exporters``: export trained models to ONNX and prove them against torch.

* ``python -m exporters face --artifacts artifacts/face --out DIR`` exports the mouth and eye
  decoders of the face-model artifacts (``training/face_artifacts.py``) to
  ``DIR/face_{mouth,eyes}_decoder.onnx`` and prints each parity check's max abs error.

* ``python -m exporters animation --artifacts artifacts/animation --out DIR`` exports the
  animation net, both prior decoders and the 2D style decoder (``exporters/animation.py``) to
  ``DIR/<role>.onnx``, with their receptive fields in the metadata, and prints each parity check.

* ``python -m exporters renderer --artifacts artifacts/renderer --out DIR [--with-plate]``
  exports the neural renderer (``exporters/renderer.py``) to ``DIR/renderer_unet.onnx``: the
  RGBA graph, or with ``--with-plate`` also the composite over a plate, with a parity check.

* ``python -m exporters reference-unet --out FILE`` exports an untrained paper-profile renderer
  (5 levels, 64 filters, factor 4; the same graph as the trained one, random weights) for the
  reference path of ``avatar bench``: its speed is the paper U-Net's, its pictures mean nothing.

* ``python -m exporters tier --bundle DIR --artifacts artifacts/renderer_light`` adds the light
  quality tier's refiner to an existing bundle (``exporters/tiers.py``).

* ``python -m exporters tiny-bundle --out DIR [--size 128]`` writes the tiny test bundle
  (``exporters/tiny_bundle.py``): untrained tiny-preset models through the same bundle writer,
  for server and client tests that check mechanics.

The bundle builder is ``avatar export`` (``exporters/bundle.py``, ``exporters/cli.py``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from avatar_runtime.errors import AvatarError


def _face(args: argparse.Namespace) -> int:
    from exporters.face import export_face_decoder
    from training.models.face_vae import REGIONS
    from training.train_face import load_face_model

    for region in REGIONS:
        model, meta = load_face_model(args.artifacts, region)
        path, report = export_face_decoder(
            model, region, args.out, data_hash=meta.get("data_hash", "unknown")
        )
        _print_report(path, report)
    return 0


def _print_report(path: Path, report) -> None:
    size_mb = path.stat().st_size / 1e6
    print(f"{path}: {size_mb:.1f} MB, parity max abs error {report.max_abs_error:.2e} "
          f"(tolerance {report.atol:g}; per output "
          + ", ".join(f"{k} {v:.2e}" for k, v in report.per_output.items()) + ")")


def _animation(args: argparse.Namespace) -> int:
    from exporters.animation import export_animation
    from training.animation_infer import load_animation_models

    models, meta = load_animation_models(args.artifacts, "animation")
    for path, report in export_animation(models, args.out,
                                         data_hash=meta.get("data_hash", "unknown")).values():
        _print_report(path, report)
    return 0


def _renderer(args: argparse.Namespace) -> int:
    from exporters.renderer import export_renderer
    from training.train_renderer import load_renderer

    model, meta = load_renderer(args.artifacts, "renderer")
    size = args.size or int(meta.get("size", 256))
    path, report = export_renderer(model, args.out, size=size, meta=meta,
                                   with_plate=args.with_plate)
    _print_report(path, report)
    return 0


def _reference_unet(args: argparse.Namespace) -> int:
    import shutil
    import tempfile

    import torch

    from exporters.renderer import export_renderer
    from training.configs import renderer_preset, to_dict
    from training.models.renderer_unet import NeuralRenderer

    torch.manual_seed(0)
    config = renderer_preset("paper")
    model = NeuralRenderer(**to_dict(config.net)).eval()
    with tempfile.TemporaryDirectory() as tmp:
        path, report = export_renderer(model, tmp, size=args.size, meta={"config": {
            "net": to_dict(config.net)}, "data_hash": "untrained-reference"})
        args.out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(path), args.out)
    _print_report(args.out, report)
    return 0


def _tier(args: argparse.Namespace) -> int:
    from exporters.tiers import add_light_tier

    report = add_light_tier(args.bundle, args.artifacts)
    print(f"{report['path']}: {report['bytes'] / 1e6:.1f} MB, parity max abs error "
          f"{report['parity']:.2e}; evaluation {report['evaluation']}")
    return 0


def _tiny_bundle(args: argparse.Namespace) -> int:
    from exporters.tiny_bundle import build_tiny_bundle

    report = build_tiny_bundle(args.out, size=args.size, seed=args.seed)
    print(f"wrote {report['path']}: {report['files']} files, {report['bytes'] / 1e6:.1f} MB; "
          f"proof {report['proof']['frames']} frames")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the exporter command line; returns the exit status."""
    parser = argparse.ArgumentParser(prog="python -m exporters", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("face", help="export the face decoders to ONNX, with parity checks")
    p.add_argument("--artifacts", type=Path, default=Path("artifacts/face"),
                   help="folder with mouth/eyes .safetensors + .json (default artifacts/face)")
    p.add_argument("--out", type=Path, required=True, help="where the .onnx files go")
    p.set_defaults(func=_face)
    p = sub.add_parser("animation", help="export the animation models to ONNX, with parity")
    p.add_argument("--artifacts", type=Path, default=Path("artifacts/animation"),
                   help="folder with animation.safetensors + .json (default artifacts/animation)")
    p.add_argument("--out", type=Path, required=True, help="where the .onnx files go")
    p.set_defaults(func=_animation)
    p = sub.add_parser("renderer", help="export the neural renderer to ONNX, with parity")
    p.add_argument("--artifacts", type=Path, default=Path("artifacts/renderer"),
                   help="folder with renderer.safetensors + .json (default artifacts/renderer)")
    p.add_argument("--out", type=Path, required=True, help="where the .onnx file goes")
    p.add_argument("--size", type=int, help="frame size of the parity check (default: the "
                   "size it was trained at)")
    p.add_argument("--with-plate", action="store_true",
                   help="also take i_backg and output i_out, the composite over it")
    p.set_defaults(func=_renderer)
    p = sub.add_parser("reference-unet",
                       help="export an untrained paper-profile renderer for avatar bench")
    p.add_argument("--out", type=Path, default=Path("runs/reference/renderer_unet_paper.onnx"))
    p.add_argument("--size", type=int, default=256, help="parity-check size (default 256)")
    p.set_defaults(func=_reference_unet)
    p = sub.add_parser("tier", help="add the light quality tier's refiner to a bundle")
    p.add_argument("--bundle", default="avatars/default", help="the bundle directory")
    p.add_argument("--artifacts", default="artifacts/renderer_light",
                   help="the tier's renderer artifact (avatar distill-renderer)")
    p.set_defaults(func=_tier)
    p = sub.add_parser("tiny-bundle", help="the tiny test bundle: untrained tiny-preset models, "
                       "exported and proved like a real one (for tests of mechanics)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--size", type=int, default=128, help="output size (default 128)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_tiny_bundle)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (AvatarError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
