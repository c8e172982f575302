"""Paints the static texture atlas: skin, hair, brows, eyes, lips, nostrils, ears, mouth interior.

Every texel of the skin chart is mapped back to its point on the head with the same functions that
build the mesh (``surface``, ``mesh.t_of_v``), and painted by where it is on the face. The paint is
deliberately simple: the dynamic mouth/eye textures and the neural renderer add the detail later.

The pieces that the dynamic textures repaint per frame are public, so the per-frame painter
(``training.data.textures``) and this one draw with the same code: ``skin_texels`` gives the head
coordinates of any window of texels (computed once), ``eye_base`` the skin under the eyes,
``paint_eye`` one eye with lids, iris and pupil, ``mouth_interior`` the mouth band, and
``lip_outline`` / ``brow_line`` the shapes that lip shading and brow wrinkles follow. With their
default parameters they reproduce ``paint_atlas`` byte for byte.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from training.head import mesh, torso
from training.head import surface as sf

LIP = np.array([178.0, 94.0, 92.0])
SCLERA = np.array([236.0, 231.0, 226.0])
PUPIL = np.array([14.0, 13.0, 15.0])
TEETH = np.array([234.0, 228.0, 212.0])
THROAT = np.array([34.0, 9.0, 11.0])
MOUTH_WALL = np.array([112.0, 38.0, 44.0])
TONGUE = np.array([176.0, 84.0, 88.0])


@dataclass(frozen=True)
class Palette:
    """The colours of one actor that vary from person to person (RGB, 0-255).

    The default is the default actor's, exactly the module constants, so the default paint is
    unchanged byte for byte; ``training.head.identity`` draws others. Sclera, pupil, teeth and
    the mouth interior are everyone's.
    """

    skin: tuple[float, float, float] = (224.0, 172.0, 146.0)
    cheek: tuple[float, float, float] = (214.0, 132.0, 118.0)
    """Warmth on cheeks, nose and chin."""
    crease: tuple[float, float, float] = (190.0, 135.0, 118.0)
    """The upper-lid crease."""
    nostril: tuple[float, float, float] = (70.0, 38.0, 36.0)
    hair: tuple[float, float, float] = (50.0, 35.0, 26.0)
    brow: tuple[float, float, float] = (62.0, 44.0, 33.0)
    lash: tuple[float, float, float] = (30.0, 20.0, 18.0)
    lip: tuple[float, float, float] = (178.0, 94.0, 92.0)
    pale_lip: tuple[float, float, float] = (196.0, 132.0, 122.0)
    """Lips pressed thin or stretched (the dynamic mouth texture)."""
    iris: tuple[float, float, float] = (72.0, 98.0, 122.0)
    shirt: tuple[float, float, float] = torso.SHIRT

    def rgb(self, name: str) -> np.ndarray:
        """One colour as a float64 array."""
        return np.array(getattr(self, name), dtype=np.float64)


DEFAULT_PALETTE = Palette()

#: Half-width (metres) of an eye opening, measured from its centre at (+-EYE_X, Y_EYES).
EYE_HALF_WIDTH = 0.0135


@dataclass(frozen=True)
class SkinTexels:
    """Where the texel centres of a window of the skin chart lie on the head.

    Attributes:
        window: ``(x, y, w, h)`` of the window in atlas pixels (y from the top).
        u: (h, w) float64 texture u of each texel centre.
        phi: (h, w) float64 azimuth of its surface point (0 at the front, + toward +x).
        t: (h, w) float64 row parameter (0 at the crown, 1 at the neck base).
        band: (h, w) float64 position inside the mouth band (0 top, 1 bottom), -1 outside it.
        x: (h, w) float64 head x (metres) of the base surface point.
        y: (h, w) float64 head y (metres) of the base surface point.
        front: (h, w) float64 frontness weight (1 on the face, 0 toward the sides).
    """

    window: tuple[int, int, int, int]
    u: np.ndarray
    phi: np.ndarray
    t: np.ndarray
    band: np.ndarray
    x: np.ndarray
    y: np.ndarray
    front: np.ndarray


def skin_texels(size: int, window: tuple[int, int, int, int] | None = None) -> SkinTexels:
    """Head coordinates of the texels of ``window`` (default: the whole skin chart) of a
    ``size`` x ``size`` atlas."""
    rows = round(mesh.HEAD_V * size)
    x0, y0, w, h = window if window is not None else (0, 0, size, rows)
    if not (0 <= x0 and x0 + w <= size and 0 <= y0 and y0 + h <= rows and w > 0 and h > 0):
        raise ValueError(f"window {window} is not inside the {size}x{rows} skin chart")
    v = (np.arange(y0, y0 + h) + 0.5) / size
    u = (np.arange(x0, x0 + w) + 0.5) / size
    t, band = mesh.t_of_v(v)
    phi = sf.azimuth(u)
    P, T = np.meshgrid(phi, t)
    p = sf.base_point(P, T)
    return SkinTexels(
        window=(x0, y0, w, h),
        u=np.broadcast_to(u[None, :], P.shape),
        phi=P,
        t=T,
        band=np.broadcast_to(band[:, None], P.shape),
        x=p[..., 0],
        y=p[..., 1],
        front=sf.frontness(P),
    )


def _noise(shape: tuple[int, int], cells: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Smooth value noise in [-1, 1] of ``shape`` from a ``cells`` grid of random values."""
    small = rng.uniform(-1.0, 1.0, size=cells).astype(np.float32)
    im = Image.fromarray(small, mode="F").resize((shape[1], shape[0]), Image.BICUBIC)
    return np.clip(np.asarray(im, dtype=np.float64), -1.0, 1.0)


