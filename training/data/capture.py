"""The synthetic actor's multi-view capture rig: cameras, clean plates, the "real" head, masks.

Stands in for the paper's capture setup (Sec. 5): calibrated cameras 45 degrees apart at eye
level, each with a static empty-background frame (the clean plate the neural renderer composites
over, Sec. 3.1). What a camera sees is the rasterized head (``RasterThread``, one GL context for
every camera) plus what the coarse mesh lacks, which the neural renderer must learn to add:

* **hair volume and strands** beyond the raster silhouette where the outline is hair;
* **neck shading**, darker toward the bottom and under the chin;
* a **soft shadow** of the head on the background;
* **view-dependent highlights**: a rim light and a hair sheen from lights fixed in the world, so
  each camera (and each head pose) sees them differently.

Where is the outline hair? The head's vertices whose normals are perpendicular to the view ray
make up the silhouette; each is labelled hair (above the hairline) or not, and they vote, by their
angle around the projected head centre, for a per-angle "hairness" of the outline. That follows
the geometry and pose exactly and needs no second render. Distances to the outline are radial
distances to the raster mask's outline at the same angle (the hair outline is star-shaped about
the centre; where the outline is not, e.g. at the ears, it is not hair either).

``detail`` scales all of it; at 0 a frame is exactly the raster over the plate by the raster mask.
The ground-truth mask (for evaluation only) is the raster mask plus the strands' alpha > 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageFilter

from avatar_runtime.render.camera import PinholeCamera, rotation_matrix
from avatar_runtime.render.head import HeadModel
from avatar_runtime.render.raster import RasterThread
from training.data.rig import background_plate
from training.head import mesh
from training.head import surface as sf

#: Polar centre of the hair outline, in head coordinates (the middle of the cranium).
HEAD_CENTRE = np.array([0.0, 0.015, -0.01])
#: World directions toward the rim light (behind the actor, to its right, above) and the key.
RIM_LIGHT = np.array([-0.5, 0.45, -0.75]) / np.linalg.norm([-0.5, 0.45, -0.75])
KEY_LIGHT = np.array([0.35, 0.75, 0.55]) / np.linalg.norm([0.35, 0.75, 0.55])
HAIR_STRAND = np.array([58.0, 42.0, 32.0], dtype=np.float32)
RIM_COLOUR = np.array([255.0, 246.0, 232.0], dtype=np.float32)
N_ANGLES = 180  # bins of the outline radius and hairness
_Y_LO, _Y_HI = -0.30, 0.20  # the range of head heights of the neck-shading table


def _outline_vertices(head: HeadModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertices that can form the silhouette (skin and ears): their positions, normals, hair
    labels and (V, 1) shares of the head pose (``HeadModel.follow``; the shirt is never hair)."""
    part = np.asarray(head.part_names)[head.part]
    skin = (head.uvs[:, 1] < mesh.HEAD_V) & np.isin(part, ("cranium", "face", "neck"))
    keep = skin | (part == "ears")
    phi = sf.azimuth(head.uvs[:, 0])
    hair = skin & (head.vertices[:, 1] > sf.hairline(phi) - 0.002) & (part != "neck")
    return (head.vertices[keep].astype(np.float32), head.normals[keep].astype(np.float32),
            hair[keep], head.follow[keep].astype(np.float32)[:, None])


def _erode(m: np.ndarray) -> np.ndarray:
    """One 4-neighbour erosion; the frame border counts as foreground (no outline there)."""
    out = m.copy()
    out[1:] &= m[:-1]
    out[:-1] &= m[1:]
    out[:, 1:] &= m[:, :-1]
    out[:, :-1] &= m[:, 1:]
    return out


def _dilate(m: np.ndarray, r: int) -> np.ndarray:
    """Square (Chebyshev) dilation by ``r`` pixels: boxes of 1, 2, 4, ... pixels add up."""
    m = m.copy()
    step, left = 1, r
    while left > 0:
        k = min(step, left)
        for axis in (0, 1):
            grown = m.copy()
            lead = [slice(None)] * 2
            lag = [slice(None)] * 2
            lead[axis], lag[axis] = slice(k, None), slice(None, -k)
            grown[tuple(lead)] |= m[tuple(lag)]
            grown[tuple(lag)] |= m[tuple(lead)]
            m = grown
        left -= k
        step *= 2
    return m


