"""Style intensity against the style's measured effect, on the default avatar's models.

Each preset of ``avatars/default`` speaks the evaluation's six sentences (not in the training
script; ``training/evaluate/animation_eval.SENTENCES``) at intensities 0 to 1.5, with the
runtime's blend ``(1 - i) z_neutral + i z_style`` (``Engine.z_style``). The style's effect is
measured as the transfer evaluation measures a style, from the motion statistics of the result
(``PREDICTABLE``: mean and spread of b, mean pose). They are standardized by their spread over
the sentences spoken in neutral, then compared with neutral. The table gives that distance,
and the share of the full preset's (i = 1) distance each intensity reaches.

    .venv/bin/python benchmarks/eval_intensity.py [--json runs/eval-intensity.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from machine import machine_line, write_json  # noqa: E402

INTENSITIES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bundle", type=Path, default=ROOT / "avatars" / "default")
    p.add_argument("--artifacts", type=Path, default=ROOT / "artifacts")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    from avatar_runtime.bundle.manifest import Manifest
    from training.animation_infer import animate, load_animation_models
    from training.evaluate.animation_eval import (
        PREDICTABLE,
        LipGeometry,
        motion_features,
        sentence_visemes,
    )
    from training.head.build import build_head
    from training.train_face import load_face_model

    print(machine_line())
    manifest = Manifest.load_json((args.bundle / "manifest.json").read_bytes())
    presets = {n: np.asarray(s.z_style, np.float32) for n, s in manifest.styles.items()}
    if "neutral" not in presets:
        raise SystemExit(f"{args.bundle} has no preset named neutral to scale from")
    models, _ = load_animation_models(args.artifacts / "animation")
    geometry = LipGeometry(build_head()[0], load_face_model(args.artifacts / "face", "mouth")[0],
                           load_face_model(args.artifacts / "face", "eyes")[0])
    sentences = sentence_visemes()
    cols = list(PREDICTABLE)

    def stats(z: np.ndarray) -> np.ndarray:
        return np.stack([motion_features(animate(models, v, z), geometry, manifest.fps)[cols]
                         for v in sentences])

    neutral = stats(presets["neutral"])
    scale = neutral.std(0) + 1e-6
    base = neutral.mean(0)
    rows = {}
    for name, z in presets.items():
        if name == "neutral":
            continue
        dist = [float(np.linalg.norm((stats((1 - i) * presets["neutral"] + i * z).mean(0)
                                      - base) / scale)) for i in INTENSITIES]  # fmt: skip
        rows[name] = dist
    print("effect: the distance of the motion statistics from neutral's, in neutral's spread "
          "over the sentences (share of the preset's own, at i = 1)")
    print("| preset | " + " | ".join(f"i = {i:g}" for i in INTENSITIES) + " |")
    print("|---|" + "---|" * len(INTENSITIES))
    for name, dist in rows.items():
        full = dist[INTENSITIES.index(1.0)]
        cells = [f"{d:.2f} ({d / full:.2f})" for d in dist]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.json:
        write_json(args.json, {"machine": machine_line(), "intensities": INTENSITIES,
                               "effect": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