def _blend(
    img: np.ndarray, colour: np.ndarray, w: np.ndarray, shade: np.ndarray | None = None
) -> None:
    """``img = img * (1 - w) + (colour * shade) * w``, channel by channel.

    Per channel rather than with a trailing broadcast axis: numpy is several times faster on
    whole planes, and a channel-first buffer seen as (h, w, 3) then only touches contiguous
    memory. The colour takes the image's dtype, so a float32 repaint stays float32.
    """
    w = np.clip(w, 0.0, 1.0)
    keep = 1 - w
    colour = np.asarray(colour, dtype=img.dtype)
    for c in range(3):
        tint = colour[..., c] if shade is None else colour[..., c] * shade
        img[..., c] = img[..., c] * keep + tint * w


def _soft(d: np.ndarray, width: float) -> np.ndarray:
    """1 inside (d < 0), 0 outside, with a linear edge of ``width`` (anti-aliased paint)."""
    return np.clip(0.5 - d / width, 0.0, 1.0)


def _skin_grain(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """The skin's brightness noise over the whole chart (draws the first two noises of ``rng``)."""
    return 1.0 + 0.035 * _noise(shape, (24, 24), rng) + 0.02 * _noise(shape, (96, 96), rng)


def brow_line(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The brows: ``(arch_y, half_thickness, inside)`` by lateral position ``x`` (metres)."""
    ax = np.abs(x)
    s = np.clip((ax - 0.010) / 0.046, 0.0, 1.0)
    arch = 0.030 + 0.007 * np.sin(np.pi * np.clip(s * 0.85 + 0.1, 0, 1))
    half = 0.0028 * (1.0 - 0.6 * s)
    return arch, half, (ax > 0.010) & (ax < 0.057)


def lip_outline(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance-like field of the lips: < 0 on the red of the lips, 0 at their outline."""
    ax = np.abs(x)
    # Cupid's bow on the upper lip, fuller lower lip.
    h_up = 0.0085 * np.sqrt(np.clip(1 - (x / 0.026) ** 2, 0, 1)) + 0.0012 * (
        np.exp(-0.5 * ((ax - 0.005) / 0.003) ** 2) - np.exp(-0.5 * (x / 0.002) ** 2)
    )
    h_lo = 0.0095 * np.clip(1 - (x / 0.024) ** 2, 0, 1) ** 0.6
    return np.where(y >= sf.Y_SEAM, (y - sf.Y_SEAM) - h_up, (sf.Y_SEAM - y) - h_lo)


def _under_eyes(
    img: np.ndarray, x: np.ndarray, y: np.ndarray, front: np.ndarray, palette: Palette
) -> None:
    """Warmth on cheeks, nose and chin, and the brows: what lies under the eye paint."""
    ax = np.abs(x)
    _blend(
        img,
        palette.rgb("cheek"),
        0.35
        * front
        * (sf.gauss(ax, y, 0.045, -0.018, 0.014, 0.012) + sf.gauss(x, y, 0.0, -0.012, 0.008, 0.01)),
    )
    # Brows: an arch above each eye, thinning toward the temple.
    arch, half, inside = brow_line(x)
    _blend(img, palette.rgb("brow"), 0.9 * front * inside * _soft(np.abs(y - arch) - half, 0.0012))


def paint_eye(
    img: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    front: np.ndarray,
    *,
    closure: float = 0.0,
    lower_lid: float = 0.0,
    iris_offset: tuple[float, float] = (0.0, 0.0),
    iris_scale: float = 1.0,
    palette: Palette = DEFAULT_PALETTE,
) -> None:
    """Paint one eye into ``img`` (..., 3): almond opening with sclera, iris, pupil, lash line.

    Args:
        img: float64 colours, painted in place.
        dx, dy: head coordinates (metres) of the texels relative to the eye centre.
        front: frontness weight of the texels.
        closure: 0 open, 1 closed: the upper lid comes down to the lower one.
        lower_lid: 0..1, how far the lower lid rises (a squint), up to 3.2 mm at the middle.
        iris_offset: (x, y) shift of iris and pupil on the eyeball (metres; +x the actor's left,
            +y up); the lids clip them.
        iris_scale: horizontal foreshortening of the iris (cos of the gaze yaw).
        palette: the actor's colours (iris, crease, lashes).
    """
    k = np.clip(1 - (dx / EYE_HALF_WIDTH) ** 2, 0.0, 1.0)
    lo = -0.0042 * k**0.9
    if lower_lid:
        lo = lo + lower_lid * 0.0032 * k
    up = lo + (0.0060 * k**0.8 - lo) * (1.0 - closure)  # the upper lid comes down
    opening = _soft(np.maximum(dy - up, lo - dy), 0.0006) * (k > 0)
    lash = _soft(np.abs(dy - up - 0.0004) - 0.00045, 0.0005) * (k > 0.02)
    crease = _soft(np.abs(dy - 0.0060 * k**0.8 - 0.0042) - 0.0003, 0.0008) * (k > 0.1)
    _blend(img, palette.rgb("crease"), 0.5 * front * crease)
    # The eyeball is round: the sclera darkens toward the corners, under the upper lid.
    _blend(img, SCLERA, front * opening, shade=0.84 + 0.16 * k**0.5
           - 0.08 * np.clip((dy - up + 0.0016) / 0.0016, 0.0, 1.0))
    ix, iy = iris_offset
    if ix or iy or iris_scale != 1.0:
        r = np.hypot((dx - ix) / iris_scale, dy - 0.0004 - iy)
        glint = np.hypot(dx - ix + 0.0016, dy - iy - 0.0022)
    else:  # the static atlas, with exactly its arithmetic
        r = np.hypot(dx, dy - 0.0004)
        glint = np.hypot(dx + 0.0016, dy - 0.0022)
    _blend(
        img,
        palette.rgb("iris"),
        front * opening * _soft(r - 0.0058, 0.0004),
        shade=1.0 - 0.5 * np.clip(r - 0.004, 0, None) / 0.0018,
    )
    _blend(img, PUPIL, front * opening * _soft(r - 0.0024, 0.0003))
    _blend(
        img, np.array([250.0, 250.0, 250.0]), 0.8 * front * opening * _soft(glint - 0.0008, 0.0003)
    )
    # Wet highlights: the fill light's smaller glint, and the tear film on the lower lid's rim.
    fill = np.hypot(dx - ix - 0.0019, dy - iy - 0.0012)
    _blend(img, np.array([240.0, 240.0, 245.0]), 0.45 * front * opening * _soft(fill - 0.0004,
                                                                             0.0003))
    wet = _soft(np.abs(dy - lo - 0.00035) - 0.0002, 0.00025) * (k > 0.05)
    _blend(img, np.array([246.0, 226.0, 222.0]), 0.5 * front * wet)
    _blend(img, palette.rgb("lash"), front * lash)


def eye_base(
    size: int, window: tuple[int, int, int, int], seed: int = 7,
    palette: Palette = DEFAULT_PALETTE,
) -> np.ndarray:
    """The (h, w, 3) float64 paint of ``window`` before the eyes are drawn: skin, grain, warmth
    and brows, exactly as ``paint_atlas(size, seed)`` has it there.

    Valid for windows that hair, lips and nostrils do not reach, such as the eye rectangle.
    """
    rng = np.random.default_rng(seed)
    rows = round(mesh.HEAD_V * size)
    tex = skin_texels(size, window)
    x0, y0, w, h = tex.window
    img = np.empty((h, w, 3))
    img[...] = palette.rgb("skin")
    img *= _skin_grain((rows, size), rng)[y0 : y0 + h, x0 : x0 + w][..., None]
    img *= (1.0 - 0.08 * sf.smoothstep(0.72, 0.85, tex.t))[..., None]
    _under_eyes(img, tex.x, tex.y, tex.front, palette)
    return img


def _face(
    img: np.ndarray, x: np.ndarray, y: np.ndarray, front: np.ndarray, eye_closure: float,
    palette: Palette,
) -> None:
    ax = np.abs(x)
    _under_eyes(img, x, y, front, palette)
    for side in (1, -1):
        paint_eye(img, x - side * sf.EYE_X, y - sf.Y_EYES, front, closure=eye_closure,
                  palette=palette)
    # Lips with a darker contact line.
    d = lip_outline(x, y)
    lip = palette.rgb("lip")
    _blend(img, lip, 0.95 * front * _soft(d, 0.0012) * (ax < 0.027))
    _blend(img, lip * 0.6, front * _soft(np.abs(y - sf.Y_SEAM) - 0.0005, 0.0008) * (ax < 0.025))
    # Nostrils, on the underside of the nose.
    nostrils = sf.gauss(ax, y, 0.0075, -0.0275, 0.0028, 0.0016)
    _blend(img, palette.rgb("nostril"), 0.9 * front * nostrils)


def mouth_interior(
    beta: np.ndarray,
    x: np.ndarray,
    *,
    wall_shade: float = 1.0,
    throat_shade: float = 1.0,
    dark_width: tuple[float, float] = (0.1, 0.012),
    tongue: tuple[float, float, float] = (0.66, 0.02, 0.09),
    tongue_shade: float = 1.0,
    upper_teeth: tuple[float, float] = (0.17, 0.33),
    lower_teeth: tuple[float, float] = (0.69, 0.83),
    lower_teeth_shade: float = 1.0,
    throat_beta: float = 0.47,
    front_teeth: tuple[float, float] = (0.0, 0.0),
    lip_rgb: np.ndarray = LIP,
    tongue_tip: float = 0.0,
) -> np.ndarray:
    """Colours (..., 3) of the mouth band (beta = 0 top, 1 bottom) at lateral ``x``.

    The band holds, top to bottom: the upper inner lip, the upper teeth, the cavity (the back of
    the throat at beta 0.5, the tongue on its floor), the lower teeth and the lower inner lip.
    The defaults are the static atlas: a relaxed mouth. ``beta`` and ``x`` may be any
    broadcastable arrays (in the band x depends on the column only); float32 stays float32.
    The result is a channel-first buffer seen as (..., 3), so each ``[..., c]`` is contiguous.

    Args:
        beta, x: band position and lateral head position (metres) of the texels.
        wall_shade, throat_shade: brightness of the cavity walls and of the dark throat.
        dark_width: (band, metres) widths of the dark throat spot.
        tongue: (band centre, half-width in metres, half-height in band units) of the tongue.
        tongue_shade: brightness of the tongue.
        upper_teeth, lower_teeth: (top, bottom) band range of each row of teeth; the inner lips
            fill the band above the upper row and below the lower row.
        lower_teeth_shade: brightness of the lower teeth (the upper lip shades them).
        throat_beta: band position of the darkest spot of the throat.
        front_teeth: (upper, lower) opacity of the teeth seen through an open mouth. The cavity
            is mapped as seen from the front (band 0.34 at its top to 0.66 at its bottom), and an
            open mouth shows about 0.45 to 0.66 of it: the upper row is drawn just behind the
            upper lip (0.43 to 0.50), the lower one just behind the lower lip (0.60 to 0.67),
            both along a dental arch that recedes and darkens toward the mouth corners.
        lip_rgb: the actor's lip colour (the inner lips are 0.85 of it).
        tongue_tip: 0..1, the tongue tip raised into the gap between the front teeth: behind
            them at first (the ridge, for /t d n/), in front of them from 0.5 on (between the
            teeth, for /th/).
    """
    shape = np.broadcast_shapes(np.shape(beta), np.shape(x))
    dtype = np.result_type(beta, x)
    dark = np.exp(-0.5 * ((beta - throat_beta) / dark_width[0]) ** 2) * np.exp(
        -0.5 * (x / dark_width[1]) ** 2
    )
    t_beta, t_rx, t_rb = tongue
    tongue_w = _soft(np.hypot(x / t_rx, (beta - t_beta) / t_rb) - 1.0, 0.15)
    gaps = 0.25 * (np.abs(np.sin(np.pi * x / 0.0042)) < 0.12)  # seams between teeth
    # Rows of teeth: (coverage, colour, shading plane).
    rows = [
        (((beta > lo) & (beta < hi)).astype(dtype), (TEETH * shade).astype(dtype), 1 - gaps)
        for (lo, hi), shade in ((upper_teeth, 1.0), (lower_teeth, lower_teeth_shade))
    ]
    if front_teeth[0] or front_teeth[1]:
        arch = np.clip(1 - (x / 0.021) ** 2, 0.0, 1.0)  # the dental arch, seen from the front
        arch_shade = (0.6 + 0.4 * np.sqrt(arch)) * (1 - gaps)
        for (mid, half), shade, opacity in (
            ((0.465, 0.035), 1.0, front_teeth[0]),
            ((0.635, 0.033), 0.82, front_teeth[1]),
        ):
            cover = opacity * _soft(np.abs(beta - mid) - half, 0.012) * (arch > 0)
            rows.append((cover.astype(dtype), (TEETH * shade).astype(dtype), arch_shade))
    lip = np.broadcast_to((beta < upper_teeth[0]) | (beta > lower_teeth[1]), shape)
    wall, throat = MOUTH_WALL * wall_shade, (THROAT * throat_shade).astype(dtype)
    tongue_c, lip_c = (TONGUE * tongue_shade).astype(dtype), lip_rgb * 0.85
    if tongue_tip:  # the tip: a rounded blob at the teeth's gap, lit as it comes forward
        r = np.hypot(x / (0.006 + 0.004 * tongue_tip), (beta - 0.56) / (0.02 + 0.035 * tongue_tip))
        tip_w = tongue_tip * _soft(r - 1.0, 0.25)
        tip_c = (TONGUE * (1.0 + 0.12 * tongue_tip)).astype(dtype)
    out = np.empty((3,) + shape, dtype=dtype)  # channel-first: whole-plane arithmetic
    for c in range(3):
        col = out[c]
        col[...] = wall[c]
        col[...] = col * (1 - dark) + throat[c] * dark
        col[...] = col * (1 - tongue_w) + tongue_c[c] * tongue_w
        if tongue_tip:
            col[...] = col * (1 - tip_w) + tip_c[c] * tip_w
        for t, teeth, plane in rows:
            col[...] = col * (1 - t) + (teeth[c] * plane) * t
        if tongue_tip > 0.5:
            front = (2.0 * tongue_tip - 1.0) * tip_w
            col[...] = col * (1 - front) + tip_c[c] * front
        col[lip] = lip_c[c]
    return np.moveaxis(out, 0, -1)


def mouth_band_masks(tex: SkinTexels) -> tuple[np.ndarray, np.ndarray]:
    """``(corner, inside)`` bool masks of ``tex``: the band between the mouth corners, and the
    part of it that shows the interior.

    The interior spans the split columns; between the last split column and the corner vertex
    the skin triangles stretch across the band, so lip is painted there (the corner of the mouth).
    """
    cols = np.flatnonzero(mesh.split_columns())
    u_in = (cols[0] / sf.N_COLS, cols[-1] / sf.N_COLS)
    u_corner = ((cols[0] - 1) / sf.N_COLS, (cols[-1] + 1) / sf.N_COLS)
    in_band = tex.band >= 0
    corner = in_band & (tex.u >= u_corner[0]) & (tex.u <= u_corner[1])
    inside = in_band & (tex.u >= u_in[0]) & (tex.u <= u_in[1])
    return corner, inside


def _ears(img: np.ndarray, size: int, skin: np.ndarray) -> None:
    for u0, v0, u1, v1 in mesh.EAR_CHARTS.values():
        x0, y0, x1, y1 = (round(c * size) for c in (u0, v0, u1, v1))
        yy, xx = np.mgrid[y0:y1, x0:x1]
        fwd = (xx + 0.5 - x0) / (x1 - x0) * 2 - 1
        up = 1 - (yy + 0.5 - y0) / (y1 - y0) * 2
        rho = np.hypot(fwd, up)
        shade = 1.0 - 0.22 * np.exp(-0.5 * (rho / 0.4) ** 2) + 0.06 * (rho > 0.8)
        img[y0:y1, x0:x1] = skin * 0.97 * shade[..., None]


def paint_atlas(
    size: int, seed: int = 7, eye_closure: float = 0.0, palette: Palette = DEFAULT_PALETTE
) -> np.ndarray:
    """Paint the (size, size, 4) uint8 RGBA atlas. Deterministic for a given seed.

    Args:
        size: atlas width and height in pixels.
        seed: seed of the skin and hair noise.
        eye_closure: 0 paints open eyes (the static atlas), 1 closed lids (a blink texture).
        palette: the actor's colours (default: the default actor's).
    """
    rng = np.random.default_rng(seed)
    tex = skin_texels(size)
    rows = tex.phi.shape[0]
    P, x, y = tex.phi, tex.x, tex.y

    img = np.empty((size, size, 3))
    img[...] = palette.rgb("skin")
    skin = img[:rows]
    skin *= _skin_grain(P.shape, rng)[..., None]
    skin *= (1.0 - 0.08 * sf.smoothstep(0.72, 0.85, tex.t))[..., None]  # the neck a little shaded
    _face(skin, x, y, tex.front, eye_closure, palette)
    edge = y - sf.hairline(P) + 0.004 * _noise(P.shape, (8, 64), rng)
    strands = 1.0 + 0.18 * _noise(P.shape, (10, 220), rng) + 0.08 * _noise(P.shape, (40, 512), rng)
    _blend(skin, palette.rgb("hair") * strands[..., None], _soft(-edge, 0.004))
    # Inside the mouth band: interior between the mouth corners, skin beside it.
    corner, inside = mouth_band_masks(tex)
    skin[corner] = palette.rgb("lip") * 0.8
    skin[inside] = mouth_interior(tex.band, x, lip_rgb=palette.rgb("lip"))[inside]
    _ears(img, size, palette.rgb("skin"))
    shirt_rng = np.random.default_rng([seed, 0x5348])  # its own stream: the rest is unchanged
    torso.paint_torso(img, size, palette.rgb("shirt"),
                      lambda shape, cells: _noise(shape, cells, shirt_rng))
    out = np.empty((size, size, 4), dtype=np.uint8)
    out[..., :3] = np.clip(np.round(img), 0, 255).astype(np.uint8)
    out[..., 3] = 255
    return out
