"""Rasterizer checks on Mesa llvmpipe (or any EGL): mask, symmetry, mouth cavity, textures."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from avatar_runtime.errors import RenderError
from avatar_runtime.render.camera import rotation_matrix
from avatar_runtime.render.head import HeadModel
from avatar_runtime.render.raster import RasterThread
from training.head.build import default_camera

pytestmark = pytest.mark.gl
SIZE = 192


@pytest.fixture(scope="module")
def gl(head: HeadModel, atlas: np.ndarray):
    with RasterThread(head, atlas, default_camera(512), (SIZE, SIZE)) as thread:
        yield thread


def _b(head: HeadModel, **weights: float) -> np.ndarray:
    w = np.zeros(len(head.expression_names), dtype=np.float32)
    for name, value in weights.items():
        w[head.expression_names.index(name)] = value
    return head.expression_to_b(w)


def _pixel(point_world: np.ndarray) -> tuple[int, int]:
    u, v = default_camera(512).scaled(SIZE, SIZE).project(point_world[None])[0]
    return int(round(v)), int(round(u))


ZERO = np.zeros(6)


def test_renderer_string(gl: RasterThread) -> None:
    assert gl.renderer  # e.g. "llvmpipe (LLVM 15.0.6, 256 bits)"


def test_mask_is_binary_and_plausible(gl: RasterThread) -> None:
    out = gl.render(ZERO, ZERO)
    assert out.rgba.shape == (1, SIZE, SIZE, 4) and out.mask.shape == (1, SIZE, SIZE)
    alpha = out.rgba[0, ..., 3]
    assert set(np.unique(alpha)) <= {0, 255}
    np.testing.assert_array_equal(out.mask[0], alpha > 0)
    assert 0.15 < out.mask.mean() < 0.7
    m = out.mask[0]
    upper = slice(0, int(0.6 * SIZE))  # above the shoulders
    assert not m[0].any() and not m[upper, 0].any() and not m[upper, -1].any()
    assert m[-1, SIZE // 4 : 3 * SIZE // 4].all()  # the shirt runs off the bottom of the frame


def test_left_right_symmetry_at_zero_pose(gl: RasterThread) -> None:
    mask = gl.render(ZERO, ZERO).mask[0]
    mirrored = mask[:, ::-1]
    iou = (mask & mirrored).sum() / (mask | mirrored).sum()
    assert iou > 0.99


def test_turning_breaks_symmetry_toward_the_actors_left(gl: RasterThread, head: HeadModel) -> None:
    yaw = np.radians(30.0)
    pose = np.array([0.0, yaw, 0.0, 0.0, 0.0, 0.0])
    mask = gl.render(ZERO, pose).mask[0]
    iou = (mask & mask[:, ::-1]).sum() / (mask | mask[:, ::-1]).sum()
    assert iou < 0.97
    nose = head.vertices[np.argmax(head.vertices[:, 2])].astype(np.float64)
    r, c = _pixel(rotation_matrix([0.0, yaw, 0.0]) @ nose)
    assert c > SIZE // 2 + 5  # the nose moved to the viewer's right (+x, the actor's left)
    assert mask[r, c]


def test_mouth_cavity_visible_when_jaw_opens(gl: RasterThread, head: HeadModel) -> None:
    lips = head.vertices[head.part_mask("lips")]
    mouth_centre = np.array([0.0, lips[:, 1].mean() - 0.009, lips[:, 2].max()])
    r, c = _pixel(mouth_centre)
    window = (slice(r - 3, r + 4), slice(c - 3, c + 4))
    closed = gl.render(ZERO, ZERO).rgba[0][window][..., :3].astype(float)
    opened = gl.render(_b(head, jaw_open=1.0), ZERO).rgba[0][window][..., :3].astype(float)
    assert closed.mean() > 100  # lips and skin
    assert opened.mean() < 0.6 * closed.mean()  # dark cavity through the opening
    assert (gl.render(_b(head, jaw_open=1.0), ZERO).mask[0][window]).all()  # no hole in the matte


def test_dynamic_texture_replaces_and_restores(gl: RasterThread, head: HeadModel) -> None:
    base = gl.render(ZERO, ZERO).rgba[0]
    h, w = gl.rasterizer.texture_shape("mouth")
    green = np.zeros((h, w, 3), np.uint8)
    green[..., 1] = 255
    painted = gl.render(ZERO, ZERO, mouth=green).rgba[0].astype(int)
    lips = head.vertices[head.part_mask("lips")]
    r, c = _pixel(np.array([0.0, lips[:, 1].mean() + 0.004, lips[:, 2].max()]))
    assert painted[r, c, 1] > painted[r, c, 0] + 40  # the lips turned green
    changed = np.any(painted != base, axis=-1)
    assert changed[: SIZE // 3].sum() == 0  # nothing above the eyes changed
    np.testing.assert_array_equal(gl.render(ZERO, ZERO).rgba[0], base)  # restored


def test_eye_texture_region(gl: RasterThread) -> None:
    base = gl.render(ZERO, ZERO).rgba[0]
    h, w = gl.rasterizer.texture_shape("eyes")
    grey = np.full((h, w, 4), 128, np.uint8)
    changed = np.any(gl.render(ZERO, ZERO, eyes=grey).rgba[0] != base, axis=-1)
    rows = np.flatnonzero(changed.any(axis=1))
    assert rows.size and rows.max() < SIZE * 0.55  # the eye band, well above the mouth


def test_batch_equals_single_frames(gl: RasterThread, head: HeadModel) -> None:
    b = np.stack([ZERO, _b(head, jaw_open=0.7), _b(head, smile_l=1.0)])
    pose = np.array([[0, 0, 0, 0, 0, 0], [0.1, -0.2, 0.05, 0, 0.01, 0], [0, 0.3, 0, 0.01, 0, 0]])
    batch = gl.render_batch(b, pose)
    for i in range(3):
        np.testing.assert_array_equal(batch.rgba[i], gl.render(b[i], pose[i]).rgba[0])


@pytest.mark.parametrize(
    ("b", "pose", "match"),
    [
        (np.zeros(5), ZERO, "blendshape weights b must be 6"),
        (ZERO, np.array([0, 0, np.nan, 0, 0, 0]), "pose T must be 6 finite"),
    ],
)
def test_bad_parameters(gl: RasterThread, b, pose, match) -> None:
    with pytest.raises(RenderError, match=match):
        gl.render(b, pose)


def test_bad_texture_shape(gl: RasterThread) -> None:
    with pytest.raises(RenderError, match="mouth texture must be"):
        gl.render(ZERO, ZERO, mouth=np.zeros((4, 4, 3), np.uint8))


def test_mismatched_batch(gl: RasterThread) -> None:
    with pytest.raises(RenderError, match="same N"):
        gl.render_batch(np.zeros((2, 6)), np.zeros((3, 6)))


def test_wrong_thread_is_refused(gl: RasterThread) -> None:
    errors: list[BaseException] = []

    def use() -> None:
        try:
            gl.rasterizer.render(ZERO, ZERO)
        except RenderError as exc:
            errors.append(exc)

    t = threading.Thread(target=use)
    t.start()
    t.join()
    assert errors and "thread" in str(errors[0])


def test_missing_egl_names_the_packages(tmp_path) -> None:
    code = (
        "from avatar_runtime.render.raster import create_egl_context\n"
        "from avatar_runtime.errors import GLUnavailableError\n"
        "try:\n    create_egl_context()\n"
        "except GLUnavailableError as e:\n    print(e)\n"
    )
    env = {"GLCONTEXT_LINUX_LIBEGL": str(tmp_path / "libEGL-missing.so.1"), "PATH": "/usr/bin"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60
    )
    assert "apt-get install libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri" in out.stdout, out.stderr


def test_set_camera_switches_views(gl: RasterThread) -> None:
    front = gl.render(ZERO, ZERO).mask[0]
    side = default_camera(512)
    turn = rotation_matrix([0.0, np.radians(45.0), 0.0])  # the camera orbits 45 degrees
    moved = type(side)(**{**side.__dict__, "rotation": side.rotation @ turn.T})
    gl.set_camera(moved)
    try:
        assert np.any(gl.render(ZERO, ZERO).mask[0] != front)
    finally:
        gl.set_camera(default_camera(512))
    np.testing.assert_array_equal(gl.render(ZERO, ZERO).mask[0], front)


def test_the_shirt_stays_put_when_the_head_turns(gl: RasterThread) -> None:
    still = gl.render(ZERO, ZERO).rgba[0].astype(np.int32)
    turned = gl.render(ZERO, np.array([0.08, 0.25, 0.0, 0.0, 0.0, 0.0])).rgba[0].astype(np.int32)
    bottom = slice(SIZE - SIZE // 12, SIZE)  # the shirt, below the collar
    face = slice(SIZE // 4, SIZE // 2)
    assert np.abs(turned[bottom] - still[bottom]).mean() < 1.0
    assert np.abs(turned[face] - still[face]).mean() > 10.0
