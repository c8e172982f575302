"""Triangulates the procedural head: skin grid with a split mouth, inner lips, mouth cavity, ears,
and the shirted shoulders (``torso``).

UV layout of the 1024x1024 atlas (v from the top):

* ``v < HEAD_V``: the skin chart; u is the (warped) azimuth, front at u = 0.5, v follows t from the
  crown down. At the mouth line the chart opens a band of height ``MOUTH_GAP``: upper-lip seam
  vertices sit at its top, lower-lip seam vertices at its bottom, and the inner lips and the mouth
  cavity are mapped inside it. So the mouth rectangle holds lips, teeth, tongue and throat, and the
  dynamic mouth texture can draw what the opening shows.
* Below ``HEAD_V``: one small chart per ear, and the shirt's strip (``torso.CHART``).

The mouth is closed at b = 0: upper and lower seam copies coincide; "jaw_open" moves the lower ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from training.head import surface as sf
from training.head import torso

HEAD_V = 0.875
MOUTH_GAP = 0.05
V_SEAM_TOP = sf.T_SEAM * (HEAD_V - MOUTH_GAP)
V_SEAM_BOTTOM = V_SEAM_TOP + MOUTH_GAP
EAR_CHARTS = {+1: (0.005, 0.885, 0.115, 0.995), -1: (0.125, 0.885, 0.235, 0.995)}

PART_NAMES = ("cranium", "face", "nose", "lips", "eyes", "ears", "neck", "mouth_cavity", "torso")
CAVITY_CENTER = np.array([0.0, -0.055, 0.066])
CAVITY_RADII = np.array([0.028, 0.021, 0.030])


@dataclass
class HeadGeometry:
    """The triangulated head before expressions, with what the expressions need to know.

    Attributes:
        vertices: (V, 3) float64 neutral positions.
        uvs: (V, 2) float64.
        faces: (F, 3) int64.
        weld: (V,) group ids of vertices that are one point (UV seams), for smooth normals.
        part: (V,) index into PART_NAMES.
        lower: (V,) bool, vertices that move with the jaw side of the mouth (below the seam).
        phi: (V,) azimuth of skin vertices (0 elsewhere), for frontness weights.
    """

    vertices: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    weld: np.ndarray
    part: np.ndarray
    lower: np.ndarray
    phi: np.ndarray


def v_of_t(t: np.ndarray) -> np.ndarray:
    """Atlas v of skin parameter t (off the seam)."""
    t = np.asarray(t, dtype=np.float64)
    return t * (HEAD_V - MOUTH_GAP) + MOUTH_GAP * (t > sf.T_SEAM)


def t_of_v(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``v_of_t`` on the skin chart: ``(t, band)``; band in [0, 1] inside the mouth gap
    (0 at its top), -1 outside it."""
    v = np.asarray(v, dtype=np.float64)
    above = v <= V_SEAM_TOP
    below = v >= V_SEAM_BOTTOM
    t = np.where(above, v / (HEAD_V - MOUTH_GAP), (v - MOUTH_GAP) / (HEAD_V - MOUTH_GAP))
    t = np.where(above | below, t, sf.T_SEAM)
    band = np.where(above | below, -1.0, (v - V_SEAM_TOP) / MOUTH_GAP)
    return t, band


def u_of_x_front(x: np.ndarray, t: float) -> np.ndarray:
    """Atlas u of the front skin point with lateral position x at row parameter t."""
    u = np.linspace(0.25, 0.75, 4001)
    xs = sf.base_point(sf.azimuth(u), np.full_like(u, t))[:, 0]
    return np.interp(x, xs, u)


def t_of_y_front(y: np.ndarray) -> np.ndarray:
    """Row parameter t of the front midline point at height y (face region)."""
    t = np.linspace(0.30, 0.80, 4001)
    ys = sf.profile(t)[0]
    return np.interp(-np.asarray(y), -ys, t)


