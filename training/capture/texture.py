"""Texture extraction: the fitted head projected into every view, colour taken per texel.

Paper Sec. 3: the textures come from the captured images through the tracked mesh, and the view
each part comes from is chosen by a discrete optimisation solved on keyframes. Here:

1. **Texel map** (``texel_map``): every atlas texel inside a triangle gets that triangle and its
   barycentric coordinates, so its 3D point follows the posed mesh of any frame.
2. **Visibility** per view and frame (``_Seen`` and ``_zbuffer``): texel points (a 2-strided
   subset) and vertices are splatted into a depth buffer of 2x2-pixel cells; a point is seen
   where it is within ``DEPTH_TOL_M`` of the nearest depth of its cell and faces the camera.
3. **View selection on keyframes** (``TextureExtractor.keyframe``): per triangle and view a
   data cost from the viewing angle, the share of its texels seen, and its projected size
   (resolution), which is infinite where the triangle is not seen; a Potts cost ``SEAM_COST``
   per edge between triangles of different views. Solved by alpha-expansion
   (``labelling.py``). A triangle no view sees gets no label (-1). Frames between keyframes
   reuse the nearest keyframe's labels.
4. **Colour gains** (``TextureExtractor.keyframe``): cameras differ in exposure and white
   balance, and both drift, so on each keyframe every view gets a gain per channel, the median
   ratio of the reference view's colour to its own over the texels both see squarely
   (``GAIN_COS``). A single camera needs none.
5. **Blending** (``TextureExtractor.extract``): each view's label indicator is blurred in texture
   space (``SEAM_SIGMA`` texels), so seams cross-fade; it is multiplied by the texel's
   visibility in that frame, and where the chosen view cannot see a texel in this frame the
   texel falls back to every view that can, weighted by its viewing angle.
6. **De-shading**: the rasterizer multiplies the atlas by its fixed lighting
   (``avatar_runtime.render.raster``: ambient, key, fill and specular in camera space), so the
   observed colour is divided by that shading at the texel's normal in each view; the atlas is
   then what the rasterizer needs to reproduce the capture, and the neural renderer learns the
   rest (real light, hair, shadow).

The dataset stage (``dataset_stage.py``) builds on these: ``static_atlas`` averages
whole-atlas extractions on keyframes and fills the texels no view saw by pull-push
(``pull_push``); its per-frame crops are the dataset's dynamic mouth and eye textures, with
texels unseen in a frame taken from the static atlas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates
from scipy.sparse import csr_matrix

from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.render.head import HeadModel
from avatar_runtime.render.raster import AMBIENT, FILL, FILL_DIR, KEY, KEY_DIR, SPEC, SPEC_POWER
from training.capture.labelling import alpha_expansion, edges_of_faces

DEPTH_TOL_M = 0.004
"""A point is visible within this depth of its cell's nearest point (metres)."""
CELL_PX = 2
COS_MIN = 0.15
"""A view sees a triangle only this far from edge-on (cosine of the viewing angle)."""
MIN_SEEN = 0.5
"""A view may texture a triangle when at least this share of its texels is visible."""
SEAM_COST = 0.3
"""The Potts cost of an edge between triangles of different views (data costs are 0..1)."""
SEAM_SIGMA = 2.0
"""Blur of the label indicators in texels: the width of a seam's cross-fade."""
GAIN_COS, GAIN_MIN_TEXELS = 0.5, 200
"""A view's colour gain is measured on texels both it and the reference see at least this
squarely (cosine), and only where there are this many of them."""


@dataclass(frozen=True)
class Keyframe:
    """What a keyframe decides: ``labels`` (F,), the source view of each triangle (-1: none),
    and ``gains`` (V, 3), each view's colour gain to the reference view."""

    labels: np.ndarray
    gains: np.ndarray


@dataclass(frozen=True)
class TexelMap:
    """Atlas texels inside triangles: ``ys, xs`` (N,), their triangle ``tri`` (N,) and
    barycentric coordinates ``bary`` (N, 3); ``size`` is (width, height)."""

    size: tuple[int, int]
    ys: np.ndarray
    xs: np.ndarray
    tri: np.ndarray
    bary: np.ndarray

    def select(self, rect: tuple[int, int, int, int] | None = None,
               stride: int = 1) -> np.ndarray:  # fmt: skip
        """Indices of the texels in pixel rectangle ``(x, y, w, h)`` (all: None), every
        ``stride``-th row and column."""
        keep = (self.ys % stride == 0) & (self.xs % stride == 0)
        if rect is not None:
            x, y, w, h = rect
            keep &= (self.xs >= x) & (self.xs < x + w) & (self.ys >= y) & (self.ys < y + h)
        return np.flatnonzero(keep)


