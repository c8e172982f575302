"""Fits the head model to a take's landmarks: the actor's shape once, then per frame pose and b.

The model of a landmark ``j`` seen by camera ``c`` in frame ``f``::

    X_j = V_j + sum_q s_q S_qj + sum_k b_fk B_kj        head coordinates (metres)
    u_cfj = project_c(R(r_f) X_j + t_f)                   pixels (undistorted)

``V`` are the template's neutral vertices (the default actor's), ``S`` the identity basis (the
derivative of ``Identity.deform`` at the default face, one column per proportion, scaled so one
unit is the identity range's half width), ``B`` the 6 PCA blendshapes and ``(r_f, t_f)`` the pose
T. The unknowns are ``s`` (shared by every frame) and per frame ``(r_f, t_f, b_f)``, solved
together by ``scipy.optimize.least_squares`` (trust-region reflective, a sparse Jacobian) on:

* the reprojection error in pixels of a 256-pixel-wide image (``REFERENCE_WIDTH``: so the
  weights below mean the same at any resolution), under a Huber loss of ``huber_px`` (a wrong
  detection costs linearly, not quadratically);
* a Gaussian prior on b (sd ``prior_b``) and on s (sd 1), and ``|s| <= SHAPE_BOUND``;
* temporal smoothness: the frame-to-frame change of pose and b, in units of ``smooth_*``.

Missing landmarks (NaN, or a frame with no face) drop out of the first term; a frame with none
at all is held by the smoothness term between its neighbours, so the result is never NaN.
Distortion is removed from the observed points first (``undistort_points``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.render.head import HeadModel
from training.capture.fit_jacobian import GROUPS, sparsity, take_jacobian

#: Reprojection errors are measured in pixels of an image this wide.
REFERENCE_WIDTH = 256.0
#: |s| at most: the synthetic actors are drawn within 1 (a real face may lie a little beyond).
SHAPE_BOUND = 2.0
#: The proportions the fit estimates (``Identity`` fields; hair volume is not seen by landmarks).
SHAPE_PARAMS = ("scale_x", "scale_y", "scale_z", "jaw", "cheeks", "nose", "brow", "lips",
                "mouth_width", "chin")  # fmt: skip


@dataclass(frozen=True)
class FitConfig:
    huber_px: float = 1.5
    """Where the loss turns from quadratic to linear (pixels at ``REFERENCE_WIDTH``)."""
    prior_b: float = 2.0
    """Prior sd of each b (b has unit RMS over the expression set)."""
    smooth_rot_deg: float = 3.0
    """Frame-to-frame rotation change that costs as much as one pixel."""
    smooth_t_mm: float = 5.0
    smooth_b: float = 0.5
    fit_shape: bool = True
    robust_nfev: int = 30
    """Evaluations of the robust (Huber) pass."""
    outlier_px: float = 6.0
    """After it, a landmark this far off (pixels at ``REFERENCE_WIDTH``) is dropped."""
    max_nfev: int = 100
    x_scale: str | float = "jac"
    lsmr_tol: float = 1e-10
    """LSMR tolerance of each trust-region step: a looser one (its default, 1e-6) stalled the
    solver far from the optimum, 200 evaluations without converging."""
    jacobian: str = "analytic"
    """``analytic`` (``fit_jacobian``), or a finite-difference scheme of ``least_squares``
    (``2-point``: what the fit used before, kept as the measured baseline)."""


@dataclass(frozen=True)
class FitResult:
    pose: np.ndarray
    """(T, 6) float64 pose T per frame."""
    b: np.ndarray
    """(T, 6) float64 blendshape weights."""
    shape: np.ndarray
    """(len(SHAPE_PARAMS),) identity coefficients (units of ``shape_basis``)."""
    rms_px: np.ndarray
    """(T,) RMS reprojection error of each frame's landmarks (NaN where none were seen)."""
    cost: float
    nfev: int


