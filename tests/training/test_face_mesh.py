"""The MediaPipe detector in its own environment, and its correspondence to the head's vertices.

These run the real detector (``make landmarks-env`` installs it; ``make test`` does so)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from avatar_runtime.errors import AvatarError
from avatar_runtime.render.camera import rotation_matrix
from training.capture.correspondence import IRIS, load_correspondence, table_path
from training.capture.face_mesh import MediaPipeDetector


@pytest.fixture(scope="module")
def detector() -> MediaPipeDetector:
    return MediaPipeDetector()


def test_it_finds_a_real_face(detector) -> None:
    import matplotlib.cbook as cbook
    from PIL import Image

    with cbook.get_sample_data("grace_hopper.jpg") as f, Image.open(f) as im:
        photo = np.asarray(im.convert("RGB"))
    found = detector.detect(photo[None])
    assert found.found.all() and found.points.shape == (1, 478, 2)
    pts = found.points[0]
    h, w = photo.shape[:2]
    assert (pts[:, 0] > 0).all() and (pts[:, 0] < w).all() and (pts[:, 1] < h).all()
    # the face is upright: eyes (33, 263 are the outer eye corners) above the mouth (13)
    assert pts[13, 1] > max(pts[33, 1], pts[263, 1])


def test_no_face_is_a_null_frame_not_an_error(detector) -> None:
    found = detector.detect(np.full((2, 128, 128, 3), 90, np.uint8))
    assert not found.found.any() and np.isnan(found.points).all()


def test_the_correspondence_table_agrees_with_a_fresh_detection(detector, head, atlas) -> None:
    table = json.loads(table_path("mediapipe-478").read_text())
    assert len(table["vertices"]) == 478 and all(table["vertices"][i] == -1 for i in IRIS)
    lm, vertices, weights = load_correspondence("mediapipe-478")
    assert len(lm) >= 300 and (vertices < head.n_vertices).all() and (weights <= 1).all()
    from avatar_runtime.render.raster import RasterThread
    from training.head.build import default_camera

    cam = default_camera(512)
    pose = np.array([0.05, 0.15, 0.0, 0.0, 0.0, 0.0])  # a view the table was not built from
    with RasterThread(head, atlas, cam, (512, 512)) as gl:
        rgba = gl.render(np.zeros(6), pose).rgba[0].astype(np.float32)
    a = rgba[..., 3:] / 255.0
    frame = np.rint(rgba[..., :3] * a + 128.0 * (1 - a)).astype(np.uint8)
    found = detector.detect(frame[None])
    assert found.found.all()
    proj = cam.project(head.vertices[vertices] @ rotation_matrix(pose[:3]).T)
    err = np.linalg.norm(found.points[0, lm] - proj, axis=1)
    assert np.median(err) < 4.0, np.median(err)  # pixels at 512 px


def test_a_missing_environment_says_what_to_run(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("AVATAR_LANDMARKS_PYTHON", str(tmp_path / "nope" / "python"))
    with pytest.raises(AvatarError, match="make landmarks-env"):
        MediaPipeDetector()


def test_the_tool_refuses_bad_input(detector) -> None:
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((1, 8, 8, 3), np.float32))


@pytest.mark.parametrize("sample", ["grace_hopper", "astronaut"])
@pytest.mark.parametrize("bias", [False, True])
def test_a_single_photo_fits_the_head_to_a_real_face(detector, head, tmp_path, sample,
                                                     bias) -> None:
    """Grace Hopper and Eileen Collins, looking about straight at the camera: the head lands
    on their landmarks (every mapped point, not a chosen few) and faces the camera, with and
    without the detector-bias model."""
    from training.capture.photo_fit import fit_photo, overlay, sample_photo

    photo = sample_photo(sample)
    cam, points, result, _ = fit_photo(photo, detector, head, bias=bias)
    assert np.isfinite(result.pose).all() and np.isfinite(result.b).all()
    face_px = float(np.ptp(points[:, 0]))
    assert result.rms_px[0] < 0.03 * face_px, (result.rms_px[0], face_px)
    assert abs(np.degrees(result.pose[0, 1])) < 25 and abs(np.degrees(result.pose[0, 0])) < 25
    out = overlay(photo, cam, head, result, points, tmp_path / "fit.png")
    assert out.stat().st_size > 10_000
