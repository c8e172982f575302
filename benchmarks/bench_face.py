"""Benchmark: the face decoders through onnxruntime, ms per frame, as the runtime will call them.

Exports the two decoders of the face artifacts (``artifacts/face`` by default) to a temporary
folder, then times, in the same run: onnxruntime with the ``cpu`` profile's session options
(batch 1 and batch 4, per frame), torch eager fp32 on the same threads (the baseline), and the
float -> uint8 conversion of the texture that the rasterizer upload needs.

    .venv/bin/python benchmarks/bench_face.py [--artifacts artifacts/face] [--frames 200]

Run it on a quiet machine; timings vary about +-15 % run to run.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.profiles import get_profile
from exporters.face import export_face_decoder, io_names
from training.models.face_vae import REGIONS
from training.train_face import load_face_model


def _ms(fn, frames: int, warmup: int, per: int) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3 / per)
    return float(np.median(times)), float(np.percentile(times, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", default="artifacts/face")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    args = parser.parse_args()
    profile = get_profile("cpu")
    torch.set_num_threads(profile.ort_threads)
    print(machine_line())
    print(f"profile cpu: onnxruntime {list(profile.ort_providers)}, {profile.ort_threads} threads")
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for region in REGIONS:
            _bench_region(region, args, profile, tmp, rng)


def _bench_region(region: str, args, profile, tmp: str, rng: np.random.Generator) -> None:
    model, meta = load_face_model(args.artifacts, region)
    path, _ = export_face_decoder(model, region, tmp)
    ort = OnnxModel(path, label=region, profile=profile)
    name_in, names_out = io_names(region)
    print(f"{region}: working {meta['working_shape']}, output {meta['tex_shape']}, "
          f"{model.decoder_flops() / 1e9:.3f} GFLOP/frame")
    for batch in (1, 4):
        z = rng.standard_normal((batch, 256)).astype(np.float32)
        med, p95 = _ms(lambda z=z: ort(**{name_in[0]: z}), args.frames, args.warmup, batch)
        print(f"  onnxruntime batch {batch}: median {med:6.2f} ms/frame  p95 {p95:6.2f}")
    zt = torch.from_numpy(rng.standard_normal((1, 256)).astype(np.float32))
    with torch.no_grad():
        med, p95 = _ms(lambda: model.decode_full(zt), args.frames, args.warmup, 1)
    print(f"  torch eager batch 1 (baseline): median {med:6.2f} ms/frame  p95 {p95:6.2f}")
    tex = ort(**{name_in[0]: zt.numpy()})[names_out[1]][0]
    med, _ = _ms(lambda: (tex * 255.0 + 0.5).astype(np.uint8), args.frames, args.warmup, 1)
    print(f"  texture float -> uint8: median {med:6.2f} ms/frame")

if __name__ == "__main__":
    main()
