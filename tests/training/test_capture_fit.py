"""The fit of pose, b and the actor's proportions to landmarks, on the development actor's truth.

Landmarks here are the true vertices projected through the true cameras (plus noise where
said): a test of the solver and its robustness, not of a detector."""

from __future__ import annotations

import json

import numpy as np
import pytest

from avatar_runtime.render.camera import rotation_matrix
from avatar_runtime.render.head import HeadModel
from training.capture.fit import FitConfig, fit_take, undistort_points
from training.capture.format import CameraCalibration


@pytest.fixture(scope="module")
def problem(shoot, head):
    """True cameras, true head and params of actor 1, and ~100 face vertices as landmarks."""
    _, truth, _ = shoot
    cams = {n: CameraCalibration.model_validate(c).camera()
            for n, c in json.loads((truth / "cameras.json").read_text())["cameras"].items()}
    true_head = HeadModel.load_npz(truth / "head" / "mesh.npz")
    params = np.load(truth / "takes" / "take1" / "params.npz")
    part = np.asarray(head.part_names)[head.part]
    face = np.flatnonzero(np.isin(part, ("face", "nose", "lips")) & (head.vertices[:, 2] > 0.06))
    idx = face[:: max(1, len(face) // 100)]
    return cams, true_head, params, idx


def _observe(cams, true_head, params, idx, frames):
    local = true_head.vertices[idx][None] + np.einsum(
        "tk,kpd->tpd", params["b"][frames], true_head.blendshapes[:, idx])
    out = {}
    for name, cam in cams.items():
        pts = np.stack([cam.project(local[i] @ rotation_matrix(p[:3]).T + p[3:])
                        for i, p in enumerate(params["pose"][frames])])
        out[name] = pts
    return out


def _errors(result, params, frames):
    rot = [np.degrees(np.arccos(np.clip((np.trace(rotation_matrix(a) @ rotation_matrix(b).T)
                                         - 1) / 2, -1, 1)))
           for a, b in zip(result.pose[:, :3], params["pose"][frames, :3], strict=True)]
    b_rmse = float(np.sqrt(np.mean((result.b - params["b"][frames]) ** 2)))
    t_mm = np.linalg.norm(result.pose[:, 3:] - params["pose"][frames, 3:], axis=1) * 1000
    return float(np.max(rot)), b_rmse, float(np.max(t_mm))


def test_noiseless_multiview_landmarks_fit_tightly(problem, head) -> None:
    cams, true_head, params, idx = problem
    frames = np.arange(0, 40)
    result = fit_take(cams, _observe(cams, true_head, params, idx, frames), head, idx)
    rot, b_rmse, t_mm = _errors(result, params, frames)
    assert rot < 0.3 and b_rmse < 0.05 and t_mm < 2.0, (rot, b_rmse, t_mm)
    assert np.nanmax(result.rms_px) < 0.5


def test_noisy_and_missing_landmarks_degrade_within_a_bound_and_never_to_nan(problem, head):
    cams, true_head, params, idx = problem
    frames = np.arange(0, 40)
    rng = np.random.default_rng(0)
    obs = _observe(cams, true_head, params, idx, frames)
    for name in obs:
        obs[name] = obs[name] + rng.normal(0, 0.5, obs[name].shape)  # 1.3 px at 256 px
        obs[name][rng.random(obs[name].shape[:2]) < 0.2] = np.nan  # 20 % of points unseen
        obs[name][rng.random(obs[name].shape[:2]) < 0.02] += 15.0  # outliers, 15 px off
        obs[name][17] = np.nan  # a frame without a face in any view
    result = fit_take(cams, obs, head, idx, config=FitConfig())
    assert np.isfinite(result.pose).all() and np.isfinite(result.b).all()
    rot, b_rmse, t_mm = _errors(result, params, frames)
    assert rot < 1.5 and b_rmse < 0.3 and t_mm < 5.0, (rot, b_rmse, t_mm)  # at 96 px
    assert np.isnan(result.rms_px[17])


def test_one_camera_is_enough_for_the_pose(problem, head) -> None:
    cams, true_head, params, idx = problem
    frames = np.arange(0, 30)
    one = {"cam1": cams["cam1"]}
    result = fit_take(one, _observe(one, true_head, params, idx, frames), head, idx)
    rot, _, _ = _errors(result, params, frames)
    assert rot < 2.0


def test_undistort_inverts_opencv_distortion() -> None:
    k = np.array([[300.0, 0, 128], [0, 300.0, 128], [0, 0, 1]])
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01])
    xy = np.random.default_rng(1).uniform(-0.4, 0.4, (50, 2))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + dist[0] * r2 + dist[1] * r2**2 + dist[4] * r2**3
    xd = x * radial + 2 * dist[2] * x * y + dist[3] * (r2 + 2 * x * x)
    yd = y * radial + dist[2] * (r2 + 2 * y * y) + 2 * dist[3] * x * y
    distorted = np.stack([xd * 300 + 128, yd * 300 + 128], 1)
    back = undistort_points(distorted, k, dist)
    assert np.abs(back - np.stack([x * 300 + 128, y * 300 + 128], 1)).max() < 1e-3


@pytest.mark.parametrize("known_shape", [False, True])
def test_the_analytic_jacobian_is_the_residuals_derivative(problem, head, known_shape) -> None:
    """Against central differences, with weights, unseen points, the bias model and a frame at
    rotation zero; and nothing, analytic or numeric, outside the sparsity pattern."""
    from training.capture.fit import take_problem
    from training.capture.fit_jacobian import sparsity

    cams, _, _, idx = problem
    rng = np.random.default_rng(3)
    n_frames, n_points = 4, 30
    vertices = idx[:n_points]
    obs = {n: rng.normal(48, 10, (n_frames, n_points, 2)) for n in cams}
    obs["cam1"][1, 3] = np.nan
    bias = (rng.normal(0, 1e-3, (n_points, 3)), rng.normal(0, 1e-3, (6, n_points, 3)))
    shape = rng.normal(0, 0.5, 10) if known_shape else None
    pb = take_problem(cams, obs, head, vertices, FitConfig(), rng.random(n_points) + 0.5,
                      shape, bias)  # fmt: skip
    x = rng.normal(0, 0.1, pb.n_x)
    x[: n_frames * 12].reshape(n_frames, 12)[:, 3:6] *= 0.1
    x[:3] = 0.0
    jac = pb.jacobian(x).toarray()
    h = 1e-6
    numeric = np.stack([(pb.residuals(x + h * e) - pb.residuals(x - h * e)) / (2 * h)
                        for e in np.eye(pb.n_x)], axis=1)  # fmt: skip
    assert jac.shape == numeric.shape
    assert np.abs(jac - numeric).max() < 1e-6 * np.abs(numeric).max()
    pattern = sparsity(pb).toarray() != 0
    assert not jac[~pattern].any()
    assert not numeric[~pattern].any()  # the finite-difference baseline's pattern is complete
    assert np.abs(jac[pb.n_reproj :]).max() > 0  # the prior and smoothness rows are there


def test_the_analytic_and_finite_difference_fits_agree(problem, head) -> None:
    cams, true_head, params, idx = problem
    frames = np.arange(0, 20)
    obs = _observe(cams, true_head, params, idx, frames)
    fits = [fit_take(cams, obs, head, idx, config=FitConfig(jacobian=j))
            for j in ("analytic", "2-point")]  # fmt: skip
    np.testing.assert_allclose(fits[0].pose, fits[1].pose, atol=1e-4)
    np.testing.assert_allclose(fits[0].b, fits[1].b, atol=1e-3)