def texel_map(head: HeadModel) -> TexelMap:
    """Rasterize the head's UV layout (texel centres at integer pixels)."""
    w, h = head.atlas_size
    uv = head.uvs.astype(np.float64) * (w, h) - 0.5
    owner = np.full((h, w), -1, np.int64)
    bary = np.zeros((h, w, 3))
    for t, (a, b, c) in enumerate(head.faces.astype(np.int64)):
        pa, pb, pc = uv[a], uv[b], uv[c]
        x0, y0 = np.maximum(np.floor(np.minimum(np.minimum(pa, pb), pc)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(np.maximum(np.maximum(pa, pb), pc)).astype(int), (w - 1, h - 1))
        if x1 < x0 or y1 < y0:
            continue
        gy, gx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        d = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pc[0] - pa[0]) * (pb[1] - pa[1])
        if abs(d) < 1e-12:
            continue
        l1 = ((gx - pa[0]) * (pc[1] - pa[1]) - (pc[0] - pa[0]) * (gy - pa[1])) / d
        l2 = ((pb[0] - pa[0]) * (gy - pa[1]) - (gx - pa[0]) * (pb[1] - pa[1])) / d
        l0 = 1 - l1 - l2
        inside = (l0 >= -1e-6) & (l1 >= -1e-6) & (l2 >= -1e-6)
        owner[gy[inside], gx[inside]] = t
        bary[gy[inside], gx[inside]] = np.stack([l0, l1, l2], -1)[inside]
    ys, xs = np.nonzero(owner >= 0)
    return TexelMap((w, h), ys, xs, owner[ys, xs], bary[ys, xs].astype(np.float32))


def posed(head: HeadModel, b: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World vertices (V, 3) and unit normals (V, 3) of the head at weights ``b`` and pose (each
    vertex taking its ``follow`` share of the pose, as the rasterizer does)."""
    n = head.normals + np.einsum("k,kvd->vd", b, head.blendshape_normals)
    world, n = head.posed(head.deform(b), pose, n)
    return world, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


def distort(cam: PinholeCamera, dist: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of camera-space points (N, 3) through OpenCV's distortion model."""
    x, y = p_cam[:, 0] / p_cam[:, 2], p_cam[:, 1] / p_cam[:, 2]
    d = np.zeros(8)
    d[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd * cam.fx + cam.cx, yd * cam.fy + cam.cy], axis=1)


@dataclass(frozen=True)
class View:
    """One camera of one frame: its calibration, distortion and image (H, W, 3) uint8."""

    camera: PinholeCamera
    dist: np.ndarray
    image: np.ndarray


