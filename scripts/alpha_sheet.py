"""A contact sheet of a rendered clip over a checkerboard, so that the alpha matte shows.

    .venv/bin/python scripts/alpha_sheet.py docs/hello.webm docs/runtime/hello_frames.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from avatar_runtime.media import read_video


def checkerboard(h: int, w: int, cell: int = 16) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    light = ((yy // cell + xx // cell) % 2).astype(bool)
    out = np.empty((h, w, 3), np.float32)
    out[light], out[~light] = (200, 200, 200), (120, 120, 120)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("clip", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--frames", type=int, default=4)
    args = parser.parse_args()
    frames = read_video(args.clip).frames
    picks = np.linspace(len(frames) * 0.25, len(frames) * 0.75, args.frames).astype(int)
    h, w = frames.shape[1:3]
    board = checkerboard(h, w)
    tiles = []
    for i in picks:
        rgba = frames[i].astype(np.float32)
        a = rgba[..., 3:] / 255.0
        tiles.append((rgba[..., :3] * a + board * (1 - a) + 0.5).astype(np.uint8))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(tiles, axis=1)).save(args.out, optimize=True)
    print(f"wrote {args.out}: frames {', '.join(map(str, picks))} of {len(frames)}")


if __name__ == "__main__":
    main()
