"""Benchmark: two or more ONNX models of one role timed interleaved, in one process.

On a machine whose speed drifts (this one's did by a quarter within an hour, docs/performance.md),
only an interleaved A/B says which model is faster. Runs each file in turn, ``--rounds`` times,
on random inputs of the given size, with the runtime's session options for that role.

    .venv/bin/python benchmarks/bench_onnx_ab.py A.onnx B.onnx [--size 256] [--rounds 6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.profiles import get_profile


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="+")
    parser.add_argument("--size", type=int, default=256, help="H and W for symbolic sizes")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--runs", type=int, default=30, help="timed runs per round")
    parser.add_argument("--profile", default="cpu")
    args = parser.parse_args()
    print(machine_line())
    profile = get_profile(args.profile)
    models = {}
    for path in args.models:
        probe = OnnxModel(path, profile=profile)
        models[path] = OnnxModel(path, profile=profile.for_role(probe.metadata.get("role", "")))
    rng = np.random.default_rng(0)
    def shape(dims) -> list[int]:  # batch 1, every other symbolic size --size
        return [d if isinstance(d, int) else 1 if i == 0 else args.size for i, d in enumerate(dims)]

    feeds = {path: {name: rng.random(shape(info.shape), dtype=np.float32)
                    for name, info in model.inputs.items()} for path, model in models.items()}
    times: dict[str, list[float]] = {p: [] for p in models}
    for _ in range(args.rounds):
        for path, model in models.items():
            for _ in range(5):
                model(**feeds[path])
            t0 = time.perf_counter()
            for _ in range(args.runs):
                model(**feeds[path])
            times[path].append((time.perf_counter() - t0) / args.runs * 1e3)
    for path, t in times.items():
        print(f"{path}: median {np.median(t):.2f} ms per run over {args.rounds} rounds "
              f"({', '.join(f'{x:.1f}' for x in t)})")


if __name__ == "__main__":
    main()
