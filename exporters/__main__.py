"""``python -m exporters``: export trained models to ONNX and prove them against torch.

* ``python -m exporters face --artifacts artifacts/face --out DIR`` exports the mouth and eye
  decoders of the face-model artifacts (``training/face_artifacts.py``) to
  ``DIR/face_{mouth,eyes}_decoder.onnx`` and prints each parity check's max abs error.

The bundle builder (``avatar export``) comes with the runtime issue.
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
        size_mb = path.stat().st_size / 1e6
        print(f"{path}: {size_mb:.1f} MB, parity max abs error {report.max_abs_error:.2e} "
              f"(tolerance {report.atol:g}; per output "
              + ", ".join(f"{k} {v:.2e}" for k, v in report.per_output.items()) + ")")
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
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (AvatarError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