class _Builder:
    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.uv: list[np.ndarray] = []
        self.part: list[np.ndarray] = []
        self.lower: list[np.ndarray] = []
        self.phi: list[np.ndarray] = []
        self.weld: list[np.ndarray] = []
        self.faces: list[np.ndarray] = []
        self.n = 0
        self.next_weld = 0

    def add(self, v, uv, part, lower, phi=None, weld=None) -> np.ndarray:
        k = len(v)
        self.v.append(np.asarray(v, dtype=np.float64).reshape(k, 3))
        self.uv.append(np.asarray(uv, dtype=np.float64).reshape(k, 2))
        self.part.append(np.broadcast_to(np.asarray(part), (k,)).astype(np.int64))
        self.lower.append(np.broadcast_to(np.asarray(lower), (k,)).astype(bool))
        self.phi.append(np.zeros(k) if phi is None else np.asarray(phi, dtype=np.float64))
        if weld is None:
            weld = self.next_weld + np.arange(k)
        self.weld.append(weld)
        self.next_weld = max(self.next_weld, int(np.max(weld)) + 1)
        idx = self.n + np.arange(k)
        self.n += k
        return idx

    def tri(self, faces: np.ndarray) -> None:
        self.faces.append(np.asarray(faces, dtype=np.int64).reshape(-1, 3))

    def geometry(self) -> HeadGeometry:
        return HeadGeometry(
            np.concatenate(self.v),
            np.concatenate(self.uv),
            np.concatenate(self.faces),
            np.concatenate(self.weld),
            np.concatenate(self.part),
            np.concatenate(self.lower),
            np.concatenate(self.phi),
        )


