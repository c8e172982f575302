"""The realism check: does a face model trained on real people take the avatar for a face, and
read its mouth?

MediaPipe face mesh (the capture stage's detector, ``training.capture.face_mesh``) runs on
frames of each source, beside the same detector on the two photos that ship in packages
(scikit-image ``astronaut``, matplotlib ``grace_hopper``):

* ``bundle``: an avatar bundle on the runtime path (``Engine``: animator and motion bank, face
  decoders, raster, U-Net), composited over mid-grey as a page would show it;
* ``actor``: the synthetic actor itself, as the capture's frontal camera sees it
  (``CaptureRig``: the "real" head over the clean plate), performing takes in a forced style.

Each source speaks in four styles (neutral, happy, angry, sad) and four head poses (straight,
yaw +-15 degrees, pitch 8 degrees down), added to the pose its motion already has. Reported:

* the share of frames where a face is found, and the face detector's score on them
  (MediaPipe face detection, short range: the model the mesh starts from);
* the inner-lip aperture (landmarks 13 and 14, the inner lip midpoints) over the outer
  eye-corner width (33 and 263): its 95th percentile over the utterances, and its value at
  bilabial closures (the middle frame of each /p b m/ viseme run).

Human reference (docs/realism.md has the sources): an inner-lip opening of about 10-15 mm on
open vowels in conversational speech, over an outer eye-corner width of about 90 mm, is a
ratio of roughly 0.12-0.17; a bilabial closure is 0.

    .venv/bin/python benchmarks/eval_realism.py [--source bundle:avatars/default actor]
        [--seconds 12] [--json runs/eval-realism.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from machine import machine_line, write_json  # noqa: E402

from training.evaluate.realism import (  # noqa: E402
    CLOSED_BELOW,
    HUMAN_RANGE,
    actor_frames,
    aperture_ratio,
    bundle_frames,
    photos,
    summarise,
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", nargs="+", default=[f"bundle:{ROOT / 'avatars' / 'default'}",
                                                   "actor"],
                   help="bundle:PATH (the runtime path) and/or actor (the synthetic capture)")
    p.add_argument("--seconds", type=float, default=12.0, help="seconds per actor take")
    p.add_argument("--size", type=int, default=256, help="actor frame size in pixels")
    p.add_argument("--seed", type=int, default=24)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    from training.capture.face_mesh import MediaPipeDetector

    print(machine_line())
    detector = MediaPipeDetector()
    results: dict[str, dict] = {}
    for name, img in photos().items():
        f = detector.detect(img[None])
        results[name] = {"frames": 1, "detection": float(f.found.mean()),
                         "score_mean": float(f.score[0]),
                         "aperture": float(aperture_ratio(np.nan_to_num(f.points))[0])}
    for src in args.source:
        t0 = time.perf_counter()
        kind, _, path = src.partition(":")
        if kind == "bundle":
            frames = bundle_frames(Path(path or ROOT / "avatars" / "default"), args.seed)
        elif kind == "actor" and not path:
            frames = actor_frames(args.seconds, args.seed, args.size)
        else:
            p.error(f"--source {src!r}: expected bundle:PATH or actor")
        results[src] = summarise(frames, detector)
        results[src]["seconds"] = round(time.perf_counter() - t0, 1)
    print(f"\n| source | frames | found | face score | aperture p95 | at closures (median / "
          f"p90, share < {CLOSED_BELOW}) |")
    print("|---|---|---|---|---|---|")
    for src, r in results.items():
        if "aperture" in r:
            print(f"| {src} (photo) | 1 | {r['detection']:.0%} | {r['score_mean']:.3f} | "
                  f"{r['aperture']:.3f} (as photographed) | - |")
            continue
        print(f"| {src} | {r['frames']} | {r['detection']:.1%} | {r['score_mean']:.3f} (p5 "
              f"{r['score_p05']:.3f}) | {r['aperture_p95']:.3f} | {r['closure_median']:.3f} / "
              f"{r['closure_p90']:.3f}, {r['closed_share']:.0%} of {r['closures']} |")
    print(f"\nhuman range of the aperture ratio on open vowels: {HUMAN_RANGE[0]}-{HUMAN_RANGE[1]}")
    for src, r in results.items():
        if "by_style" in r:
            print(f"{src}: " + ", ".join(f"{s} p95 {v['aperture_p95']:.3f} closed "
                                         f"{v['closure_median']:.3f} found {v['detection']:.0%}"
                                         for s, v in r["by_style"].items()))
    if args.json:
        write_json(args.json, {"machine": machine_line(), "results": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