def _band(edge: np.ndarray, r: int) -> np.ndarray:
    """A superset of the pixels within ``r`` of ``edge``: dilated at half resolution."""
    h, w = edge.shape
    half = np.zeros(((h + 1) // 2, (w + 1) // 2), dtype=bool)
    for dr in (0, 1):
        for dc in (0, 1):
            part = edge[dr::2, dc::2]
            half[: part.shape[0], : part.shape[1]] |= part
    return _dilate(half, (r + 1) // 2 + 1).repeat(2, 0).repeat(2, 1)[:h, :w]


def _neck_table(n: int = 1024) -> np.ndarray:
    """Darkening by head height y over [_Y_LO, _Y_HI]: toward the neck base, under the chin."""
    y = np.linspace(_Y_LO, _Y_HI, n)
    dark = 0.30 * sf.smoothstep(-0.105, -0.19, y) + 0.22 * np.exp(
        -0.5 * ((y + 0.113) / 0.0075) ** 2
    )
    return dark.astype(np.float32)


_NECK = _neck_table()


def _circular_smooth(a: np.ndarray, width: int) -> np.ndarray:
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    padded = np.concatenate([a[-width:], a, a[:width]])
    return np.convolve(np.convolve(padded, kernel, "same"), kernel, "same")[width:-width]


def _fill_circular(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Linear interpolation over the empty bins of a circular array."""
    if known.all() or not known.any():
        return values
    idx = np.flatnonzero(known)
    return np.interp(np.arange(len(values)), idx, values[idx], period=len(values))


@dataclass(frozen=True)
class _Band:
    """The pixels of one frame near the raster outline (flat arrays, one entry per pixel).

    ``idx`` indexes the working window, ``at`` the frame; ``level`` counts erosion steps (1 on
    the raster edge, 0 outside the mask); ``dx, dy, r, theta`` are polar coordinates about the
    projected head centre (theta 0 toward the crown); ``d`` is the radial distance beyond the
    outline (pixels, > 0 outside); ``bins`` the angle bin.
    """

    idx: np.ndarray
    at: np.ndarray
    inside: np.ndarray
    level: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    r: np.ndarray
    theta: np.ndarray
    bins: np.ndarray
    d: np.ndarray


class CaptureRig:
    """Renders the "real" head from every camera of a rig, over each camera's clean plate.

    Args:
        head: the head model.
        atlas: (H, W, 3|4) uint8 static atlas.
        cameras: name -> calibrated camera (e.g. ``rig_cameras``); rescaled to ``size``.
        size: frame width and height in pixels.
        seed: seed of the plates and the hair strands.
        detail: 0..1, strength of everything the mesh lacks (0: the raster over the plate).
        hair: RGB of the hair strands (default: the default actor's, a little lighter than
            the painted hair, as strands catch light).

    Raises:
        ValueError: no cameras, or ``detail`` outside [0, 1].
    """

    def __init__(
        self,
        head: HeadModel,
        atlas: np.ndarray,
        cameras: dict[str, PinholeCamera],
        *,
        size: int,
        seed: int,
        detail: float = 1.0,
        hair: np.ndarray | None = None,
    ) -> None:
        if not cameras:
            raise ValueError("a capture rig needs at least one camera")
        if not 0.0 <= detail <= 1.0:
            raise ValueError(f"detail must be in [0, 1], got {detail}")
        self.size, self.seed, self.detail = int(size), int(seed), float(detail)
        self._hair_rgb = HAIR_STRAND if hair is None else np.asarray(hair, dtype=np.float32)
        self.cameras = {name: cam.scaled(self.size, self.size) for name, cam in cameras.items()}
        self.backgrounds: dict[str, np.ndarray] = {
            name: background_plate(name, self.size, self.seed) for name in self.cameras
        }
        """name -> (H, W, 3) uint8 clean plate (the empty-background frame)."""
        self._verts, self._normals, self._hair, self._follow = _outline_vertices(head)
        scale = self.size / 256.0
        rng = np.random.default_rng([self.seed, 0x48414952])  # "HAIR": its own stream
        n = max(64, round(1.25 * self.size))  # about 1.2 px per strand slot at the hair outline
        self._strand_alpha = ((rng.random(n) < 0.55) * rng.uniform(0.6, 1.0, n)).astype(np.float32)
        self._strand_len = (rng.uniform(2.0, 8.0, n) * scale).astype(np.float32)
        self._strand_tone = rng.uniform(0.75, 1.25, n).astype(np.float32)
        self._reach = int(np.ceil(8.0 * scale)) + 1  # how far outside the raster strands reach
        self._depth = max(3, round(5 * scale))  # how far inside the rim and the sheen reach
        self._scale = scale
        self._shadow_offset = (round(0.025 * self.size), round(0.03 * self.size))  # (down, right)
        self._shadow_reach = int(np.ceil(0.06 * self.size)) + 1  # 3 sigma of the blur
        first = next(iter(self.cameras.values()))
        self._raster = RasterThread(head, atlas, first, (self.size, self.size))

    def close(self) -> None:
        """Release the GL context and its thread."""
        self._raster.close()

    def __enter__(self) -> CaptureRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def capture(
        self,
        b: np.ndarray,
        pose: np.ndarray,
        mouth: np.ndarray | None,
        eyes: np.ndarray | None,
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Capture N frames from every camera.

        Args:
            b: (N, 6) blendshape weights.
            pose: (N, 6) head poses T.
            mouth, eyes: (N, h, w, 3|4) uint8 dynamic textures (``TexturePainter``), or None.

        Returns:
            camera name -> ``(frames (N, H, W, 3) uint8, masks (N, H, W) bool)``: the frames over
            that camera's plate and the ground-truth foreground masks.
        """
        b, pose = np.asarray(b), np.asarray(pose, dtype=np.float64)
        out = {}
        for name, cam in self.cameras.items():
            self._raster.set_camera(cam)
            raster = self._raster.render_batch(b, pose, mouth=mouth, eyes=eyes)
            n = len(raster.rgba)
            frames = np.empty((n, self.size, self.size, 3), dtype=np.uint8)
            masks = np.empty((n, self.size, self.size), dtype=bool)
            for i in range(n):
                frames[i], masks[i] = self._real(
                    cam, self.backgrounds[name], raster.rgba[i], raster.mask[i], pose[i]
                )
            out[name] = (frames, masks)
        return out

    # -- the "real" head of one frame ---------------------------------------------------------

    def _real(
        self, cam: PinholeCamera, plate: np.ndarray, rgba: np.ndarray, mask: np.ndarray,
        pose: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        if self.detail == 0.0 or not mask.any():
            return np.where(mask[..., None], rgba[..., :3], plate), mask.copy()
        k = self.detail
        rot, t = rotation_matrix(pose[:3]), pose[3:]
        pts = np.stack([HEAD_CENTRE, np.zeros(3), [0.0, -0.1, 0.0]]) @ rot.T + t
        centre, p0, down = cam.project(pts)
        up = (p0 - down) / max(np.linalg.norm(p0 - down), 1e-6)
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        r0, r1 = max(rows[0] - self._reach, 0), min(rows[-1] + self._reach + 1, self.size)
        c0, c1 = max(cols[0] - self._reach, 0), min(cols[-1] + self._reach + 1, self.size)
        win = (slice(r0, r1), slice(c0, c1))  # the mask's box and the strands' reach
        band = self._band(mask[win], (r0, c0), centre, up)
        hair = self._hairness(cam, rot, t, centre, up)[band.bins].astype(np.float32)
        alpha, s_alpha, tone = self._strands(band, hair)
        rim, sheen, lit = self._lights(cam, band, hair, s_alpha, rgba)
        # Per channel, a band pixel becomes v * keep_v + hair_c * x + rim_c * y + 255 * z.
        keep_v = np.where(band.inside, 1.0 - rim - sheen, 1.0 - alpha)
        x = np.where(band.inside, 0.0, alpha * tone * (1.0 - lit))
        y = np.where(band.inside, rim, alpha * lit)
        z = np.where(band.inside, sheen, 0.0) * np.float32(255.0)
        # The plate changes only in a box around the head and its shadow.
        (off_r, off_c), spread = self._shadow_offset, self._shadow_reach
        b0 = max(min(r0, rows[0] + off_r - spread), 0)
        b1 = min(max(r1, rows[-1] + off_r + spread), self.size)
        a0 = max(min(c0, cols[0] + off_c - spread), 0)
        a1 = min(max(c1, cols[-1] + off_c + spread), self.size)
        box = (slice(b0, b1), slice(a0, a1))
        in_box = (slice(r0 - b0, r1 - b0), slice(c0 - a0, c1 - a0))
        shade = 1.0 - np.float32(0.32 * k) * self._shadow(mask, box)
        neck = self._neck(win, p0, down)
        m = mask[win]
        frame = plate.copy()
        for c in range(3):
            bg = plate[box + (c,)] * shade
            comp = np.where(m, rgba[win + (c,)] * neck, bg[in_box])
            flat = comp.ravel()
            lit = self._hair_rgb[c] * x + RIM_COLOUR[c] * y + z
            flat[band.idx] = flat[band.idx] * keep_v + lit
            bg[in_box] = comp
            frame[box + (c,)] = np.clip(np.rint(bg), 0, 255)
        truth = mask.copy()
        truth.reshape(-1)[band.at[alpha > 0.5]] = True
        return frame, truth

    def _band(
        self, m: np.ndarray, origin: tuple[int, int], centre: np.ndarray, up: np.ndarray
    ) -> _Band:
        """The pixels of window ``m`` near the raster outline, in polar coordinates."""
        inner = _erode(m)
        edge = m & ~inner
        depth = edge.astype(np.float32)  # erosion steps: 1 at the edge, 2, 3 ... inside
        for step in range(1, self._depth):
            deeper = _erode(inner)
            depth += np.float32(step + 1) * (inner & ~deeper)
            inner = deeper
        idx = np.flatnonzero(_band(edge, self._reach) & ~inner)
        brow, bcol = np.divmod(idx, m.shape[1])
        dx = (bcol + (origin[1] - centre[0])).astype(np.float32)
        dy = (brow + (origin[0] - centre[1])).astype(np.float32)
        r = np.sqrt(dx * dx + dy * dy) + np.float32(1e-3)
        ux, uy = float(up[0]), float(up[1])  # python floats keep float32 arrays float32
        theta = np.arctan2(dy * ux - dx * uy, dx * ux + dy * uy)  # 0 toward the crown
        level = depth.ravel()[idx]
        # The outline radius by angle, from the edge pixels, interpolated between bins.
        pos = (theta + np.float32(np.pi)) * np.float32(N_ANGLES / (2 * np.pi))
        bins = pos.astype(np.int32) % N_ANGLES
        radius = np.zeros(N_ANGLES, dtype=np.float32)
        np.maximum.at(radius, bins[level == 1], r[level == 1])
        radius = _fill_circular(radius, radius > 0).astype(np.float32)
        lo = np.floor(pos - 0.5)
        i0, frac = lo.astype(np.int32) % N_ANGLES, pos - 0.5 - lo
        d = r - (radius[i0] * (1 - frac) + radius[(i0 + 1) % N_ANGLES] * frac)
        at = (brow + origin[0]) * self.size + (bcol + origin[1])
        return _Band(idx, at, m.ravel()[idx], level, dx, dy, r, theta, bins, d)

    def _strands(self, band: _Band, hair: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(alpha, strand alpha, strand tone)`` per band pixel: strands, hair volume and fuzz
        outside the raster silhouette where the outline is hair."""
        n = len(self._strand_alpha)
        pos = (band.theta + np.float32(np.pi)) * np.float32(n / (2 * np.pi))
        j0 = pos.astype(np.int32) % n
        j1, f = (j0 + 1) % n, pos - np.floor(pos)
        lerp = lambda a: a[j0] * (1 - f) + a[j1] * f  # noqa: E731
        s_alpha, s_len = lerp(self._strand_alpha), lerp(self._strand_len)
        d = np.maximum(band.d, 0.0)
        a_strand = s_alpha * np.clip(1.0 - d / s_len, 0.0, 1.0)
        a_volume = np.clip(self._scale - d + 0.5, 0.0, 1.0)
        a_fuzz = 0.25 * np.exp(-d / (1.5 * self._scale))
        cover = 1.0 - (1.0 - a_strand) * (1.0 - a_volume) * (1.0 - a_fuzz)
        outside = ~band.inside & (band.d > 0)
        return (
            np.where(outside, np.float32(self.detail) * hair * cover, 0.0),
            s_alpha,
            lerp(self._strand_tone),
        )

    def _lights(
        self, cam: PinholeCamera, band: _Band, hair: np.ndarray, s_alpha: np.ndarray,
        rgba: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """``(rim, sheen, backlight)`` per band pixel, from lights fixed in the world: a rim along
        the outline facing the rim light (behind the head), a sheen on the hair outline toward
        the key light's half vector; both move as the camera or the head turns."""
        k, sc = self.detail, self._scale
        rim_cam, key_cam = cam.rotation @ RIM_LIGHT, cam.rotation @ KEY_LIGHT
        back = float(np.clip(rim_cam[2] + 0.2, 0.0, 1.0))
        lx, ly = (float(v) for v in rim_cam[:2] / max(np.linalg.norm(rim_cam[:2]), 1e-6))
        facing = np.clip((band.dx * lx + band.dy * ly) / band.r, 0.0, 1.0)
        facing *= np.sqrt(facing)
        lit = band.level > 0
        fade = np.exp(-np.maximum(band.level - 1.0, 0.0) / np.float32(1.2 * sc))
        rim = np.float32(0.45 * k * back) * facing * fade * lit
        half = key_cam + np.array([0.0, 0.0, -1.0])
        hx, hy = (float(v) for v in half[:2] / max(np.linalg.norm(half[:2]), 1e-6))
        toward = np.clip((band.dx * hx + band.dy * hy) / band.r, 0.0, 1.0) ** 2
        px = rgba.reshape(-1, 4)[band.at]
        dark = sf.smoothstep(200.0, 110.0, px[:, 0].astype(np.float32) + px[:, 1])  # hair
        sheen = np.float32(0.3 * k) * hair * toward * dark * (0.6 + 0.4 * s_alpha) * lit
        sheen *= np.exp(-0.5 * ((band.level - 0.35 * self._depth) / (0.3 * self._depth)) ** 2)
        return rim, sheen, np.float32(0.8 * k * back) * facing  # backlit strands glow

    def _neck(self, win: tuple[slice, slice], p0: np.ndarray, down: np.ndarray) -> np.ndarray:
        """(h, w) float32 shading of the window by head height y (a linear function of the
        pixel): darker toward the bottom of the neck, a shadow under the chin."""
        sx, sy = (float(v) for v in down - p0)
        gain = -0.1 / (sx * sx + sy * sy)
        rows, cols = win
        y_row = (gain * sy) * (np.arange(rows.start, rows.stop, dtype=np.float32) - float(p0[1]))
        y_col = (gain * sx) * (np.arange(cols.start, cols.stop, dtype=np.float32) - float(p0[0]))
        i = (y_row[:, None] + y_col[None, :] - _Y_LO) * (len(_NECK) / (_Y_HI - _Y_LO))
        return 1.0 - np.float32(self.detail) * _NECK[np.clip(i.astype(np.int32), 0, len(_NECK) - 1)]

    def _hairness(
        self, cam: PinholeCamera, rot: np.ndarray, t: np.ndarray, centre: np.ndarray, up: np.ndarray
    ) -> np.ndarray:
        """(N_ANGLES,) how much of the outline at each angle around ``centre`` is hair."""
        f, v, nv = self._follow, self._verts, self._normals  # the neck takes part of the pose
        world = v + f * (v @ rot.T.astype(np.float32) + t.astype(np.float32) - v)
        n = nv + f * (nv @ rot.T.astype(np.float32) - nv)
        p = world @ cam.rotation.T.astype(np.float32) + cam.translation.astype(np.float32)
        n = n @ cam.rotation.T.astype(np.float32)
        cos_p = n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1] + n[:, 2] * p[:, 2]
        grazing = cos_p * cos_p < 0.09 * (p[:, 0] ** 2 + p[:, 1] ** 2 + p[:, 2] ** 2)  # |cos| < 0.3
        p, hair = p[grazing], self._hair[grazing]
        qx = cam.fx * p[:, 0] / p[:, 2] + (cam.cx - centre[0])
        qy = cam.fy * p[:, 1] / p[:, 2] + (cam.cy - centre[1])
        theta = np.arctan2(-qx * up[1] + qy * up[0], qx * up[0] + qy * up[1])
        bins = ((theta + np.pi) * (N_ANGLES / (2 * np.pi))).astype(np.int64) % N_ANGLES
        votes = _circular_smooth(np.bincount(bins, weights=hair, minlength=N_ANGLES), 2)
        total = _circular_smooth(np.bincount(bins, minlength=N_ANGLES).astype(np.float64), 2)
        frac = votes / np.maximum(total, 1e-9)
        return sf.smoothstep(0.35, 0.65, frac) * (total > 0.5)

    def _shadow(self, mask: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
        """The head's soft shadow on the wall behind it over ``box`` (float32 in [0, 1]), cast by
        a light above and left of the cameras (offset down-right, blurred), at a quarter size."""
        f = max(1, self.size // 64)
        small = Image.fromarray(mask.astype(np.uint8) * 255).reduce(f)
        shifted = Image.new("L", small.size, 0)
        down, right = self._shadow_offset
        shifted.paste(small, (round(right / f), round(down / f)))
        blurred = shifted.filter(ImageFilter.GaussianBlur(0.02 * self.size / f))
        rows, cols = box
        if f > 1:  # upsample only the box (PIL box: left, upper, right, lower in small pixels)
            area = (cols.start / f, rows.start / f, cols.stop / f, rows.stop / f)
            size = (cols.stop - cols.start, rows.stop - rows.start)
            blurred = blurred.resize(size, Image.BILINEAR, box=area)
        else:
            blurred = blurred.crop((cols.start, rows.start, cols.stop, rows.stop))
        return np.asarray(blurred, dtype=np.float32) * np.float32(1 / 255)
