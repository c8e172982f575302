"""The analytic Jacobian of the take fit's residuals (``fit.TakeProblem``).

``least_squares`` estimated it by finite differences over the sparsity pattern: one residual
evaluation per group of columns, 24 + Q of them per Jacobian, which was most of the fit's time
(about 43 s of the tiny build's 45 s fit on the AMD EPYC). Here it is exact, by the chain rule:

* a reprojection row of camera c, frame t, landmark p: ``d uv / d cam`` of the pinhole
  projection, times the camera rotation ``R_c``, times ``d world / d unknown``: the identity for
  t_t, ``R(r_t) B_kp`` for b_tk, ``R(r_t) S_qp`` for s_q, and for the rotation vector
  ``-R(r) [X]_x M(r)`` with ``M = (r r^T + (R^T - I) [r]_x) / |r|^2`` (Gallego and Yezzi,
  "A compact formula for the derivative of a 3-D rotation in exponential coordinates", 2015;
  ``M = I`` at r = 0), all scaled by the row's unit and zero where the landmark is unseen;
* the prior rows: ``1 / prior_b`` on b and 1 on s;
* the smoothness rows: ``-1 / unit`` and ``+1 / unit`` on the unknown in frames t and t + 1.

``tests/training/test_capture_fit.py`` checks it against central differences.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import csr_matrix

if TYPE_CHECKING:
    from training.capture.fit import TakeProblem


GROUPS = (slice(0, 3), slice(3, 6), slice(6, 12))
"""The smoothness rows' groups of per-frame unknowns, in ``residuals``' order: rotation,
translation, b."""


def cross_matrices(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) ``[v]_x``, the matrix of ``w -> v x w``, of vectors (..., 3)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def rotation_derivative(r: np.ndarray, rmat: np.ndarray) -> np.ndarray:
    """(T, 3, 3) ``M(r)`` of the module docstring, for rotation vectors r (T, 3) and their
    matrices (T, 3, 3): ``d (R(r) X) / d r = -R(r) [X]_x M(r)``."""
    theta2 = np.einsum("ti,ti->t", r, r)
    small = theta2 < 1e-16
    outer = np.einsum("ti,tj->tij", r, r)
    m = outer + (np.swapaxes(rmat, 1, 2) - np.eye(3)) @ cross_matrices(r)
    m = m / np.where(small, 1.0, theta2)[:, None, None]
    m[small] = np.eye(3)
    return m


def take_jacobian(pb: TakeProblem, x: np.ndarray) -> csr_matrix:
    """The sparse Jacobian of ``pb.residuals`` at ``x`` (module docstring)."""
    pose, _, _, rmat, local, cam = pb.posed(x)
    n_cams, n_frames, n_points = pb.seen.shape
    z = np.maximum(cam[..., 2], 1e-6)
    # d uv / d cam (C, T, P, 2, 3), each row scaled by its unit and masked where unseen
    proj = np.zeros((n_cams, n_frames, n_points, 2, 3))
    fx, fy = pb.focal[:, 0, None, None], pb.focal[:, 1, None, None]
    proj[..., 0, 0], proj[..., 0, 2] = fx / z, -fx * cam[..., 0] / z**2
    proj[..., 1, 1], proj[..., 1, 2] = fy / z, -fy * cam[..., 1] / z**2
    proj *= np.where(pb.seen, 1.0, 0.0)[..., None, None] * pb.unit[..., None]
    d_world = proj @ pb.rot[:, None, None]  # d uv / d world
    d_local = d_world @ rmat[None, :, None]  # d uv / d X (head coordinates)
    turn = -(cross_matrices(local) @ rotation_derivative(pose[:, :3], rmat)[:, None])
    blocks = [d_local @ turn[None], d_world, d_local @ np.moveaxis(pb.blend, 0, -1)]
    if len(pb.basis):
        blocks.append(d_local @ np.moveaxis(pb.basis, 0, -1))
    reproj = np.concatenate(blocks, axis=-1).reshape(-1)
    inv = 1.0 / pb.smooth_scales()
    scale = np.concatenate([np.tile(inv[g], n_frames - 1) for g in GROUPS])
    values = np.concatenate([reproj, np.full(n_frames * 6, 1.0 / pb.config.prior_b),
                             np.ones(len(pb.basis)), np.stack([-scale, scale], 1).reshape(-1)])
    indices, indptr = _structure(pb)
    return csr_matrix((values, indices, indptr), shape=(len(indptr) - 1, pb.n_x))


def _structure(pb: TakeProblem) -> tuple[np.ndarray, np.ndarray]:
    """CSR column indices and row pointers of the Jacobian, in ``residuals``' row order with
    each row's columns ascending: what ``take_jacobian`` fills (cached on the problem)."""
    key = (pb.seen.shape, len(pb.basis))
    if pb.jacobian_structure is not None and pb.jacobian_structure[0] == key:
        return pb.jacobian_structure[1]
    n_cams, n_frames, n_points = pb.seen.shape
    q, per = len(pb.basis), pb.PER
    frame_of_row = np.tile(np.repeat(np.arange(n_frames), n_points * 2), n_cams)
    reproj = np.concatenate([frame_of_row[:, None] * per + np.arange(per)[None],
                             np.broadcast_to(n_frames * per + np.arange(q),
                                             (len(frame_of_row), q))], axis=1)  # fmt: skip
    b_cols = (np.arange(n_frames)[:, None] * per + 6 + np.arange(6)[None]).reshape(-1)
    t = np.arange(n_frames - 1)[:, None]
    smooth = np.concatenate([(t * per + np.arange(per)[g][None]).reshape(-1) for g in GROUPS])
    indices = np.concatenate([reproj.reshape(-1), b_cols, n_frames * per + np.arange(q),
                              np.stack([smooth, smooth + per], 1).reshape(-1)])
    counts = np.concatenate([np.full(len(frame_of_row), per + q), np.ones(n_frames * 6 + q),
                             np.full(smooth.size, 2)]).astype(np.int64)  # fmt: skip
    indptr = np.concatenate([[0], np.cumsum(counts)])
    pb.jacobian_structure = (key, (indices, indptr))
    return indices, indptr


def sparsity(pb: TakeProblem) -> csr_matrix:
    """Which unknowns each residual depends on (ones where the Jacobian may be nonzero): the
    pattern ``least_squares`` colours for its finite-difference Jacobian (``FitConfig.jacobian``
    other than ``analytic``)."""
    indices, indptr = _structure(pb)
    return csr_matrix((np.ones(len(indices), np.int8), indices, indptr),
                      shape=(len(indptr) - 1, pb.n_x))
