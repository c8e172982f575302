"""The rig's colour calibration (``training/data/colour_gains.py``) on frames made from a raster
and known camera gains."""

from __future__ import annotations

import numpy as np
import pytest

from training.data.colour_gains import calibrate, camera_gains, frame_ratios, plate_ratios

T, SIZE, FPS = 50, 64, 25.0


def _raster(rng) -> np.ndarray:
    """(T, SIZE, SIZE, 4) uint8: a textured disc on black, its binary mask as alpha."""
    yy, xx = np.mgrid[:SIZE, :SIZE]
    disc = (yy - SIZE / 2) ** 2 + (xx - SIZE / 2) ** 2 < (SIZE / 3) ** 2
    rgb = rng.integers(60, 180, (T, SIZE, SIZE, 3)).astype(np.uint8) * disc[None, ..., None]
    alpha = np.broadcast_to(disc * np.uint8(255), (T, SIZE, SIZE))[..., None]
    return np.concatenate([rgb, alpha], -1)


def _shoot(iorig: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """The raster through a camera of per-frame ``gains`` (T, 3)."""
    x = iorig[..., :3].astype(np.float32) * gains[:, None, None, :]
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def test_the_gains_are_each_cameras_colour_over_the_references():
    rng = np.random.default_rng(0)
    t = np.arange(T)[:, None]
    drift = 1.0 + 0.05 * np.sin(t / 10.0)  # the whole rig's light, and the reference's drift
    truth = {"front": np.ones((T, 3)), "side": np.array([[1.2, 1.1, 0.9]]) * (1 + 0.02 * t / T)}
    ratios = {}
    for cam, g in truth.items():
        iorig = _raster(rng)
        ratios[cam] = frame_ratios(iorig, _shoot(iorig, g * drift))
    gains = camera_gains(ratios, "front", FPS)
    assert np.array_equal(gains["front"], np.ones((T, 3), np.float32))
    assert gains["side"].dtype == np.float32 and gains["side"].shape == (T, 3)
    np.testing.assert_allclose(gains["side"], truth["side"], rtol=0.01)
    # and the side camera's frames divided by them have the reference's colours
    iorig = _raster(rng)
    calibrated = calibrate(_shoot(iorig, truth["side"]), gains["side"])
    face = iorig[..., 3] > 0
    np.testing.assert_allclose(calibrated[face].mean(0), iorig[..., :3][face].mean(0), rtol=0.01)


def test_clipped_and_dark_pixels_do_not_bias_a_ratio():
    rng = np.random.default_rng(1)
    iorig = _raster(rng)
    frames = _shoot(iorig, np.full((T, 3), 1.25))
    frames[:, :20] = 255  # blown out
    iorig[:, 40:, :, :3] = 5  # too dark to divide by
    np.testing.assert_allclose(frame_ratios(iorig, frames), 1.25, rtol=0.01)


def test_a_frame_without_the_face_takes_its_neighbours_gain():
    rng = np.random.default_rng(2)
    ratios = {}
    for cam, g in (("front", 1.0), ("side", 1.3)):
        iorig = _raster(rng)
        frames = _shoot(iorig, np.full((T, 3), g))
        if cam == "side":
            iorig[10:15, ..., 3] = 0  # the side camera loses the face for five frames
        ratios[cam] = frame_ratios(iorig, frames)
    assert np.isnan(ratios["side"][10:15]).all() and np.isfinite(ratios["side"][:10]).all()
    gains = camera_gains(ratios, "front", FPS)
    np.testing.assert_allclose(gains["side"], 1.3, rtol=0.01)


def test_a_camera_that_never_sees_the_face_is_refused_by_name():
    ratios = {"front": np.ones((T, 3)), "back": np.full((T, 3), np.nan)}
    with pytest.raises(ValueError, match="camera back sees no face"):
        camera_gains(ratios, "front", FPS)
    with pytest.raises(ValueError, match="reference camera 'top'"):
        camera_gains(ratios, "top", FPS)


def test_calibrate_divides_rounds_and_clips():
    images = np.array([[[[100, 200, 250]]]], np.uint8)
    out = calibrate(images, np.array([[2.0, 0.5, 1.0]], np.float32))
    assert out.dtype == np.uint8 and out.tolist() == [[[[50, 255, 250]]]]


def _plate(rng) -> np.ndarray:
    """(SIZE, SIZE, 3) uint8: a textured wall."""
    return rng.integers(70, 200, (SIZE, SIZE, 3)).astype(np.uint8)


def test_the_plate_ratios_are_each_frames_exposure_over_its_plates():
    rng = np.random.default_rng(3)
    iorig, plate = _raster(rng), _plate(rng)
    t = np.arange(T)[:, None]
    drift = np.array([[0.95, 0.9, 1.05]]) + 0.03 * np.sin(t / 8.0)  # the camera's, slow
    frames = _shoot(np.concatenate([np.broadcast_to(plate, iorig[..., :3].shape),
                                    iorig[..., 3:]], -1), drift)
    face = iorig[..., 3] > 0
    frames[face] = iorig[..., :3][face]  # the actor in front: not the wall's colour
    frames[:, :4] = 255  # a blown-out strip of the wall
    ratios = plate_ratios(iorig, frames, plate)
    assert ratios.dtype == np.float32 and ratios.shape == (T, 3)
    np.testing.assert_allclose(ratios, drift, rtol=0.01)
    # the plate brought to a frame's exposure is that frame's background
    wall = ~face[0]
    wall[:4] = False
    at = _shoot(np.concatenate([np.broadcast_to(plate, iorig[..., :3].shape)[:1],
                                iorig[:1, ..., 3:]], -1), ratios[:1])[0]
    assert np.abs(at[wall].astype(int) - frames[0][wall]).max() <= 2


def test_a_frame_all_actor_takes_its_neighbours_plate_ratio_and_none_is_refused():
    rng = np.random.default_rng(4)
    iorig, plate = _raster(rng), _plate(rng)
    frames = _shoot(np.concatenate([np.broadcast_to(plate, iorig[..., :3].shape),
                                    iorig[..., 3:]], -1), np.full((T, 3), 0.9))
    close = iorig.copy()
    close[20:25, ..., 3] = 255  # the actor fills the frame: no wall to compare
    np.testing.assert_allclose(plate_ratios(close, frames, plate), 0.9, rtol=0.01)
    close[..., 3] = 255
    with pytest.raises(ValueError, match="no frame shows enough background"):
        plate_ratios(close, frames, plate)
