"""``avatar export``: the bundle writer on the ``avatar`` command (an ``avatar.commands`` entry
point; ``exporters/bundle.py`` does the work)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _export(args: argparse.Namespace) -> int:
    from exporters.bundle import load_sources, write_bundle

    src = load_sources(args.face, args.animation, args.renderer, size=args.size,
                       background=args.background)
    report = write_bundle(src, args.out, name=args.name)
    proof = report["proof"]
    print(f"wrote {report['path']}: {report['files']} files, {report['bytes'] / 1e6:.1f} MB, "
          f"in {report['seconds']:.0f} s")
    print("ONNX parity (max abs error vs torch): " + ", ".join(
        f"{role} {err:.1e}" for role, err in report["parity"].items()))
    print(f"proof: loaded through avatar_runtime and rendered {proof['frames']} frames "
          f"({proof['expected']} expected) in {proof['seconds']} s")
    return 0


def _build(args: argparse.Namespace) -> int:
    from avatar_runtime.errors import AvatarError
    from exporters.build_presets import cluster_names, parse_preset_names
    from exporters.capture_build import build_from_capture

    if args.out.exists() and not (args.out / "manifest.json").is_file() and any(
            args.out.iterdir()):
        raise AvatarError(f"{args.out} exists and is not a bundle; choose a new --out")
    names = parse_preset_names(args.preset_name) if args.preset_name is not None else None
    doc = build_from_capture(args.capture, args.out, config=args.config, work=args.work,
                             name=args.name, preset_names=names, target=args.target,
                             progress=not args.no_progress)  # fmt: skip
    total = sum(s["seconds"] for s in doc["done"].values())
    if args.target is not None and "proof" not in doc["done"]:
        print(f"ran what {args.target} needs ({total:.0f} s of stage time in all); build again "
              "without --target to finish the bundle")  # fmt: skip
        return 0
    print(f"built {args.out} from {args.capture} ({args.config}) in {total:.0f} s of stage time")
    presets = doc["done"]["presets"]
    unnamed = [c for c in cluster_names(presets["presets"]) if c not in presets["names"]]
    if unnamed:
        print(f"unnamed presets: {', '.join(unnamed)}; watch the avatar speak in each and name "
              "them with --preset-name CLUSTER=NAME (only the presets, export and proof run "
              "again)")  # fmt: skip
    return 0


def register(sub) -> None:
    """Add ``export`` and ``build`` to the ``avatar`` subparsers."""
    p = sub.add_parser("export", help="build an avatar bundle from the trained artifacts")
    p.add_argument("--face", type=Path, default=Path("artifacts/face"))
    p.add_argument("--animation", type=Path, default=Path("artifacts/animation"))
    p.add_argument("--renderer", type=Path, default=Path("artifacts/renderer"))
    p.add_argument("--out", type=Path, default=Path("avatars/default"),
                   help="bundle directory to (re)place (default avatars/default)")
    p.add_argument("--name", default="default", help="bundle name (default 'default')")
    p.add_argument("--size", type=int, help="output size (default: the renderer's training size)")
    p.add_argument("--background", type=Path,
                   help="background plate PNG (default: the synthetic rig's frontal plate)")
    p.set_defaults(func=_export)
    p = sub.add_parser("build", help="a capture folder -> a proven avatar bundle, every stage "
                       "(resumes; docs/capture.md)")
    p.add_argument("capture", type=Path, help="the capture folder (docs/capture.md)")
    p.add_argument("--out", type=Path, required=True, help="the bundle directory, e.g. "
                   "avatars/NAME (replaced when it holds a bundle)")
    p.add_argument("--config", default="tiny", choices=("tiny", "cpu"),
                   help="tiny (tests, minutes) or cpu (an avatar on 2 cores; docs/capture.md)")
    p.add_argument("--work", type=Path, help="the stages' work folder (default OUT.build)")
    p.add_argument("--name", help="the bundle's name (default: the --out folder's)")
    p.add_argument("--preset-name", action="append", metavar="CLUSTER=NAME",
                   help="name a style preset, e.g. style-3=happy (repeat for more; the one "
                   "named neutral is the default style); the names are kept for later runs")
    p.add_argument("--target", metavar="STAGE", help="run only this stage and the stages it "
                   "needs, then stop (e.g. renderer: train it while the dataset is on disk, "
                   "before the speech and animation stages; docs/capture.md has the stages)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_build)