def identity_of(shape: np.ndarray):
    """The ``Identity`` whose proportions are the fitted ``shape`` (units of ``shape_basis``:
    half the range the synthetic actors are drawn from); colours and hair stay the default's."""
    from dataclasses import replace

    from training.head.identity import DEFAULT_IDENTITY, SCALE_RANGES, SHAPE_RANGES

    ranges = SHAPE_RANGES | dict(zip(("scale_x", "scale_y", "scale_z"), SCALE_RANGES,
                                     strict=True))  # fmt: skip
    scale, fields = [1.0, 1.0, 1.0], {}
    for value, name in zip(np.asarray(shape, np.float64), SHAPE_PARAMS, strict=True):
        lo, hi = ranges[name]
        step = float(value) * (hi - lo) / 2
        if name.startswith("scale_"):
            scale["xyz".index(name[-1])] += step
        else:
            fields[name] = step
    return replace(DEFAULT_IDENTITY, scale=tuple(scale), **fields)


def shape_basis(template: HeadModel, vertices: np.ndarray) -> np.ndarray:
    """(Q, P, 3) identity basis at ``vertices`` (indices into the template): the change of
    ``Identity.deform`` per unit of each of ``SHAPE_PARAMS``."""
    base = template.vertices[vertices].astype(np.float64)
    out = np.empty((len(SHAPE_PARAMS), len(vertices), 3))
    for q in range(len(SHAPE_PARAMS)):
        unit = np.zeros(len(SHAPE_PARAMS))
        unit[q] = 1.0
        out[q] = identity_of(unit).deform(base) - base
    return out


