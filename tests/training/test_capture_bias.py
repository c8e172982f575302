"""The detector-bias model: triangulation and the regression of offsets on b."""

from __future__ import annotations

import numpy as np

from avatar_runtime.render.camera import PinholeCamera, rotation_matrix
from training.capture.bias import bias_path, fit_bias, load_bias, triangulate
from training.capture.correspondence import load_correspondence


def _cameras() -> list[PinholeCamera]:
    return [PinholeCamera.look_at(np.array([np.sin(a) * 0.6, 0.0, np.cos(a) * 0.6]),
                                  np.zeros(3), size=256, fov_y_deg=30)
            for a in np.radians([-45, 0, 45])]


def test_triangulation_recovers_points_and_needs_two_views():
    rng = np.random.default_rng(0)
    cams = _cameras()
    world = rng.normal(0, 0.05, (4, 7, 3))
    px = np.stack([np.stack([c.project(w) for w in world]) for c in cams])
    px[1:, 0, 0] = np.nan  # point 0 of frame 0 seen by one camera only
    got = triangulate(cams, px)
    assert np.isnan(got[0, 0]).all()
    np.testing.assert_allclose(got[np.isfinite(got[..., 0])],
                               world[np.isfinite(got[..., 0])], atol=1e-6)


def test_fit_bias_recovers_a_known_offset_that_moves_with_b():
    rng = np.random.default_rng(1)
    t, p = 200, 5
    local, blend = rng.normal(0, 0.05, (p, 3)), rng.normal(0, 0.01, (6, p, 3))
    d, big_d = rng.normal(0, 0.003, (p, 3)), rng.normal(0, 0.002, (6, p, 3))
    b = rng.normal(0, 1, (t, 6))
    pose = np.concatenate([rng.normal(0, 0.1, (t, 3)), rng.normal(0, 0.01, (t, 3))], axis=1)
    head = local[None] + d[None] + np.einsum("tk,kpd->tpd", b, blend + big_d)
    world = np.einsum("tij,tpj->tpi", np.stack([rotation_matrix(r) for r in pose[:, :3]]),
                      head) + pose[:, None, 3:]
    got_d, got_big_d = fit_bias(world, pose, b, local, blend)
    np.testing.assert_allclose(got_d, d, atol=2e-4)
    np.testing.assert_allclose(got_big_d, big_d, atol=2e-4)


def test_the_committed_bias_table_matches_the_correspondence_table():
    lm, _, _ = load_correspondence("mediapipe-478")
    d, big_d = load_bias("mediapipe-478", len(lm))
    assert np.isfinite(d).all() and np.isfinite(big_d).all()
    assert np.abs(d).max() < 0.02  # offsets of millimetres, not centimetres
    with np.load(bias_path("mediapipe-478")) as z:
        assert np.array_equal(z["landmarks"], lm)
