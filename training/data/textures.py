"""Per-frame dynamic mouth and eye textures of the synthetic actor (paper Sec. 3).

The paper extracts a texture per frame from its multi-view capture, for what the coarse mesh
cannot show; its face VAEs learn these crops. The synthetic actor paints them instead, into the
atlas's mouth and eye rectangles, from the frame's full expression weights ``w`` and gaze:

* mouth: the interior of the mouth band (cavity darkening as the jaw opens, upper and lower
  teeth that the lips uncover or cover, a tongue that moves with the jaw and the viseme-like
  weights), and lip shading (a dark, crisp contact line and thinner, paler lips when pressed,
  gloss and vertical wrinkles when puckered, corner creases and nasolabial folds with a smile,
  corner shadows with a frown);
* eyes: each eye's lids (blink, squint, and the upper lid following a downward gaze), iris and
  pupil moving with the gaze (clipped by the lids), and brow wrinkles (forehead lines with
  ``brow_raise``, vertical frown lines with ``brow_lower``, crow's feet with a squint).

The per-texel head coordinates of both rectangles are computed once (``training.head.atlas``
functions, the same code that painted the static atlas); a frame only repaints the small windows
that its weights change, so at ``w = 0`` and zero gaze the textures are the static atlas crops
byte for byte, and the rasterizer's neutral picture does not change.
"""

from __future__ import annotations

import numpy as np

from avatar_runtime.render.head import HeadModel
from training.head import atlas as atlas_mod
from training.head import surface as sf

#: Radius (metres) of the eyeball the iris turns on: gaze yaw/pitch move it by R sin(angle).
EYEBALL_RADIUS = 0.011
#: The iris stays this close (metres) to the middle of the opening, horizontally / vertically.
IRIS_TRAVEL = (0.0075, 0.004)
GLOSS = np.array([252.0, 226.0, 220.0], dtype=np.float32)


def _slices(mask: np.ndarray, pad: int = 1) -> tuple[slice, slice]:
    """The bounding box of ``mask`` (grown by ``pad``) as (rows, cols) slices."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if not len(rows):
        raise ValueError("an empty texture window")
    h, w = mask.shape
    return (
        slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
        slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)),
    )


def _line(px: np.ndarray, py: np.ndarray, a: tuple, b: tuple, sigma: float) -> np.ndarray:
    """A soft line (Gaussian across, tapered at both ends) on the segment a -> b (metres)."""
    ax, ay = a
    vx, vy = b[0] - ax, b[1] - ay
    s = np.clip(((px - ax) * vx + (py - ay) * vy) / (vx * vx + vy * vy), 0.0, 1.0)
    dist = np.hypot(px - ax - s * vx, py - ay - s * vy)
    return np.exp(-0.5 * (dist / sigma) ** 2) * np.sin(np.pi * s) ** 0.5


def _store(out: np.ndarray, win: tuple[slice, slice], planes: np.ndarray) -> None:
    """Round the float planes (3, h, w) into the RGB of ``out[win]`` (uint8), plane by plane."""
    for c in range(3):
        out[win + (c,)] = np.clip(np.rint(planes[c]), 0, 255)


class _Region:
    """One atlas rectangle: its static RGBA crop and its windows' shading maps."""

    def __init__(self, atlas: np.ndarray, rect: tuple[int, int, int, int]) -> None:
        x, y, w, h = rect
        self.rect = rect
        self.static = np.empty((h, w, 4), dtype=np.uint8)
        self.static[..., :3] = atlas[y : y + h, x : x + w, :3]
        self.static[..., 3] = 255
        self.maps: dict[str, tuple[tuple[slice, slice], np.ndarray]] = {}

    def add_map(self, name: str, field: np.ndarray, floor: float = 2e-3) -> None:
        """Keep ``field`` (h, w) only over the window where it exceeds ``floor``."""
        win = _slices(field > floor)
        self.maps[name] = (win, np.where(field[win] > floor, field[win], 0.0).astype(np.float32))

    def shade(self, out: np.ndarray, terms: list[tuple[str, float, np.ndarray | None]]) -> None:
        """Apply ``(map, amount, colour)`` terms to ``out`` (h, w, 4) in place: a colour tints
        toward it by ``amount * map``, ``None`` darkens by it; one pass over their windows."""
        active = [(name, a, c) for name, a, c in terms if a > 0.0]
        if not active:
            return
        wins = [self.maps[name][0] for name, _, _ in active]
        r0, r1 = min(w[0].start for w in wins), max(w[0].stop for w in wins)
        c0, c1 = min(w[1].start for w in wins), max(w[1].stop for w in wins)
        win = (slice(r0, r1), slice(c0, c1))
        px = np.stack([out[win + (c,)] for c in range(3)]).astype(np.float32)  # (3, h, w)
        dark = np.zeros(px.shape[1:], dtype=np.float32)
        for name, amount, colour in active:
            (rows, cols), field = self.maps[name]
            local = (slice(rows.start - r0, rows.stop - r0), slice(cols.start - c0, cols.stop - c0))
            if colour is None:
                dark[local] += amount * field
            else:
                tint = np.minimum(amount * field, 1.0)
                for c in range(3):
                    p = px[(c,) + local]
                    p += (colour[c] - p) * tint
        px *= 1.0 - np.minimum(dark, 0.9)
        _store(out, win, px)