def _quads(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two triangles per quad between index rows a (above) and b (below), CCW seen from outside
    when a's index order runs toward +x on the front."""
    A, D, B, C = a[:-1], a[1:], b[:-1], b[1:]
    return np.concatenate([np.stack([A, B, C], 1), np.stack([A, C, D], 1)])


def _orient(pos: np.ndarray, f: np.ndarray, centre: np.ndarray, outward: bool) -> np.ndarray:
    """Flip triangles so their normals point away from (or toward) ``centre``."""
    normal = np.cross(pos[f[:, 1]] - pos[f[:, 0]], pos[f[:, 2]] - pos[f[:, 0]])
    away = np.sum(normal * (pos[f].mean(1) - centre), 1) > 0
    flip = ~away if outward else away
    f = f.copy()
    f[flip] = f[flip][:, ::-1]
    return f


def _skin_part(p: np.ndarray, phi: np.ndarray, t: np.ndarray) -> np.ndarray:
    x, y = p[..., 0], p[..., 1]
    front = sf.frontness(phi) > 0.3
    part = np.full(x.shape, PART_NAMES.index("face"))
    part[(y > sf.hairline(phi)) | (np.cos(phi) < -0.2)] = PART_NAMES.index("cranium")
    part[front & (sf.nose_relief(x, y) > 0.002)] = PART_NAMES.index("nose")
    lips = (np.abs(x) < 0.028) & (np.abs(y - sf.Y_SEAM) < 0.0125)
    part[front & lips] = PART_NAMES.index("lips")
    eyes = ((np.abs(x) - sf.EYE_X) / 0.016) ** 2 + ((y - sf.Y_EYES) / 0.0095) ** 2 < 1
    part[front & eyes] = PART_NAMES.index("eyes")
    part[t > 0.79] = PART_NAMES.index("neck")
    return part


def split_columns() -> np.ndarray:
    """(N_COLS + 1,) bool: the grid columns whose mouth-line vertex is split into two lips."""
    phi = sf.azimuth(np.arange(sf.N_COLS + 1) / sf.N_COLS)
    seam_x = sf.surface_point(phi, np.full_like(phi, sf.T_SEAM))[:, 0]
    return (np.abs(seam_x) < sf.MOUTH_HALF_WIDTH) & (np.cos(phi) > 0)


def _skin(bld: _Builder) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The skin grid; returns (upper seam indices, lower seam indices, their columns)."""
    u = np.arange(sf.N_COLS + 1) / sf.N_COLS
    t = sf.ROW_T
    phi = sf.azimuth(u)
    P, T = np.meshgrid(phi, t)
    pts = sf.surface_point(P, T)
    U, _ = np.meshgrid(u, t)
    V = np.broadcast_to(v_of_t(t)[:, None], U.shape).copy()
    pts[0] = pts[0, 0]  # the crown is one point (one copy per column for the UVs)
    split = split_columns()
    V[sf.SEAM_ROW] = np.where(split, V_SEAM_TOP, V_SEAM_TOP + MOUTH_GAP / 2)
    weld = np.arange(sf.N_ROWS + 1)[:, None] * sf.N_COLS + np.arange(sf.N_COLS + 1) % sf.N_COLS
    weld[0] = 0
    lower = np.broadcast_to((np.arange(sf.N_ROWS + 1) > sf.SEAM_ROW)[:, None], U.shape)
    grid = bld.add(
        pts.reshape(-1, 3),
        np.stack([U, V], -1),
        _skin_part(pts, P, T).ravel(),
        lower.ravel(),
        P.ravel(),
        weld.ravel(),
    ).reshape(sf.N_ROWS + 1, sf.N_COLS + 1)
    cols = np.flatnonzero(split)
    low = bld.add(
        pts[sf.SEAM_ROW, cols],
        np.stack([u[cols], np.full(len(cols), V_SEAM_BOTTOM)], -1),
        PART_NAMES.index("lips"),
        True,
        phi[cols],
    )
    below_seam = grid[sf.SEAM_ROW].copy()
    below_seam[cols] = low
    bld.tri(np.stack([grid[0, :-1], grid[1, :-1], grid[1, 1:]], 1))  # crown fan
    for i in range(1, sf.N_ROWS):
        top = below_seam if i == sf.SEAM_ROW else grid[i]
        bld.tri(_quads(top, grid[i + 1]))
    return grid[sf.SEAM_ROW, cols], low, cols


def _inner_lips(
    bld: _Builder, upper: np.ndarray, lower: np.ndarray, cols: np.ndarray, corners: tuple[int, int]
) -> None:
    """Strips that roll each lip inward from its seam edge, so an open mouth has lip thickness."""
    verts = np.concatenate(bld.v)
    uvs = np.concatenate(bld.uv)
    for seam, sign, is_lower in ((upper, +1.0, False), (lower, -1.0, True)):
        p0 = verts[seam]
        prof = np.sqrt(np.clip(1 - (p0[:, 0] / sf.MOUTH_HALF_WIDTH) ** 2, 0.05, 1.0))
        rows = [seam]
        for depth, lift, band in ((0.004, 0.0020, 0.18), (0.008, 0.0075, 0.32)):  # lip, teeth
            p = p0 + np.stack([0 * prof, sign * lift * prof, -depth * prof], 1)
            v = uvs[seam, 1] + sign * band * MOUTH_GAP
            rows.append(
                bld.add(p, np.stack([uvs[seam, 0], v], 1), PART_NAMES.index("lips"), is_lower)
            )
        for a, b in zip(rows[:-1], rows[1:], strict=True):
            bld.tri(_quads(a, b)[:, ::-1] if is_lower else _quads(a, b))
        left, right = corners
        for k in range(len(rows) - 1):  # fans that close the strip at the mouth corners
            f = np.array(
                [[left, rows[k][0], rows[k + 1][0]], [right, rows[k + 1][-1], rows[k][-1]]]
            )
            bld.tri(f if is_lower else f[:, ::-1])


def _cavity(bld: _Builder, u_range: tuple[float, float]) -> None:
    """The back half of an ellipsoid behind the lips, seen from inside; its UVs fill the middle
    of the mouth band (throat, tongue, teeth are painted there)."""
    n_th, n_ps = 8, 28
    th = np.linspace(0, np.pi / 2, n_th + 1)
    ps = np.linspace(0, 2 * np.pi, n_ps + 1)
    TH, PS = np.meshgrid(th, ps, indexing="ij")
    unit = np.stack([np.sin(TH) * np.cos(PS), np.sin(TH) * np.sin(PS), -np.cos(TH)], -1)
    pts = CAVITY_CENTER + CAVITY_RADII * unit
    u0, u1 = u_range
    uv = np.stack(
        [
            (u0 + u1) / 2 + unit[..., 0] * (u1 - u0) / 2,
            V_SEAM_TOP + MOUTH_GAP * (0.5 - 0.16 * unit[..., 1]),
        ],
        -1,
    )
    idx = bld.add(
        pts.reshape(-1, 3),
        uv.reshape(-1, 2),
        PART_NAMES.index("mouth_cavity"),
        (unit[..., 1] < 0).ravel(),
    ).reshape(n_th + 1, n_ps + 1)
    f = [np.stack([idx[0, :-1], idx[1, 1:], idx[1, :-1]], 1)]
    f += [_quads(idx[i], idx[i + 1]) for i in range(1, n_th)]
    bld.tri(_orient(np.concatenate(bld.v), np.concatenate(f), CAVITY_CENTER, outward=False))


def _ear(bld: _Builder, side: int) -> None:
    """A flattened, cupped ellipsoid on each side of the head (side +1 = actor's left, +x)."""
    n_th, n_ps = 8, 24
    th = np.linspace(0, np.pi, n_th + 1)
    ps = np.linspace(0, 2 * np.pi, n_ps + 1)
    TH, PS = np.meshgrid(th, ps, indexing="ij")
    fwd, up, out = np.sin(TH) * np.cos(PS), np.sin(TH) * np.sin(PS), np.cos(TH)
    rho = np.sqrt(fwd**2 + up**2)
    w = 0.0045 * out + 0.020 * np.clip(-fwd, 0, None) * (out > 0)  # stands off toward the back
    w -= 0.0028 * np.exp(-0.5 * (rho / 0.45) ** 2) * (out > 0)  # the bowl (concha)
    local = np.stack([0.016 * fwd, 0.030 * up, w], -1)
    yaw, tilt = np.radians(25.0), np.radians(12.0)
    # local (fwd, up, out) -> head (x, y, z): out points sideways, fwd toward the face.
    rot = np.array(
        [
            [side * np.sin(yaw), 0.0, np.cos(yaw)],
            [0.0, 1.0, 0.0],
            [side * np.cos(yaw), 0.0, -np.sin(yaw)],
        ]
    ).T
    ct, st = np.cos(tilt), np.sin(tilt)
    tilt_m = np.array([[ct, st, 0], [-st, ct, 0], [0, 0, 1.0]])  # top of the ear leans back
    pts = (local @ tilt_m.T) @ rot.T + np.array([side * 0.071, 0.004, -0.006])
    u0, v0, u1, v1 = EAR_CHARTS[side]
    uv = np.stack([u0 + (u1 - u0) * (0.5 + 0.5 * fwd), v0 + (v1 - v0) * (0.5 - 0.5 * up)], -1)
    idx = bld.add(pts.reshape(-1, 3), uv.reshape(-1, 2), PART_NAMES.index("ears"), False)
    idx = idx.reshape(n_th + 1, n_ps + 1)
    f = np.concatenate([_quads(idx[i], idx[i + 1]) for i in range(n_th)])
    pos = np.concatenate(bld.v)
    keep = np.linalg.norm(
        np.cross(pos[f[:, 1]] - pos[f[:, 0]], pos[f[:, 2]] - pos[f[:, 0]]), axis=1
    )
    f = f[keep > 1e-12]  # the two poles: one triangle of each pole quad is degenerate
    bld.tri(_orient(pos, f, pts.reshape(-1, 3).mean(0), outward=True))


def _torso(bld: _Builder) -> None:
    """The shirt (``training.head.torso``), after every head vertex so their indices stay."""
    pts, uv, faces = torso.torso_grid()
    local = np.arange(pts.shape[0] * pts.shape[1]).reshape(pts.shape[:2])
    local[:, -1] = local[:, 0]  # the seam column at the back is one point with the first
    idx = bld.add(pts.reshape(-1, 3), uv.reshape(-1, 2), PART_NAMES.index("torso"), False,
                  weld=bld.next_weld + local.ravel())
    pos = np.concatenate(bld.v)
    bld.tri(_orient(pos, idx[faces], np.array([0.0, -0.26, 0.0]), outward=True))


def build_geometry() -> HeadGeometry:
    """Build the neutral head: skin, inner lips, mouth cavity, both ears and the shirt."""
    bld = _Builder()
    upper, lower, cols = _skin(bld)
    row = np.arange(sf.N_COLS + 1)
    corners = (
        sf.SEAM_ROW * (sf.N_COLS + 1) + row[cols[0] - 1],
        sf.SEAM_ROW * (sf.N_COLS + 1) + row[cols[-1] + 1],
    )
    _inner_lips(bld, upper, lower, cols, corners)
    uvs = np.concatenate(bld.uv)
    _cavity(bld, (uvs[corners[0], 0], uvs[corners[1], 0]))
    _ear(bld, +1)
    _ear(bld, -1)
    _torso(bld)
    return bld.geometry()
