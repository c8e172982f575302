"""Benchmark: offline writers (avatar_runtime.media), ms per frame, file size, bitrate, quality.

Prints the machine, then one row per output kind and setting at each size: wall and CPU ms per
frame (open + every write + close, divided by the frame count, so the flush is included), the
file size and bitrate at the clip's duration, and the PSNR of the decoded clip against the
source, both laid over mid-grey (so alpha errors count too; the 4:2:0 chroma loss is in every
video row). The frames are rendered-looking: a soft-edged textured disc with a moving mouth on a
transparent background. The "live" rows use the streaming settings of FEASIBILITY section 4
(``deadline=realtime``, CBR 1 Mb/s) for comparison with the offline defaults.

    .venv/bin/python benchmarks/bench_encode.py [--frames 100] [--sizes 256 512]

A CPU time well under the wall time means another process was busy on the cores; rerun.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import machine_line  # benchmarks/machine.py (scripts run from their folder)

from avatar_runtime.media import composite_over, open_writer, read_video

# None drops a writer default: the live settings are CBR, without crf.
LIVE_VP8 = {"deadline": "realtime", "cpu-used": "16", "crf": None, "b": "1M"}
LIVE_VP9 = {"deadline": "realtime", "cpu-used": "8", "crf": None, "b": "1M"}
#: (label, suffix, codec, options); options are merged over the writer's defaults.
VARIANTS = [
    ("webm vp8 (default)", ".webm", "vp8", {}),
    ("webm vp8 live", ".webm", "vp8", LIVE_VP8),
    ("webm vp9", ".webm", "vp9", {}),
    ("webm vp9 live", ".webm", "vp9", LIVE_VP9),
    ("mp4 h264 (default)", ".mp4", "h264", {}),
    ("mp4 h264 veryfast", ".mp4", "h264", {"preset": "veryfast"}),
    ("png level 1 (default)", "", None, {}),
    ("png level 6", "", None, {"compress_level": 6}),
]
GREY = (128, 128, 128)


def textured_disc(n: int, size: int, seed: int = 0) -> np.ndarray:
    """(n, size, size, 4) uint8: a skin-toned disc with luma texture, a soft 3 px edge, a
    mouth that opens and closes, drifting slowly; transparent elsewhere."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size].astype(np.float32) / size
    grain = rng.integers(0, 24, (size, size, 1)).astype(np.float32)  # per-pixel, same in RGB
    out = np.zeros((n, size, size, 4), np.uint8)
    for i in range(n):
        cx, cy = 0.5 + 0.1 * np.sin(i / 10), 0.5 + 0.05 * np.cos(i / 7)
        r = np.hypot(xx - cx, yy - cy)
        rgb = np.stack([180 + 60 * xx, 140 + 40 * yy, 120 + 30 * np.sin(xx * 20 + i / 5)], -1)
        rgb += grain - 12
        opening = 0.02 + 0.02 * abs(np.sin(i / 3))
        mouth = (np.abs(xx - cx) < 0.08) & (np.abs(yy - cy - 0.12) < opening)
        rgb[mouth] = (60, 20, 20)
        out[i, ..., :3] = np.clip(rgb, 0, 255)
        out[i, ..., 3] = np.clip((0.35 - r) * size / 3, 0, 1) * 255 + 0.5
    return out


def psnr_over_grey(decoded: np.ndarray, source: np.ndarray) -> float:
    """PSNR (dB) of the two clips composited over mid-grey."""
    a = composite_over(decoded, GREY).astype(np.float64)
    b = composite_over(source, GREY).astype(np.float64)
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))


def disk_bytes(path: Path) -> int:
    """Size of a file, or the total of a directory's files."""
    if path.is_dir():
        return sum(p.stat().st_size for p in path.iterdir())
    return path.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--fps", type=int, default=25)
    args = parser.parse_args()

    print(machine_line())
    print(f"{args.frames} frames at {args.fps} fps ({args.frames / args.fps:.1f} s), one frame "
          "per write() call")
    for size in args.sizes:
        src = textured_disc(args.frames, size)
        print(f"\n{size}x{size}")
        print(f"  {'kind':24s} {'wall ms/f':>9s} {'cpu ms/f':>9s} {'KiB':>8s} {'kb/s':>8s} "
              f"{'PSNR dB':>8s}")
        with tempfile.TemporaryDirectory() as tmp:
            for i, (label, suffix, codec, options) in enumerate(VARIANTS):
                path = Path(tmp) / f"out{i}{suffix}"
                t0, c0 = time.perf_counter(), time.process_time()
                with open_writer(path, fps=args.fps, codec=codec, options=options,
                                 background=GREY) as writer:
                    for frame in src:
                        writer.write(frame)
                wall = (time.perf_counter() - t0) / args.frames * 1e3
                cpu = (time.process_time() - c0) / args.frames * 1e3
                nbytes = disk_bytes(path)
                kbps = nbytes * 8 / 1e3 / (args.frames / args.fps)
                psnr = psnr_over_grey(read_video(path).frames, src)
                print(f"  {label:24s} {wall:9.2f} {cpu:9.2f} {nbytes / 1024:8.0f} {kbps:8.0f} "
                      f"{psnr:8.2f}")


if __name__ == "__main__":
    main()
