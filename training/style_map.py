"""The style map: a grid over the 2D style space, each cell a strip of rendered faces (paper
Fig. 2D map).

Each cell's 2D point goes through the 2D style decoder to a z_style; the animation net speaks a
fixed sentence in that style. ``strip`` frames of it are decoded by the face decoders and drawn
by the rasterizer with their head poses, side by side: the middle of its most open vowel and
frames spread over the rest of the speech. A single face shows a style only at one instant (an
open mouth looks alike in most styles); the strip shows the smile or frown, the articulation
and the head motion together, so cells differ at a glance. A person picks a style by looking at
the strips; the presets are marked where they fall. The image goes into ``docs/animation/`` and
the bundle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from torch import nn

from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.text.visemes import VISEMES
from training.animation_infer import animate, style_from_2d
from training.face_params import POSE, decode_params

MAP_SENTENCE = "Hello, how are you doing today?"
BACKGROUND = (236, 236, 232)
MARGIN = 28
"""Pixels left of and below the grid, for the axis labels."""


def face_camera(size: int) -> PinholeCamera:
    """A frontal close-up of the face (mouth, eyes and brows fill the cell)."""
    return PinholeCamera.look_at(np.array([0.0, 0.0, 0.62]), np.array([0.0, -0.02, 0.0]),
                                 size=size, fov_y_deg=20.0)


def open_vowel_frame(visemes: np.ndarray) -> int:
    """The middle frame of the longest run of the open vowel "aa" (else of any non-silence)."""
    target = VISEMES.index("aa")
    mask = visemes == target if (visemes == target).any() else visemes != 0
    best, best_len, start = 0, 0, None
    for i, m in enumerate([*mask, False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start > best_len:
                best, best_len = (start + i) // 2, i - start
            start = None
    return best


def strip_frames(visemes: np.ndarray, n: int) -> list[int]:
    """``n`` frames in time order: the open-vowel frame and ``n - 1`` spread over the speech."""
    speech = np.flatnonzero(visemes != 0)
    lo, hi = (int(speech[0]), int(speech[-1])) if len(speech) else (0, len(visemes) - 1)
    spread = np.linspace(lo, hi, n + 1)[1:-1] if n > 1 else []
    return sorted({open_vowel_frame(visemes), *(int(round(f)) for f in spread)})[:n]


def render_style_map(
    models: dict[str, nn.Module], mouth: nn.Module, eyes: nn.Module, head, atlas: np.ndarray,
    visemes: np.ndarray, extent: tuple[float, float, float, float], *, grid: int = 5,
    cell: int = 160, strip: int = 1, presets: dict[str, np.ndarray] | None = None,
) -> Image.Image:
    """The map over ``extent`` = (x0, x1, y0, y1) of the 2D space, ``grid`` x ``grid`` cells,
    each ``strip`` faces of ``cell`` px side by side; ``presets`` (name -> 2D point) are
    labelled in the cell nearest to them."""
    from avatar_runtime.render.raster import Rasterizer

    xs = np.linspace(extent[0], extent[1], grid)
    ys = np.linspace(extent[3], extent[2], grid)  # top row = largest y
    points = np.array([(x, y) for y in ys for x in xs], np.float32)
    styles = style_from_2d(models, points)
    picks = strip_frames(visemes, strip)
    frames = np.concatenate([animate(models, visemes, z)[picks] for z in styles])
    b, tex_m, tex_e = decode_params(frames, mouth, eyes)
    raster = Rasterizer(head, atlas, face_camera(cell), (cell, cell))
    try:
        out = raster.render_batch(b, frames[:, POSE], mouth=tex_m, eyes=tex_e)
    finally:
        raster.close()
    margin, width = MARGIN, cell * len(picks)
    sheet = Image.new("RGB", (grid * width + margin, grid * cell + margin), BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    for i, rgba in enumerate(out.rgba):
        (r, c), k = divmod(i // len(picks), grid), i % len(picks)
        face = Image.fromarray(rgba, "RGBA")
        tile = Image.new("RGB", face.size, BACKGROUND)
        tile.paste(face, mask=face.getchannel("A"))
        sheet.paste(tile, (margin + c * width + k * cell, r * cell))
    for c in range(1, grid):  # a faint rule between the cells' strips
        draw.line([margin + c * width, 0, margin + c * width, grid * cell], fill=(200,) * 3)
    for c, x in enumerate(xs):
        draw.text((margin + c * width + width // 2 - 12, grid * cell + 8), f"{x:+.1f}",
                  fill=(60,) * 3)
    for r, y in enumerate(ys):
        draw.text((2, r * cell + cell // 2), f"{y:+.1f}", fill=(60,) * 3)
    marked: dict[tuple[int, int], list[str]] = {}
    for name, p in (presets or {}).items():  # presets in one cell share its box and label
        marked.setdefault((int(np.abs(ys - p[1]).argmin()), int(np.abs(xs - p[0]).argmin())),
                          []).append(name)
    for (r, c), names in marked.items():
        draw.rectangle([margin + c * width + 1, r * cell + 1, margin + (c + 1) * width - 2,
                        (r + 1) * cell - 2], outline=(200, 60, 60), width=2)
        draw.text((margin + c * width + 6, r * cell + 4), ", ".join(names), fill=(200, 60, 60))
    return sheet


def style_map_over(
    models: dict[str, nn.Module], mouth: nn.Module, eyes: nn.Module, head, atlas: np.ndarray,
    points: np.ndarray, presets: dict[str, np.ndarray], *, grid: int = 5, cell: int = 160,
    strip: int = 1,
) -> tuple[Image.Image, tuple[float, float, float, float], tuple[int, int, int, int]]:
    """The map of ``MAP_SENTENCE`` over the 3rd-97th percentile box of ``points`` (the training
    windows in the 2D space; at least 1e-3 wide, else 1 wide around them), ``strip`` faces per
    cell; returns (image, extent (x0, x1, y0, y1), box).

    ``box`` is the pixel rectangle (left, top, width, height) the extent spans: cell centres sit
    on the extent's grid points, so it runs from the first cell centre to the last.
    """
    from avatar_runtime.text.frontend import TextFrontend

    lo, hi = np.percentile(points, 3, axis=0), np.percentile(points, 97, axis=0)
    # a short capture may have a single window: the map then spans one unit of the 2D space
    # (the style VAE's prior sd) around it
    narrow = hi - lo < 1e-3
    lo, hi = np.where(narrow, lo - 0.5, lo), np.where(narrow, hi + 0.5, hi)
    extent = (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))
    visemes = TextFrontend().run(MAP_SENTENCE, lead_s=0.2, trail_s=0.2).visemes
    image = render_style_map(models, mouth, eyes, head, atlas, visemes, extent, grid=grid,
                             cell=cell, strip=strip, presets=presets)
    width = cell * len(strip_frames(visemes, strip))
    return image, extent, (MARGIN + width // 2, cell // 2, (grid - 1) * width, (grid - 1) * cell)


def save_style_map(image: Image.Image, path: str | Path) -> Path:
    """Write the map (JPEG keeps it small)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, quality=88, optimize=True)
    return path
