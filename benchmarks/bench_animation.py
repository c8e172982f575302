"""Benchmark: animation inference on onnxruntime, whole utterance vs chunked, as the runtime does.

Exports the animation net and both prior decoders of ``artifacts/animation`` to a temporary
folder, then times, in the same run, for a 10 s utterance (250 frames): the whole-sequence pass
(the baseline), the first chunk alone (what a stream waits for before its first frame) and all
chunks of a stream, for chunks of 25 frames; it also prints the largest difference between the
chunked and the whole result.

    .venv/bin/python benchmarks/bench_animation.py [--artifacts artifacts/animation] [--chunk 25]

Run it on a quiet machine; timings vary about +-15 % run to run.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.animation import Animator
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.profiles import get_profile
from exporters.animation import export_animation
from training.animation_infer import load_animation_models


def _ms(fn, repeats: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", default="artifacts/animation")
    parser.add_argument("--frames", type=int, default=250)
    parser.add_argument("--chunk", type=int, default=25)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    profile = get_profile("cpu")
    torch.set_num_threads(profile.ort_threads)
    print(machine_line())
    print(f"profile cpu: onnxruntime {list(profile.ort_providers)}, {profile.ort_threads} threads")
    models, _ = load_animation_models(args.artifacts, "animation")
    rng = np.random.default_rng(0)
    vis = rng.integers(0, 15, args.frames)
    z = rng.standard_normal(128).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        paths = {r: p for r, (p, _) in export_animation(models, tmp).items()}
        animator = Animator(*(OnnxModel(paths[r], profile=profile) for r in
                              ("animation_net", "eyes_prior_decoder", "pose_prior_decoder")))
        f = animator.fields
        print(f"receptive field {f.receptive_field} frames; Z_eyes 1/{f.eyes_factor}, Z_pose "
              f"1/{f.pose_factor}; decoder context {f.eyes_context}/{f.pose_context} steps")
        whole = animator.whole(vis, z)
        chunked = np.concatenate([p for _, p in animator.stream(vis, z, args.chunk)])
        print(f"chunked vs whole: max abs diff {np.abs(chunked - whole).max():.2e}")
        rows = [
            ("whole utterance (baseline)", args.frames, lambda: animator.whole(vis, z)),
            (f"first chunk of {args.chunk}", args.chunk,
             lambda: animator.frames(vis, z, 0, args.chunk)),
            (f"all chunks of {args.chunk}", args.frames,
             lambda: list(animator.stream(vis, z, args.chunk))),
        ]
        print(f"{args.frames} frames ({args.frames / 25:.1f} s of speech):")
        for name, made, fn in rows:
            med, p95 = _ms(fn, args.repeats)
            print(f"  {name:28s} median {med:7.2f} ms  p95 {p95:7.2f} ms  "
                  f"({med / made * 1e3:.0f} us per frame made)")


if __name__ == "__main__":
    main()
