"""Builds the procedural head model: geometry, expression set, PCA-6 blendshapes, atlas.

The paper compresses its transferred FaceWarehouse shapes "into a set of six expression shapes
using PCA" (Sec. 5). We do the same with our expression set. The deltas are stacked *uncentred*
(E, 3V) so that b = 0 stays the neutral face (centring would move the neutral to the mean
expression); the 6 leading right-singular vectors, scaled by ``s_k / sqrt(E)``, are the blendshapes,
so the blendshape weights of the full expression set have unit RMS per component.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.render.head import N_BLENDSHAPES, HeadModel, UVRect, vertex_normals
from training.head import atlas as atlas_mod
from training.head import mesh, torso
from training.head import surface as sf
from training.head.expressions import EXPRESSION_NAMES, TEXTURE_ONLY, expression_deltas
from training.head.identity import DEFAULT_IDENTITY, Identity

ATLAS_SIZE = 1024
#: Rectangles are snapped outward to this many atlas pixels, so crops have tidy sizes.
SNAP_PX = 8


@dataclass(frozen=True)
class PCAReport:
    """How well 6 PCA shapes reproduce the full expression set.

    Attributes:
        energy: fraction of the squared Frobenius norm kept by 6 components.
        rel_error: ||D - D6||_F / ||D||_F over the whole set.
        max_vertex_error_mm: per expression, the largest vertex distance (mm) between the
            expression and its PCA-6 reconstruction.
    """

    energy: float
    rel_error: float
    max_vertex_error_mm: dict[str, float]


def pca_blendshapes(
    deltas: np.ndarray, names: tuple[str, ...] = EXPRESSION_NAMES
) -> tuple[np.ndarray, np.ndarray, PCAReport]:
    """Compress (E, V, 3) deltas (named by ``names``) to 6 blendshapes.

    Returns:
        ``(blendshapes (6, V, 3), expr_to_b (E, 6), report)``; ``expr_to_b`` is the
        least-squares projection, so ``w @ expr_to_b`` are the weights of expression mix ``w``.
    """
    e, v, _ = deltas.shape
    d = deltas.reshape(e, 3 * v)
    u, s, vt = np.linalg.svd(d, full_matrices=False)
    k = N_BLENDSHAPES
    basis = vt[:k] * (s[:k, None] / np.sqrt(e))  # (6, 3V)
    # Orthogonal rows: the projection of d onto basis k is (d . basis_k) / |basis_k|^2.
    expr_to_b = d @ basis.T / np.sum(basis**2, axis=1)
    recon = (expr_to_b @ basis).reshape(e, v, 3)
    err = np.linalg.norm(recon - deltas, axis=2).max(axis=1) * 1000.0
    report = PCAReport(
        energy=float(np.sum(s[:k] ** 2) / np.sum(s**2)),
        rel_error=float(np.linalg.norm(recon - deltas) / np.linalg.norm(deltas)),
        max_vertex_error_mm=dict(zip(names, map(float, err), strict=True)),
    )
    return basis.reshape(k, v, 3), expr_to_b, report


def _snap(u0: float, v0: float, u1: float, v1: float) -> UVRect:
    px = lambda a, f: float(f(a * ATLAS_SIZE / SNAP_PX) * SNAP_PX / ATLAS_SIZE)  # noqa: E731
    return UVRect(u0=px(u0, np.floor), v0=px(v0, np.floor), u1=px(u1, np.ceil), v1=px(v1, np.ceil))


def texture_rects() -> tuple[UVRect, UVRect]:
    """The mouth and eye regions of interest in UV space (paper Sec. 3: two rectangles)."""
    t_top, t_bot = mesh.t_of_y_front(np.array([sf.Y_SEAM + 0.022, sf.Y_SEAM - 0.024]))
    v_top, v_bot = mesh.v_of_t(t_top), mesh.v_of_t(t_bot)
    u_l, u_r = mesh.u_of_x_front(np.array([-0.040, 0.040]), sf.T_SEAM)
    mouth = _snap(u_l, v_top, u_r, v_bot)
    t_top, t_bot = mesh.t_of_y_front(np.array([sf.Y_EYES + 0.028, sf.Y_EYES - 0.016]))
    t_mid = float(mesh.t_of_y_front(np.array([sf.Y_EYES]))[0])
    u_l, u_r = mesh.u_of_x_front(np.array([-0.058, 0.058]), t_mid)
    eyes = _snap(u_l, mesh.v_of_t(t_top), u_r, mesh.v_of_t(t_bot))
    return mouth, eyes


def build_head(identity: Identity = DEFAULT_IDENTITY) -> tuple[HeadModel, np.ndarray, PCAReport]:
    """Build the head model and its (H, W, 4) uint8 atlas. Deterministic.

    Args:
        identity: the actor (``training.head.identity``); the default is the default actor.
            Expressions are built on the default face and carried over, so every actor has the
            same blendshapes.

    Returns:
        ``(head, atlas, pca_report)``.
    """
    g = mesh.build_geometry()
    normals = vertex_normals(g.vertices, g.faces, g.weld)
    deltas = expression_deltas(g, normals)
    body = g.part == mesh.PART_NAMES.index("torso")
    deltas[:, body] = 0.0  # no expression moves the shirt
    follow = torso.follow_weights(g.vertices, body)  # on the default proportions: every actor's
    # The PCA sees the expressions that move geometry; the mouth texture draws the others.
    geo = ~np.isin(EXPRESSION_NAMES, TEXTURE_ONLY)
    basis, geo_to_b, report = pca_blendshapes(deltas[geo], tuple(np.array(EXPRESSION_NAMES)[geo]))
    expr_to_b = np.zeros((len(EXPRESSION_NAMES), N_BLENDSHAPES))
    expr_to_b[geo] = geo_to_b
    if not identity.is_default:
        g.vertices = identity.deform(g.vertices)
        normals = vertex_normals(g.vertices, g.faces, g.weld)
    # First-order normal change per unit weight, from a finite step of each blendshape.
    step = 0.25
    dn = np.stack(
        [
            (vertex_normals(g.vertices + step * basis[k], g.faces, g.weld) - normals) / step
            for k in range(N_BLENDSHAPES)
        ]
    )
    mouth_rect, eyes_rect = texture_rects()
    head = HeadModel(
        vertices=g.vertices.astype(np.float32),
        normals=normals,
        uvs=g.uvs.astype(np.float32),
        faces=g.faces.astype(np.uint32),
        blendshapes=basis.astype(np.float32),
        blendshape_normals=dn.astype(np.float32),
        part=g.part.astype(np.uint8),
        part_names=mesh.PART_NAMES,
        expression_names=EXPRESSION_NAMES,
        expressions=deltas.astype(np.float32),
        expr_to_b=expr_to_b.astype(np.float32),
        mouth_rect=mouth_rect,
        eyes_rect=eyes_rect,
        atlas_size=(ATLAS_SIZE, ATLAS_SIZE),
        follow=follow,
    )
    atlas = atlas_mod.paint_atlas(ATLAS_SIZE, palette=identity.palette)
    return head, atlas, report


def default_camera(size: int = 512) -> PinholeCamera:
    """The serving camera: frontal, at eye level, 0.62 m away, framing the head and neck."""
    return PinholeCamera.look_at(
        np.array([0.0, -0.012, 0.62]), np.array([0.0, -0.02, 0.0]), size=size, fov_y_deg=32.0
    )


def write_head(out_dir: str | Path, identity: Identity = DEFAULT_IDENTITY
               ) -> tuple[Path, Path, PCAReport]:  # fmt: skip
    """Write ``head/mesh.npz`` and ``textures/atlas.png`` under ``out_dir`` (bundle layout)."""
    from PIL import Image

    out = Path(out_dir)
    (out / "head").mkdir(parents=True, exist_ok=True)
    (out / "textures").mkdir(parents=True, exist_ok=True)
    head, atlas, report = build_head(identity)
    mesh_path, atlas_path = out / "head" / "mesh.npz", out / "textures" / "atlas.png"
    head.save_npz(mesh_path)
    Image.fromarray(atlas, "RGBA").save(atlas_path, optimize=True)
    return mesh_path, atlas_path, report
