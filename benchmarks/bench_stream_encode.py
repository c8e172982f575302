"""Benchmark: the live stream encoders (``avatar_runtime.encode``): bitrate against quality.

    cd benchmarks && ../.venv/bin/python bench_stream_encode.py [--frames 100] [--bitrates ...]

The frames are the default avatar saying a sentence (``render_offline``, rendered once before
timing). For each format and target bitrate it encodes them one at a time as the server does,
then decodes the stream (libvpx, alpha kept) and reports: encode wall and CPU ms per frame, the
bitrate the stream really took, the PSNR of the decoded RGB against the raw RGB (where the matte
is above one half) and of the decoded alpha against the raw alpha (every pixel). The baseline
row is raw RGBA: what the same frames cost on the wire unencoded. A CPU time well under the
wall time means something else was busy; rerun.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import machine_line

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avatar_runtime.encode import STREAM_FORMATS, LiveStreamEncoder, unpack_packed  # noqa: E402
from avatar_runtime.media import read_video  # noqa: E402
from avatar_runtime.session import render_offline  # noqa: E402

SENTENCE = "Hello, I am your assistant. The weather in Lisbon is sunny today."


def decode_packed(path: Path) -> np.ndarray:
    """The frames of a packed H.264 stream, unpacked to RGBA."""
    import av

    with av.open(str(path)) as f:
        return np.stack([unpack_packed(x.to_ndarray(format="rgb24")) for x in f.decode(video=0)])


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", type=Path, default=ROOT / "avatars" / "default")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--bitrates", type=int, nargs="+", default=[250_000, 500_000, 1_000_000,
                                                                2_000_000])
    args = ap.parse_args()
    print(machine_line())
    frames = render_offline(args.bundle, SENTENCE).frames[:args.frames]
    n, (h, w) = len(frames), frames.shape[1:3]
    fg = frames[..., 3] > 127
    print(f"{n} frames of {w}x{h} at 25 fps\n")
    print("| format | target kb/s | real kb/s | encode ms/frame (wall / CPU) | PSNR RGB dB "
          "| PSNR alpha dB |")
    print("|---|---|---|---|---|---|")
    print(f"| raw rgba (baseline) | - | {w * h * 4 * 8 * 25 / 1000:.0f} | 0 | inf | inf |")
    for fmt in STREAM_FORMATS:
        for bitrate in args.bitrates:
            enc = LiveStreamEncoder(fmt, (w, h), 25, bitrate=bitrate)
            chunks, wall, cpu = [], time.perf_counter(), time.process_time()
            for f in frames:
                chunks.append(enc.encode(f))
            chunks.append(enc.close())
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / ("s.mp4" if enc.packed else "s.webm")
                path.write_bytes(b"".join(chunks))
                decoded = decode_packed(path) if enc.packed else read_video(path).frames
            m = min(len(decoded), n)
            rgb = psnr(decoded[:m, ..., :3][fg[:m]], frames[:m, ..., :3][fg[:m]])
            alpha = psnr(decoded[:m, ..., 3], frames[:m, ..., 3])
            kbps = sum(map(len, chunks)) * 8 / (n / 25) / 1000
            print(f"| {fmt} | {bitrate // 1000} | {kbps:.0f} | {wall / n * 1e3:.2f} / "
                  f"{cpu / n * 1e3:.2f} | {rgb:.2f} | {alpha:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