class TexturePainter:
    """Paints the dynamic mouth and eye textures of one frame from its expression weights.

    Args:
        head: the head model (its rectangles, atlas size and expression names).
        atlas: (H, W, 3|4) uint8 static atlas of the procedural head (``paint_atlas``).
        palette: the colours the atlas was painted with (``paint_atlas(palette=...)``).

    Raises:
        ValueError: the atlas does not fit the head, or it is not the procedural atlas whose
            features this painter redraws (the neutral repaint differs from it).
    """

    def __init__(
        self, head: HeadModel, atlas: np.ndarray, palette: atlas_mod.Palette | None = None
    ) -> None:
        self.palette = palette or atlas_mod.DEFAULT_PALETTE
        self._lip = self.palette.rgb("lip")
        self._pale_lip = np.asarray(self.palette.pale_lip, dtype=np.float32)
        width, height = head.atlas_size
        if atlas.dtype != np.uint8 or atlas.shape[:2] != (height, width) or atlas.ndim != 3:
            raise ValueError(
                f"atlas must be ({height}, {width}, 3|4) uint8, got {atlas.shape} {atlas.dtype}"
            )
        if width != height:
            raise ValueError(f"the procedural atlas is square, got {width}x{height}")
        self.size = width
        self._index = {name: i for i, name in enumerate(head.expression_names)}
        self.n_expressions = len(head.expression_names)
        self._mouth = _Region(atlas, head.mouth_rect.pixels(width, height))
        self._eyes = _Region(atlas, head.eyes_rect.pixels(width, height))
        self._setup_mouth()
        self._setup_eyes()
        self._check_neutral()

    @property
    def mouth_shape(self) -> tuple[int, int]:
        """(height, width) of the mouth texture (``Rasterizer.texture_shape("mouth")``)."""
        return self._mouth.static.shape[:2]

    @property
    def eyes_shape(self) -> tuple[int, int]:
        """(height, width) of the eye texture (``Rasterizer.texture_shape("eyes")``)."""
        return self._eyes.static.shape[:2]

    # -- set-up: per-texel geometry and shading maps, once ----------------------------------

    def _setup_mouth(self) -> None:
        tex = atlas_mod.skin_texels(self.size, self._mouth.rect)
        _, inside = atlas_mod.mouth_band_masks(tex)
        self._band_win = _slices(inside, pad=0)
        beta, bx = tex.band[self._band_win], tex.x[self._band_win]
        # The interior is a rectangle of texels whose band position depends on the row only and
        # whose x on the column only (the band is one row of the mesh): paint it separably.
        if not (
            inside[self._band_win].all() and np.ptp(beta, 1).max() == 0 and np.ptp(bx, 0).max() == 0
        ):
            raise ValueError("the mouth band is not a separable rectangle of texels")
        self._band_beta = beta[:, :1].astype(np.float32)  # (h, 1)
        self._band_x = bx[:1, :].astype(np.float32)  # (1, w)
        x, y, front = tex.x, tex.y, tex.front * (tex.band < 0)  # the band is repainted apart
        ax, dy = np.abs(x), y - sf.Y_SEAM
        d = atlas_mod.lip_outline(x, y)
        lips = front * np.clip(0.5 - d / 0.0012, 0.0, 1.0) * (ax < 0.027)
        m = self._mouth
        m.add_map("press_line", front * np.exp(-0.5 * (dy / 0.00035) ** 2) * (ax < 0.026))
        m.add_map("press_thin", lips * sf.smoothstep(-0.0032, -0.0004, d))
        m.add_map("lips", lips)
        gloss = sf.gauss(x, y, 0.0, sf.Y_SEAM + 0.0048, 0.007, 0.0015)
        gloss += sf.gauss(x, y, 0.0, sf.Y_SEAM - 0.0058, 0.008, 0.0017)
        m.add_map("gloss", lips * gloss)
        ripple = (0.5 + 0.5 * np.cos(2 * np.pi * x / 0.0019)) ** 6
        m.add_map("pucker_lines", lips * ripple * (1.0 - np.exp(-np.abs(dy) / 0.002)))
        for side, tag in ((1, "l"), (-1, "r")):
            half = front * (side * x > 0)
            crease = sf.gauss(ax, y, 0.0275, sf.Y_SEAM + 0.0004, 0.0022, 0.0011)
            m.add_map(f"corner_{tag}", half * crease)
            fold = _line(side * x, y, (0.0165, -0.029), (0.0345, -0.061), 0.0011)
            m.add_map(f"fold_{tag}", half * fold)
            m.add_map(
                f"frown_{tag}", half * sf.gauss(ax, y, 0.027, sf.Y_SEAM - 0.003, 0.003, 0.002)
            )

    def _setup_eyes(self) -> None:
        tex = atlas_mod.skin_texels(self.size, self._eyes.rect)
        base = atlas_mod.eye_base(self.size, self._eyes.rect, palette=self.palette)
        self._eye_windows = []
        for side in (1, -1):  # +1: the actor's left eye (+x)
            dx, dy = tex.x - side * sf.EYE_X, tex.y - sf.Y_EYES
            # Everything paint_eye draws lies in here, for any lid and iris parameters.
            win = _slices((np.abs(dx) < 0.0141) & (dy > -0.0052) & (dy < 0.0118))
            dx, dy, front = (np.ascontiguousarray(a[win], np.float32) for a in (dx, dy, tex.front))
            base_cf = np.ascontiguousarray(np.moveaxis(base[win], -1, 0), dtype=np.float32)
            self._eye_windows.append((side, win, dx, dy, front, base_cf))
        x, y, front = tex.x, tex.y, tex.front
        ax = np.abs(x)
        arch, half, _ = atlas_mod.brow_line(x)
        e = self._eyes
        lines = sum(
            np.exp(-0.5 * ((y - arch - half - 0.0036 - 0.0031 * k - 0.0005 * np.sin(x / 0.011 + k))
                           / 0.00032) ** 2)
            for k in range(3)
        )  # fmt: skip
        e.add_map("forehead", front * lines * sf.smoothstep(0.047, 0.030, ax))
        slant = ax - 0.0042 - 0.10 * (y - 0.030)
        frown = np.exp(-0.5 * (slant / 0.00045) ** 2) * sf.smoothstep(0.021, 0.025, y)
        e.add_map("frown", front * frown * sf.smoothstep(0.039, 0.034, y))
        for side, tag in ((1, "l"), (-1, "r")):
            corner = (sf.EYE_X + 0.0150, sf.Y_EYES + 0.0005)
            feet = sum(
                _line(side * x, y, corner, (corner[0] + 0.0065, corner[1] + 0.0065 * s), 0.00035)
                for s in (-0.5, 0.0, 0.5)
            )
            e.add_map(f"crow_{tag}", front * (side * x > 0) * feet)

    def _check_neutral(self) -> None:
        """Redraw both regions with neutral parameters: they must be the atlas crops."""
        mouth, eyes = self._mouth.static.copy(), self._eyes.static.copy()
        self._paint_band(mouth, {})
        for _, win, dx, dy, front, base in self._eye_windows:
            img = base.copy()  # (3, h, w): painted through its (h, w, 3) view
            atlas_mod.paint_eye(img.transpose(1, 2, 0), dx, dy, front, palette=self.palette)
            _store(eyes, win, img)
        for name, got, want in (("mouth", mouth, self._mouth), ("eyes", eyes, self._eyes)):
            diff = np.abs(got.astype(np.int16) - want.static).max()
            if diff > 2:
                raise ValueError(
                    f"the atlas {name} rectangle is not the procedural atlas's (a neutral "
                    f"repaint differs by {diff} grey levels); TexturePainter paints the "
                    "procedural head only"
                )

    # -- per frame ---------------------------------------------------------------------------

    def _w(self, w: np.ndarray, name: str) -> float:
        i = self._index.get(name)
        return 0.0 if i is None else float(min(max(w[i], 0.0), 1.2))

    def _paint_band(self, out: np.ndarray, params: dict) -> None:
        col = atlas_mod.mouth_interior(self._band_beta, self._band_x, lip_rgb=self._lip, **params)
        _store(out, self._band_win, np.moveaxis(col, -1, 0))

    def _paint_mouth(self, w: np.ndarray, out: np.ndarray) -> None:
        g = lambda name: self._w(w, name)  # noqa: E731
        jaw, pucker, funnel, press = g("jaw_open"), g("lip_pucker"), g("lip_funnel"), g("lip_press")
        st_l, st_r, sm_l, sm_r = g("lip_stretch_l"), g("lip_stretch_r"), g("smile_l"), g("smile_r")
        stretch, smile = 0.5 * (st_l + st_r), 0.5 * (sm_l + sm_r)
        raise_up, depress, sneer = g("upper_lip_raise"), g("lower_lip_depress"), g("nose_sneer")
        tip = min(g("tongue_tip"), 1.0)
        if (jaw or pucker or funnel or press or stretch or smile or raise_up or depress or sneer
                or tip):
            cover = min(press + 0.8 * pucker + 0.5 * funnel, 1.0)  # lips rolled over the teeth
            show_up = min(smile + raise_up + 0.5 * stretch + 0.3 * sneer, 1.0)
            show_lo = min(depress + 0.5 * stretch, 1.0)
            back = min(pucker + funnel, 1.0)  # rounded lips: the tongue pulls back
            fwd = max(min(stretch + 0.6 * smile - pucker - funnel, 1.0), 0.0)  # spread: it rises
            # Everything goes continuously back to the static atlas as the weights go to 0, so
            # the texture is a smooth function of w (the face VAE learns it).
            ramp = float(sf.smoothstep(0.0, 0.2, jaw + 0.3 * show_up + 0.3 * show_lo))
            params = {
                "wall_shade": 1.0 - 0.4 * min(jaw, 1.0),
                "throat_shade": 1.0 - 0.6 * min(jaw, 1.0),
                "throat_beta": 0.47 + 0.07 * min(jaw, 1.0),
                "dark_width": (0.1 + 0.04 * jaw, 0.012 + 0.010 * jaw),
                "tongue": (
                    0.66 - 0.03 * ramp - 0.03 * fwd + 0.05 * back + 0.02 * jaw,
                    0.02 + 0.004 * jaw - 0.004 * back,
                    0.09 + 0.02 * jaw - 0.02 * back,
                ),
                "tongue_shade": 1.0 + 0.08 * fwd - 0.3 * back,
                "tongue_tip": tip * (1.0 - cover),  # lips over the teeth hide it
                "upper_teeth": (min(max(0.17 - 0.07 * show_up + 0.07 * cover, 0.08), 0.3), 0.33),
                "lower_teeth": (0.69, min(max(0.83 + 0.06 * show_lo - 0.07 * cover, 0.72), 0.93)),
                "lower_teeth_shade": 1.0 - 0.2 * min(jaw, 1.0),
                "front_teeth": (
                    ramp * (0.9 + 0.1 * show_up) * (1.0 - 0.7 * cover),
                    ramp * (0.5 + 0.4 * show_lo) * (1.0 - 0.8 * cover),
                ),
            }  # fmt: skip
            self._paint_band(out, params)
        frown_l, frown_r = g("frown_l"), g("frown_r")
        self._mouth.shade(
            out,
            [  # pressed lips look thinner and paler, stretched ones a little paler
                ("press_thin", 0.6 * press, self._pale_lip),
                ("lips", 0.25 * stretch, self._pale_lip),
                ("gloss", 0.45 * pucker + 0.3 * funnel, GLOSS),
                ("press_line", 0.45 * press, None),
                ("pucker_lines", 0.22 * pucker + 0.1 * funnel, None),
                ("corner_l", 0.35 * (sm_l + 0.6 * st_l), None),
                ("corner_r", 0.35 * (sm_r + 0.6 * st_r), None),
                ("fold_l", 0.28 * sm_l, None),
                ("fold_r", 0.28 * sm_r, None),
                ("frown_l", 0.3 * frown_l, None),
                ("frown_r", 0.3 * frown_r, None),
            ],
        )

    def _paint_eyes(self, w: np.ndarray, gaze: np.ndarray, out: np.ndarray) -> None:
        yaw, pitch = float(gaze[0]), float(gaze[1])
        offset = (
            float(np.clip(EYEBALL_RADIUS * np.sin(yaw), -IRIS_TRAVEL[0], IRIS_TRAVEL[0])),
            float(np.clip(EYEBALL_RADIUS * np.sin(pitch), -IRIS_TRAVEL[1], IRIS_TRAVEL[1])),
        )
        scale = max(float(np.cos(yaw)), 0.7)
        look_down = 0.5 * max(-float(np.sin(pitch)), 0.0)  # the upper lid follows the eye down
        brow_lower = self._w(w, "brow_lower")
        for side, win, dx, dy, front, base in self._eye_windows:
            tag = "l" if side > 0 else "r"
            squint, smile = self._w(w, f"eye_squint_{tag}"), self._w(w, f"smile_{tag}")
            closure = min(
                self._w(w, f"blink_{tag}") + 0.3 * squint + look_down + 0.15 * brow_lower, 1.0
            )
            lower = min(0.6 * squint + 0.25 * smile, 1.0)
            if closure or lower or offset[0] or offset[1]:
                img = base.copy()  # (3, h, w): painted through its (h, w, 3) view
                atlas_mod.paint_eye(
                    img.transpose(1, 2, 0), dx, dy, front, closure=closure, lower_lid=lower,
                    iris_offset=offset, iris_scale=scale, palette=self.palette,
                )  # fmt: skip
                _store(out, win, img)
        g = lambda name: self._w(w, name)  # noqa: E731
        self._eyes.shade(
            out,
            [
                ("forehead", 0.24 * g("brow_raise"), None),
                ("frown", 0.32 * brow_lower, None),
                ("crow_l", 0.25 * (g("eye_squint_l") + 0.5 * g("smile_l")), None),
                ("crow_r", 0.25 * (g("eye_squint_r") + 0.5 * g("smile_r")), None),
            ],
        )

    def _check(self, w: np.ndarray, gaze: np.ndarray, batch: bool) -> tuple[np.ndarray, np.ndarray]:
        w, gaze = np.asarray(w, dtype=np.float64), np.asarray(gaze, dtype=np.float64)
        lead = (w.shape[0],) if batch and w.ndim == 2 else ()
        if (
            w.shape != lead + (self.n_expressions,)
            or gaze.shape != lead + (2,)
            or (batch and not lead)
        ):
            want = "(N, E) and (N, 2)" if batch else "(E,) and (2,)"
            raise ValueError(
                f"expression weights and gaze must be {want} with E = {self.n_expressions}, "
                f"got {w.shape} and {gaze.shape}"
            )
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(gaze))):
            raise ValueError("expression weights and gaze must be finite")
        return w, gaze

    def _paint_into(
        self, w: np.ndarray, gaze: np.ndarray, mouth: np.ndarray, eyes: np.ndarray
    ) -> None:
        mouth[...] = self._mouth.static
        eyes[...] = self._eyes.static
        self._paint_mouth(w, mouth)
        self._paint_eyes(w, gaze, eyes)

    def paint(self, w: np.ndarray, gaze: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The textures of one frame.

        Args:
            w: (E,) full expression weights, in ``head.expression_names`` order.
            gaze: (2,) eye yaw and pitch in radians relative to the head (+yaw toward +x, the
                actor's left; +pitch up).

        Returns:
            ``(mouth (h, w, 4), eyes (h, w, 4))`` uint8 RGBA, alpha 255.

        Raises:
            ValueError: wrong shapes or non-finite values.
        """
        w, gaze = self._check(w, gaze, batch=False)
        mouth = np.empty(self.mouth_shape + (4,), dtype=np.uint8)
        eyes = np.empty(self.eyes_shape + (4,), dtype=np.uint8)
        self._paint_into(w, gaze, mouth, eyes)
        return mouth, eyes

    def paint_batch(self, w: np.ndarray, gaze: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``paint`` for N frames: ``w`` (N, E), ``gaze`` (N, 2) -> (N, h, w, 4) uint8 each."""
        w, gaze = self._check(w, gaze, batch=True)
        n = w.shape[0]
        mouths = np.empty((n,) + self.mouth_shape + (4,), dtype=np.uint8)
        eyes = np.empty((n,) + self.eyes_shape + (4,), dtype=np.uint8)
        for i in range(n):
            self._paint_into(w[i], gaze[i], mouths[i], eyes[i])
        return mouths, eyes
