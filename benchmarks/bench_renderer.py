"""Benchmark: the neural renderer through onnxruntime on this CPU, speed against PSNR.

For the ``cpu`` profile (the trained weights of ``artifacts/renderer``) and the ``paper``
profile (random weights: its speed does not depend on them), at 256^2 and 512^2, with 1 and 2
intra-op threads, it times ms per frame (median of ``--frames`` after warm-up) of:

* ``fp32``: ``ORT_ENABLE_ALL`` (which includes ORT's NCHWc layout transform), the baseline;
* ``fp32-basic``: ``ORT_ENABLE_BASIC`` only (what graph optimization and layout are worth);
* ``int8-qdq``: static int8 quantization, QDQ format (``exporters.renderer.quantize_renderer``,
  calibrated on 32 training frames); ``int8-qdq-ends-fp32`` keeps the first and last conv float;
* ``fp16``: the network exported in fp16, if onnxruntime's CPU provider can run it.

For the trained cpu profile, each variant's PSNR of I_out against the captured frames on
``--eval`` held-out frames is printed beside its speed, and the variant to keep (the fastest
losing < 0.3 dB against fp32) is named. ``--json`` writes every figure.

    .venv/bin/python benchmarks/bench_renderer.py [--frames 20] [--json out.json]

Run it on a quiet machine: the figures vary +-15 % run to run.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from exporters.renderer import export_renderer, quantize_renderer
from training.configs import RENDERER_PRESETS, RendererTrainConfig, config_from_dict, to_dict
from training.data.dataset import CaptureDataset
from training.models.renderer_unet import NeuralRenderer, renderer_flops
from training.train_renderer import load_renderer, split_pairs

MAX_LOSS_DB = 0.3
MIN_GAIN = 0.15


def _session(path: Path, threads: int, level) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.inter_op_num_threads = 1
    so.intra_op_num_threads = threads
    so.graph_optimization_level = level
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _ms(sess: ort.InferenceSession, feeds: dict, frames: int, warmup: int) -> float:
    for _ in range(warmup):
        sess.run(None, feeds)
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        sess.run(None, feeds)
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def _psnr(sess: ort.InferenceSession, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
          dtype=np.float32) -> float:
    out = []
    for iorig, target, plate in frames:
        i_out = sess.run(["i_out"], {"i_orig": iorig.astype(dtype),
                                     "i_backg": plate.astype(dtype)})[0].astype(np.float64)
        mse = float(np.mean((np.clip(i_out, 0, 1) - target) ** 2))
        out.append(10 * math.log10(1.0 / max(mse, 1e-10)))
    return float(np.mean(out))


def _nchw(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a).transpose(0, 3, 1, 2), np.float32) / 255.0


def _eval_frames(args, config) -> tuple[list, list]:
    """(held-out frames for PSNR, training feeds for int8 calibration), batch 1 each."""
    ds = CaptureDataset(args.data)
    train, val = split_pairs(args.pairs, ds, config)
    def frames(pairs, n):
        rows = np.linspace(0, len(pairs) - 1, n).round().astype(int)
        iorig, target, plate = pairs.get(rows)
        return [(_nchw(iorig[i:i + 1]), _nchw(target[i:i + 1]), _nchw(plate[i:i + 1]))
                for i in range(n)]
    calib = [{"i_orig": a, "i_backg": p} for a, _, p in frames(train, 32)]
    return frames(val, args.eval), calib


def _fp16_export(model: NeuralRenderer, tmp: Path, size: int) -> Path | str:
    """The network in fp16 (weights and activations), or why it cannot be made."""
    from exporters.onnx_export import export_onnx
    from exporters.wrappers import RendererExport

    half = RendererExport(copy.deepcopy(model).eval(), with_plate=True).half()
    try:
        return export_onnx(half, [torch.rand(1, 4, size, size).half(),
                                  torch.rand(1, 3, size, size).half()], tmp / "fp16.onnx",
                           input_names=["i_orig", "i_backg"], output_names=["rgba", "i_out"],
                           dynamic_axes={}, role="renderer_unet")
    except Exception as exc:  # report, do not hide: the table says why
        return f"export failed: {str(exc).splitlines()[0][:120]}"


def bench_profile(name: str, model: NeuralRenderer, args, tmp: Path, evals, calib) -> list[dict]:
    rows = []
    for size in args.sizes:
        d = tmp / f"{name}-{size}"
        fp32, _ = export_renderer(model, d, size=size, with_plate=True)
        variants: dict[str, tuple[Path | str, object]] = {
            "fp32": (fp32, ort.GraphOptimizationLevel.ORT_ENABLE_ALL),
            "fp32-basic": (fp32, ort.GraphOptimizationLevel.ORT_ENABLE_BASIC),
        }
        n_cal = args.calib if name == "cpu" else args.paper_calib
        feeds_cal = [{k: _resize(v, size) for k, v in f.items()} for f in calib[:n_cal]]
        variants["int8-qdq"] = (quantize_renderer(fp32, d / "int8.onnx", feeds_cal),
                                ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        variants["int8-qdq-ends-fp32"] = (
            quantize_renderer(fp32, d / "int8e.onnx", feeds_cal, keep_ends=True),
            ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        variants["fp16"] = (_fp16_export(model, d, size), ort.GraphOptimizationLevel.ORT_ENABLE_ALL)
        for variant, (path, level) in variants.items():
            dtype = np.float16 if variant == "fp16" else np.float32
            row = {"profile": name, "size": size, "variant": variant,
                   "gflop": renderer_flops(model, size) / 1e9}
            if isinstance(path, str):
                row["error"] = path
                rows.append(row)
                print(f"{name} {size} {variant}: {path}", flush=True)
                continue
            feeds = {"i_orig": np.random.rand(1, 4, size, size).astype(dtype),
                     "i_backg": np.random.rand(1, 3, size, size).astype(dtype)}
            frames = args.frames if name == "cpu" else args.paper_frames
            try:
                for threads in args.threads:
                    sess = _session(path, threads, level)
                    row[f"ms_{threads}t"] = _ms(sess, feeds, frames, args.warmup)
                if variant == "fp16":
                    row["casts_inserted"] = _casts(path, d)
                if evals and size == args.eval_size:
                    row["psnr"] = _psnr(_session(path, max(args.threads), level), evals, dtype)
            except Exception as exc:  # onnxruntime refuses some fp16 graphs on CPU: say so
                row["error"] = f"onnxruntime: {str(exc).splitlines()[0][:120]}"
            rows.append(row)
            print(_line(row), flush=True)
    return rows


def _casts(path: Path, tmp: Path) -> int:
    """Cast nodes in the graph onnxruntime actually runs: where its CPU provider has no fp16
    kernel it inserts casts to fp32 around the op."""
    import onnx

    so = ort.SessionOptions()
    so.optimized_model_filepath = str(tmp / "fp16.optimized.onnx")
    so.log_severity_level = 3
    ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    graph = onnx.load(so.optimized_model_filepath).graph
    return sum(n.op_type == "Cast" for n in graph.node)


def _resize(a: np.ndarray, size: int) -> np.ndarray:
    if a.shape[-1] == size:
        return a
    t = torch.nn.functional.interpolate(torch.from_numpy(a), size=(size, size), mode="bilinear",
                                        align_corners=False)
    return t.numpy()


def _line(row: dict) -> str:
    ms = ", ".join(f"{k[3:]} {v:.1f} ms" for k, v in row.items() if k.startswith("ms_"))
    psnr = f", PSNR {row['psnr']:.2f} dB" if "psnr" in row else ""
    err = f" ({row['error']})" if "error" in row else ""
    if "casts_inserted" in row:
        err += f" ({row['casts_inserted']} Cast nodes in the optimized graph)"
    head = f"{row['profile']} {row['size']}^2 {row['variant']}: {row['gflop']:.2f} GFLOP"
    return f"{head}, {ms}{psnr}{err}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--artifacts", default="artifacts/renderer")
    parser.add_argument("--data", default="runs/synth-cpu", help="capture dataset (PSNR)")
    parser.add_argument("--pairs", default="runs/render-pairs", help="render pairs (PSNR)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--paper-frames", type=int, default=5,
                        help="timed frames of the paper profile (about 1 s each at 512^2)")
    parser.add_argument("--paper-calib", type=int, default=8)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--eval", type=int, default=60, help="held-out frames for PSNR")
    parser.add_argument("--eval-size", type=int, default=256)
    parser.add_argument("--calib", type=int, default=32, help="int8 calibration frames")
    parser.add_argument("--profiles", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--json", help="write every figure here")
    args = parser.parse_args()
    print(machine_line())
    print(f"onnxruntime {ort.__version__}, providers {ort.get_available_providers()}")
    model, meta = load_renderer(args.artifacts, "renderer")
    config = config_from_dict(RendererTrainConfig, meta["config"])
    evals, calib = _eval_frames(args, config)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.profiles:
            if name == "cpu":
                m = model
            else:
                torch.manual_seed(0)
                m = NeuralRenderer(**to_dict(RENDERER_PRESETS[name].net)).eval()
            rows += bench_profile(name, m, args, Path(tmp), evals if name == "cpu" else [], calib)
    print(speed_table(rows))
    keep = choose(rows)
    print(f"keep: {keep['variant'] if keep else 'fp32'} (the fastest cpu-profile variant at "
          f"{args.eval_size}^2 within {MAX_LOSS_DB} dB of fp32 and {MIN_GAIN:.0%} faster, "
          "else fp32)")
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": machine_line(), "rows": rows,
                                               "keep": keep}, indent=1))


def speed_table(rows: list[dict]) -> str:
    """The figures as a markdown table (docs/renderer.md)."""
    lines = ["| profile | size | variant | GFLOP | ms 1 thread | ms 2 threads | PSNR (dB) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        cells = [f"{r[k]:.1f}" if k in r else "-" for k in ("ms_1t", "ms_2t")]
        psnr = f"{r['psnr']:.2f}" if "psnr" in r else "-"
        note = f" ({r['error']})" if "error" in r else ""
        lines.append(f"| {r['profile']} | {r['size']}² | {r['variant']}{note} | {r['gflop']:.2f} "
                     f"| {cells[0]} | {cells[1]} | {psnr} |")
    return "\n".join(lines)


def choose(rows: list[dict]) -> dict | None:
    """The fastest (most threads) cpu-profile variant whose PSNR is within MAX_LOSS_DB of fp32,
    if it is at least MIN_GAIN faster than fp32 (run-to-run noise is about +-10 %); else fp32."""
    cands = [r for r in rows if r["profile"] == "cpu" and "psnr" in r and "error" not in r]
    base = next((r for r in cands if r["variant"] == "fp32"), None)
    if base is None:
        return None
    ok = [r for r in cands if r["psnr"] >= base["psnr"] - MAX_LOSS_DB]
    key = max(k for k in base if k.startswith("ms_"))
    best = min(ok, key=lambda r: r[key])
    return best if best[key] <= (1.0 - MIN_GAIN) * base[key] else base


if __name__ == "__main__":
    main()