def undistort_points(points: np.ndarray, K: np.ndarray, dist: np.ndarray,
                     iterations: int = 8) -> np.ndarray:  # fmt: skip
    """Pixels ``(..., 2)`` with OpenCV's lens distortion removed (fixed-point iteration)."""
    dist = np.asarray(dist, dtype=np.float64)
    if not dist.any():
        return np.asarray(points, dtype=np.float64)
    d = np.zeros(8)
    d[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    fx, fy, cx, cy = K[0][0], K[1][1], K[0][2], K[1][2]
    xd = (points[..., 0] - cx) / fx
    yd = (points[..., 1] - cy) / fy
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return np.stack([x * fx + cx, y * fy + cy], axis=-1)


def _rodrigues(r: np.ndarray) -> np.ndarray:
    """(T, 3) rotation vectors -> (T, 3, 3) matrices."""
    theta = np.linalg.norm(r, axis=1)[:, None, None]
    k = r / np.maximum(theta[:, :, 0], 1e-12)
    kx = np.zeros((len(r), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    small = theta < 1e-9
    s, c = np.where(small, theta, np.sin(theta)), np.where(small, 1.0, 1 - np.cos(theta))
    return np.eye(3)[None] + s * kx + c * (kx @ kx)


@dataclass
class TakeProblem:
    """The least-squares problem of one take (module docstring): the unknowns ``x`` are per
    frame ``(r, t, b)`` (12 values, frame-major) then ``s``; ``residuals`` and its sparse
    ``jacobian`` (analytic: ``fit_jacobian``, whose ``sparsity`` is its pattern)."""

    config: FitConfig
    n_frames: int
    base: np.ndarray  # (P, 3) landmark vertices (+ the bias model, + a known shape)
    blend: np.ndarray  # (6, P, 3)
    basis: np.ndarray  # (Q, P, 3) identity basis, Q = 0 when the shape is known
    obs: np.ndarray  # (C, T, P, 2) undistorted pixels, 0 where unseen
    seen: np.ndarray  # (C, T, P) bool
    unit: np.ndarray  # (C, 1, 1|P, 1) pixels -> reference pixels, times the landmark weights
    rot: np.ndarray  # (C, 3, 3) camera rotations
    trans: np.ndarray  # (C, 3)
    focal: np.ndarray  # (C, 2)
    centre: np.ndarray  # (C, 2)
    jacobian_structure: tuple | None = None  # fit_jacobian's cached sparsity

    PER = 12

    @property
    def n_x(self) -> int:
        return self.n_frames * self.PER + len(self.basis)

    @property
    def n_reproj(self) -> int:
        return int(self.seen.size * 2)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        frames = x[: self.n_frames * self.PER].reshape(self.n_frames, self.PER)
        return frames[:, :6], frames[:, 6:], x[self.n_frames * self.PER :]

    def posed(self, x: np.ndarray):
        """(pose, b, s, rotations (T, 3, 3), local (T, P, 3), camera coordinates (C, T, P, 3))."""
        pose, b, s = self.unpack(x)
        local = self.base[None] + np.einsum("tk,kpd->tpd", b, self.blend)
        if len(self.basis):
            local = local + np.einsum("q,qpd->pd", s, self.basis)[None]
        rmat = _rodrigues(pose[:, :3])
        world = np.einsum("tij,tpj->tpi", rmat, local) + pose[:, None, 3:]
        cam = np.einsum("cij,tpj->ctpi", self.rot, world) + self.trans[:, None, None]
        return pose, b, s, rmat, local, cam

    def smooth_scales(self) -> np.ndarray:
        """(12,) the smoothness unit of each per-frame unknown."""
        c = self.config
        return np.repeat([np.radians(c.smooth_rot_deg), c.smooth_t_mm / 1000, c.smooth_b],
                         [3, 3, 6])  # fmt: skip

    def residuals(self, x: np.ndarray) -> np.ndarray:
        pose, b, s, _, _, cam = self.posed(x)
        z = np.maximum(cam[..., 2:], 1e-6)
        uv = cam[..., :2] / z * self.focal[:, None, None] + self.centre[:, None, None]
        reproj = np.where(self.seen[..., None], (uv - self.obs) * self.unit, 0.0).reshape(-1)
        frames = np.concatenate([pose, b], axis=1)
        scale = self.smooth_scales()
        smooth = [(np.diff(frames[:, g], axis=0) / scale[g]).reshape(-1) for g in GROUPS]
        return np.concatenate([reproj, (b / self.config.prior_b).reshape(-1), s, *smooth])

    def jacobian(self, x: np.ndarray):
        return take_jacobian(self, x)


def take_problem(cameras: dict[str, PinholeCamera], observed: dict[str, np.ndarray],
                 template: HeadModel, vertices: np.ndarray, config: FitConfig,
                 weights: np.ndarray | None, shape: np.ndarray | None,
                 bias: tuple[np.ndarray, np.ndarray] | None) -> TakeProblem:  # fmt: skip
    """The problem ``fit_take`` solves (its arguments)."""
    names = [n for n in cameras if n in observed]
    if not names:
        raise ValueError("no camera has landmarks")
    n_frames, n_points = observed[names[0]].shape[:2]
    vertices = np.asarray(vertices, dtype=np.int64)
    base = template.vertices[vertices].astype(np.float64)  # (P, 3)
    blend = template.blendshapes[:, vertices].astype(np.float64)  # (6, P, 3)
    if bias is not None:
        base, blend = base + bias[0], blend + bias[1]
    fit_shape = config.fit_shape and shape is None
    basis = shape_basis(template, vertices) if fit_shape else np.zeros((0, n_points, 3))
    if shape is not None:
        base = base + np.einsum("q,qpd->pd", shape, shape_basis(template, vertices))
    obs = np.stack([observed[n] for n in names]).astype(np.float64)  # (C, T, P, 2)
    seen = np.isfinite(obs).all(axis=-1)  # (C, T, P)
    cams = [cameras[n] for n in names]
    widths = np.array([c.width for c in cams], dtype=np.float64)
    unit = (REFERENCE_WIDTH / widths)[:, None, None, None]  # (C, 1, 1, 1)
    if weights is not None:
        unit = unit * np.asarray(weights, dtype=np.float64)[None, None, :, None]  # (C, 1, P, 1)
    return TakeProblem(config, n_frames, base, blend, basis,
                       np.where(seen[..., None], obs, 0.0), seen, unit,
                       np.stack([c.rotation for c in cams]),
                       np.stack([c.translation for c in cams]),
                       np.array([[c.fx, c.fy] for c in cams]),
                       np.array([[c.cx, c.cy] for c in cams]))  # fmt: skip


def fit_take(cameras: dict[str, PinholeCamera], observed: dict[str, np.ndarray],
             template: HeadModel, vertices: np.ndarray, *, config: FitConfig = FitConfig(),
             init_pose: np.ndarray | None = None, weights: np.ndarray | None = None,
             shape: np.ndarray | None = None,
             bias: tuple[np.ndarray, np.ndarray] | None = None) -> FitResult:  # fmt: skip
    """Fit one take (module docstring).

    Args:
        cameras: name -> camera (the recorded calibration).
        observed: name -> (T, P, 2) undistorted landmark pixels, NaN where not seen.
        template: the head model whose neutral, blendshapes and identity basis are fitted.
        vertices: (P,) template vertex of each landmark.
        init_pose: (T, 6) or (6,) start; default: facing the cameras at the world origin.
        weights: (P,) weight of each landmark's reprojection error (default 1).
        shape: a known shape (from another take of the same actor): held fixed, not fitted.
        bias: the detector's ``(d (P, 3), D (6, P, 3))`` (``bias.load_bias``), added to the
            landmark vertices and their blendshapes.
    """
    pb = take_problem(cameras, observed, template, vertices, config, weights, shape, bias)
    n_frames = pb.n_frames
    x0 = np.zeros(pb.n_x)
    if init_pose is not None:
        x0[: n_frames * pb.PER].reshape(n_frames, pb.PER)[:, :6] = init_pose  # broadcasts (6,)
    lower = np.full_like(x0, -np.inf)
    lower[n_frames * pb.PER :] = -SHAPE_BOUND
    if config.jacobian == "analytic":
        jac = {"jac": pb.jacobian}
    else:  # finite differences over the sparsity pattern (the measured baseline)
        jac = {"jac": config.jacobian, "jac_sparsity": sparsity(pb)}

    def solve(x_start: np.ndarray, loss: str, nfev: int):
        return least_squares(pb.residuals, x_start, loss=loss, bounds=(lower, -lower),
                             f_scale=config.huber_px, max_nfev=nfev, x_scale=config.x_scale,
                             method="trf", tr_solver="lsmr",
                             tr_options={"atol": config.lsmr_tol, "btol": config.lsmr_tol},
                             **jac)  # fmt: skip
    # Robust first; then the points it found to be outliers drop out, and plain least squares
    # converges in a few quadratic steps where the Huber loss alone crawls.
    sol = solve(x0, "huber", config.robust_nfev)
    err = np.linalg.norm(pb.residuals(sol.x)[: pb.n_reproj].reshape(*pb.seen.shape, 2), axis=-1)
    pb.seen &= err <= config.outlier_px
    sol = solve(sol.x, "linear", config.max_nfev)
    pose, b, s = pb.unpack(sol.x)
    r = pb.residuals(sol.x)[: pb.n_reproj].reshape(*pb.seen.shape, 2) / pb.unit
    sq = (r**2).sum(-1)
    count = pb.seen.sum(axis=(0, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.where(pb.seen, sq, 0.0).sum(axis=(0, 2)) / count)
    rms[count == 0] = np.nan
    s = s.copy() if shape is None else np.asarray(shape, np.float64).copy()
    return FitResult(pose.copy(), b.copy(), s, rms, float(sol.cost), int(sol.nfev))