class _Seen:
    """Points of one frame as one view sees them: pixels, depth, camera-space position."""

    def __init__(self, view: View, world: np.ndarray) -> None:
        cam = view.camera
        self.p_cam = world @ cam.rotation.T + cam.translation
        self.z = self.p_cam[:, 2]
        self.px = distort(cam, view.dist, np.where(self.z[:, None] > 1e-6, self.p_cam, 1.0))
        self.shape = (cam.height, cam.width)

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        h, w = self.shape
        cx = np.floor((self.px[:, 0] + 0.5) / CELL_PX).astype(np.int64)
        cy = np.floor((self.px[:, 1] + 0.5) / CELL_PX).astype(np.int64)
        gw, gh = -(-w // CELL_PX), -(-h // CELL_PX)
        ok = (cx >= 0) & (cy >= 0) & (cx < gw) & (cy < gh) & (self.z > 1e-6)
        return np.where(ok, cy * gw + cx, -1), np.asarray(gw * gh)


def _zbuffer(seen: _Seen, front: np.ndarray) -> np.ndarray:
    """Nearest depth per cell over the front-facing points ``front`` (bool)."""
    cell, n = seen.cells()
    buf = np.full(int(n), np.inf)
    use = front & (cell >= 0)
    np.minimum.at(buf, cell[use], seen.z[use])
    return buf


def _visible(seen: _Seen, buf: np.ndarray, front: np.ndarray) -> np.ndarray:
    cell, _ = seen.cells()
    return front & (cell >= 0) & (seen.z <= buf[np.maximum(cell, 0)] + DEPTH_TOL_M)


def _shading(n_cam: np.ndarray, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rasterizer's lighting at camera-space normals and points: (gain, specular)."""
    to_eye = -p_cam / np.maximum(np.linalg.norm(p_cam, axis=1, keepdims=True), 1e-9)
    half = KEY_DIR[None] + to_eye
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-9)
    gain = AMBIENT + KEY * np.maximum(n_cam @ KEY_DIR, 0) + FILL * np.maximum(n_cam @ FILL_DIR, 0)
    return gain, SPEC * np.maximum((n_cam * half).sum(1), 0) ** SPEC_POWER


class TextureExtractor:
    """Texture extraction for one head (module docstring).

    Args:
        head: the fitted head (its UV layout, mesh and blendshapes).
        texels: its ``texel_map`` (made here when None).
    """

    def __init__(self, head: HeadModel, texels: TexelMap | None = None) -> None:
        self.head = head
        self.texels = texels or texel_map(head)
        self.edges = edges_of_faces(head.faces)
        self.depth_set = self.texels.select(stride=2)
        self._interp: dict[int, csr_matrix] = {}

    def _points(self, world: np.ndarray, normals: np.ndarray, idx: np.ndarray):
        """Positions and unit normals of texels ``idx``: a sparse (N, V) barycentric matrix
        (cached per texel set) times the vertices."""
        key = hash(idx.tobytes())
        m = self._interp.get(key)
        if m is None:
            t = self.texels
            f = self.head.faces[t.tri[idx]].astype(np.int64)
            rows = np.repeat(np.arange(len(idx)), 3)
            m = csr_matrix((t.bary[idx].reshape(-1).astype(np.float64), (rows, f.reshape(-1))),
                           shape=(len(idx), len(world)))  # fmt: skip
            self._interp[key] = m
        p, n = m @ world, m @ normals
        return p, n / np.maximum(np.sqrt(np.einsum("nd,nd->n", n, n)), 1e-9)[:, None]

    def observe(self, b: np.ndarray, pose: np.ndarray, views: list[View], idx: np.ndarray):
        """Per view: visibility (N,), cosine (N,) and de-shaded colour (N, 3) of texels
        ``idx``; and the frame's posed mesh."""
        world, normals = posed(self.head, b, pose)
        pd, nd = self._points(world, normals, self.depth_set)
        pd, nd = np.concatenate([pd, world]), np.concatenate([nd, normals])  # texels + vertices
        p, n = self._points(world, normals, idx)
        out = []
        for v in views:
            centre = -v.camera.rotation.T @ v.camera.translation
            sd, s = _Seen(v, pd), _Seen(v, p)
            front_d = np.einsum("nd,nd->n", nd, centre - pd) > 0
            buf = _zbuffer(sd, front_d)
            to_cam = centre - p
            cos = (n * to_cam).sum(1) / np.maximum(np.linalg.norm(to_cam, axis=1), 1e-9)
            vis = _visible(s, buf, cos > COS_MIN)
            img = v.image.astype(np.float32) / 255.0
            coords = [s.px[:, 1], s.px[:, 0]]
            obs = np.stack([map_coordinates(img[..., k], coords, order=1, mode="nearest")
                            for k in range(3)], axis=1)  # fmt: skip
            gain, spec = _shading(n @ v.camera.rotation.T, s.p_cam)
            albedo = np.clip((obs - spec[:, None]) / gain[:, None], 0.0, 1.0)
            out.append((vis, np.maximum(cos, 0.0), albedo))
        return out, world

    def keyframe(self, b: np.ndarray, pose: np.ndarray, views: list[View],
                 reference: int = 0) -> Keyframe:  # fmt: skip
        """The view labels and colour gains of one keyframe (module docstring)."""
        labels, per_view = self._select(b, pose, views)
        gains = np.ones((len(views), 3))
        ref_vis, ref_cos, ref_col = per_view[reference]
        for c, (vis, cos, col) in enumerate(per_view):
            both = vis & ref_vis & (cos > GAIN_COS) & (ref_cos > GAIN_COS)
            both &= (col.min(1) > 0.04) & (ref_col.min(1) > 0.04)
            if c != reference and both.sum() >= GAIN_MIN_TEXELS:
                gains[c] = np.median(ref_col[both] / col[both], axis=0)
        return Keyframe(labels, np.clip(gains, 0.5, 2.0))

    def _select(self, b: np.ndarray, pose: np.ndarray, views: list[View]):
        """(F,) source view of every triangle (-1: no view sees it), and the observations."""
        idx = self.depth_set  # every other texel's row and column is enough to count
        tri = self.texels.tri[idx]
        per_view, world = self.observe(b, pose, views, idx)
        n_tri = len(self.head.faces)
        count = np.bincount(tri, minlength=n_tri)
        cost = np.full((n_tri, len(views)), np.inf)
        quality = np.zeros((n_tri, len(views)))
        for c, (vis, cos, _) in enumerate(per_view):
            seen = np.bincount(tri, weights=vis, minlength=n_tri) / np.maximum(count, 1)
            ang = np.bincount(tri, weights=cos * vis, minlength=n_tri) / np.maximum(
                np.bincount(tri, weights=vis, minlength=n_tri), 1e-9)
            px = _Seen(views[c], world).px[self.head.faces.astype(np.int64)]  # (F, 3, 2)
            e1, e2 = px[:, 1] - px[:, 0], px[:, 2] - px[:, 0]
            area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            ok = (seen >= MIN_SEEN) & (ang > COS_MIN) & (count > 0)
            quality[:, c] = np.where(ok, ang * np.sqrt(area), 0.0)
        best = quality.max(axis=1)
        labelled = best > 0
        cost[labelled] = np.where(quality[labelled] > 0,
                                  1.0 - quality[labelled] / best[labelled, None], np.inf)
        keep = labelled[self.edges].all(axis=1)
        index = np.cumsum(labelled) - 1
        labels = np.full(n_tri, -1)
        if labelled.any():
            labels[labelled] = alpha_expansion(cost[labelled], index[self.edges[keep]], SEAM_COST)
        return labels, per_view

    def blend_weights(self, labels: np.ndarray, n_views: int, idx: np.ndarray) -> np.ndarray:
        """(V, N) blurred label indicators at texels ``idx``."""
        w, h = self.texels.size
        lab = labels[self.texels.tri]
        out = np.empty((n_views, len(idx)), np.float32)
        for c in range(n_views):
            img = np.zeros((h, w), np.float32)
            img[self.texels.ys, self.texels.xs] = lab == c
            out[c] = gaussian_filter(img, SEAM_SIGMA)[self.texels.ys[idx], self.texels.xs[idx]]
        return out

    def extract(self, b: np.ndarray, pose: np.ndarray, views: list[View], key: Keyframe,
                idx: np.ndarray, blend: np.ndarray | None = None):  # fmt: skip
        """Colour (N, 3) float in 0..1 and weight (N,) of texels ``idx`` in one frame, with the
        nearest ``Keyframe``, ``blend`` being its ``blend_weights`` at ``idx`` where already
        computed."""
        per_view, _ = self.observe(b, pose, views, idx)
        blend = self.blend_weights(key.labels, len(views), idx) if blend is None else blend
        vis = np.stack([v for v, _, _ in per_view]).astype(np.float32)  # (V, N)
        cos = np.stack([c for _, c, _ in per_view]).astype(np.float32)
        col = np.stack([a for _, _, a in per_view]) * key.gains[:, None]  # (V, N, 3)
        w = blend * vis
        fallback = w.sum(0) < 1e-3
        w[:, fallback] = (vis * cos**2)[:, fallback]
        total = w.sum(0)
        colour = (w[..., None] * col).sum(0) / np.maximum(total, 1e-9)[:, None]
        return np.clip(colour, 0.0, 1.0), total


def pull_push(image: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Fill the texels of ``image`` (H, W, C) where ``weight`` is 0 from their neighbours, by
    averaging down a pyramid and filling back up (pull-push)."""
    if image.shape[0] <= 1 or image.shape[1] <= 1 or weight.min() > 0:
        return image
    h, w = image.shape[:2]
    ph, pw = h + h % 2, w + w % 2
    img = np.zeros((ph, pw, image.shape[2]))
    wt = np.zeros((ph, pw))
    img[:h, :w], wt[:h, :w] = image * weight[..., None], weight
    ws = wt.reshape(ph // 2, 2, pw // 2, 2).sum((1, 3))
    cs = img.reshape(ph // 2, 2, pw // 2, 2, -1).sum((1, 3))
    coarse = pull_push(cs / np.maximum(ws, 1e-9)[..., None], np.minimum(ws, 1.0))
    up = np.repeat(np.repeat(coarse, 2, 0), 2, 1)[:h, :w]
    a = np.minimum(weight, 1.0)[..., None]
    return image * a + up * (1 - a)
