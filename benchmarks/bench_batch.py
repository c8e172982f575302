"""Does batching frames pay on this CPU? Each stage at batch 1, 2 and 4, interleaved.

    cd benchmarks && ../.venv/bin/python bench_batch.py [--bundle ../avatars/default] [--rounds 15]

Per stage (both face decoders together, the raster, each quality tier's refiner) it prints the
median ms per frame at each batch size, from rounds that interleave the sizes (so a change of
the machine's speed over the run hits them alike). The ``FrameScheduler`` batches frames across
sessions up to the profile's ``batch``; the cpu profile keeps 1 unless this shows a gain.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from machine import machine_line

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from avatar_runtime.session import Engine
    from avatar_runtime.session.engine import EYES, MOUTH

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", type=Path, default=ROOT / "avatars" / "default")
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()
    print(machine_line())
    sizes = (1, 2, 4)
    with Engine(args.bundle, "cpu") as engine:
        rng = np.random.default_rng(0)
        params = (rng.standard_normal((4, 518)) * 0.3).astype(np.float32)
        params[:, 512:] = 0.0
        raster = engine.prepare(params)

        def decoders(n: int) -> None:
            engine.mouth(z_mouth=np.ascontiguousarray(params[:n, MOUTH]))
            engine.eyes(z_eyes=np.ascontiguousarray(params[:n, EYES]))

        stages = {"decoders": decoders, "prepare (decoders + raster)":
                  lambda n: engine.prepare(params[:n])}
        for tier, refiner in engine.refiners.items():
            stages[f"refine {tier}"] = lambda n, r=refiner: r(raster[:n])
        times = {(s, n): [] for s in stages for n in sizes}
        for fn in stages.values():
            for n in sizes:
                fn(n)  # warm
        for _ in range(args.rounds):
            for name, fn in stages.items():
                for n in sizes:
                    t0 = time.perf_counter()
                    fn(n)
                    times[(name, n)].append((time.perf_counter() - t0) * 1e3 / n)
    print("\n| stage | " + " | ".join(f"batch {n} ms/frame" for n in sizes) + " |")
    print("|---|" + "---|" * len(sizes))
    for name in stages:
        print(f"| {name} | " + " | ".join(f"{np.median(times[(name, n)]):.2f}" for n in sizes)
              + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
