"""Benchmark: rasterize + readback of the head, ms per frame at 256x256 and 512x512.

Prints the machine, the GL renderer and, per size, the median and p95 of three variants measured
in the same run: the static atlas only (the baseline), with per-frame dynamic mouth and eye
textures (what serving does), and a batch of 4 frames per call (per-frame cost).

    .venv/bin/python benchmarks/bench_raster.py [--frames 200] [--warmup 20] [--bundle DIR]

``--bundle DIR`` measures that bundle's head and atlas as well, in the same run (e.g. the shipped
``avatars/default``, built before the actor had shoulders, against today's ``build_head``).

Timings vary about +-20 % run to run; run it on a quiet machine (nothing else busy on the cores).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.render.raster import RasterThread
from training.head.build import build_head, default_camera


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"median {np.median(a):6.2f} ms  p95 {np.percentile(a, 95):6.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--bundle", type=Path, help="also measure this bundle's head")
    args = parser.parse_args()

    print(machine_line())
    heads = [("build_head", *build_head()[:2])]
    if args.bundle is not None:
        from avatar_runtime.render.head import HeadModel, load_atlas

        heads.append((str(args.bundle), HeadModel.load_npz(args.bundle / "head" / "mesh.npz"),
                      load_atlas(args.bundle / "textures" / "atlas.png")))
    for label, head, atlas in heads:
        print(f"\nhead {label}: {head.n_vertices} vertices, {head.n_faces} triangles, atlas "
              f"{atlas.shape[1]}x{atlas.shape[0]}, "
              f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'default')}")
        _measure(head, atlas, args)


def _measure(head, atlas, args) -> None:
    rng = np.random.default_rng(0)
    for size in (256, 512):
        with RasterThread(head, atlas, default_camera(size), (size, size)) as gl:
            if size == 256:
                print(f"GL renderer: {gl.renderer} | GL version: {gl.rasterizer.gl_version}")
            mh, mw = gl.rasterizer.texture_shape("mouth")
            eh, ew = gl.rasterizer.texture_shape("eyes")
            mouths = rng.integers(0, 256, (8, mh, mw, 4), dtype=np.uint8)  # RGBA: the fast path
            eyes = rng.integers(0, 256, (8, eh, ew, 4), dtype=np.uint8)
            b = rng.normal(0, 0.5, (8, 6))
            pose = np.zeros((8, 6))
            pose[:, :3] = rng.normal(0, 0.1, (8, 3))

            variants = (("static atlas (baseline)", False, 1), ("dynamic textures", True, 1),
                        ("dynamic textures, batch 4", True, 4))
            for name, textures, batch in variants:
                n = max(args.frames // batch, 1)
                ms = []
                for i in range(args.warmup + n):
                    k = np.arange(i, i + batch) % 8
                    tex = {"mouth": mouths[k], "eyes": eyes[k]} if textures else {}
                    t0 = time.perf_counter()
                    gl.render_batch(b[k], pose[k], **tex)
                    if i >= args.warmup:
                        ms.append((time.perf_counter() - t0) * 1000.0 / batch)
                print(f"{size}x{size}  {name:27s} {_stats(ms)}  ({n} calls)")


if __name__ == "__main__":
    main()
