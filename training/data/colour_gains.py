"""The rig's colour calibration for the neural renderer: every camera's frames in the colours of
one reference camera.

Cameras differ in exposure and white balance, and both drift through a take (a real rig's do; so
do the synthetic actor's, ``training/capture/synth.py``). The texture stage matches the atlas to
one view (``training/capture/texture.py``, step 4), so the raster has one camera's colours at
every camera, while the captured frames have each camera's own. The renderer sees only I_orig: it
cannot tell which camera a pair came from, so it cannot learn a per-camera colour, and it learns
shortcuts instead (a see-through face where a side camera's frames are brighter than the raster
and its plate is skin-toned). Calibrating the captured frames to the reference camera takes that
difference out of its targets, as a colour-calibrated rig would.

Per frame and camera, ``frame_ratios`` measures the captured colour over the raster's: the
median per channel of their ratio over the raster's face (the binary raster mask eroded by
``ERODE_PX``, without its darkest and the frame's saturated pixels). The raster is the same model
at every camera, so what differs between cameras at one instant (they are synchronised) is their
exposure and white balance, with what the raster's fixed, camera-space lighting misses at that
angle. A camera's gain is its ratio over the reference's at the same frame (``camera_gains``),
smoothed over ``SMOOTH_S`` seconds (drifts are slow; the ratio of one frame is noisy). The
reference is the most frontal camera (``frontal_camera``), which serving renders from. The
reference's own drift stays in its frames: nothing says which of its frames is right.

``RenderPairs`` divides each captured frame and its camera's plate by the gain of that frame
(``calibrate``); training, validation and every evaluation of the renderer read them so.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_erosion, gaussian_filter1d

ERODE_PX = 4
"""The raster mask is eroded this far (at 256 px) before colours are compared: its silhouette
is off by the fit's error and the hair the mesh lacks."""
DARK = 24
"""Raster pixels darker than this (any channel, 0..255) are left out: their ratio is noise."""
SATURATED = 250
"""Captured pixels at this level or above (any channel) are left out: clipped."""
MIN_PIXELS = 200
"""A frame with fewer usable pixels has no ratio of its own (it takes its neighbours')."""
SMOOTH_S = 1.0
"""The gains are smoothed over this many seconds (Gaussian sigma)."""


def frontal_camera(ds) -> str:
    """The dataset camera that sees the actor most from the front, over the mean fitted pose."""
    from avatar_runtime.render.camera import rotation_matrix

    poses = np.concatenate([ds.take_params(n)["pose"] for n in ds.take_names])
    facing = rotation_matrix(poses[:, :3].mean(0)) @ np.array([0.0, 0.0, 1.0])
    centre = poses[:, 3:].mean(0)
    score = {}
    for name, cam in ds.cameras.items():
        eye = -cam.rotation.T @ cam.translation
        to_cam = (eye - centre) / np.linalg.norm(eye - centre)
        score[name] = float(to_cam @ facing)
    return max(score, key=score.get)


def frame_ratios(iorig: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(T, 3) captured over raster colour per frame and channel (module docstring); NaN where a
    frame has fewer than ``MIN_PIXELS`` usable pixels.

    Args:
        iorig: (T, H, W, 4) uint8, the raster RGB with its binary mask as alpha.
        frames: (T, H, W, 3) uint8, the captured frames of the same camera.
    """
    erode = max(1, round(ERODE_PX * iorig.shape[1] / 256))
    out = np.full((len(iorig), 3), np.nan, np.float32)
    for t in range(len(iorig)):
        raster = np.asarray(iorig[t, ..., :3])
        frame = np.asarray(frames[t])
        use = binary_erosion(iorig[t, ..., 3] > 127, iterations=erode)
        use &= (raster >= DARK).all(-1) & (frame < SATURATED).all(-1)
        if use.sum() >= MIN_PIXELS:
            out[t] = np.median(frame[use].astype(np.float32) / raster[use], axis=0)
    return out


def camera_gains(ratios: dict[str, np.ndarray], reference: str,
                 fps: float) -> dict[str, np.ndarray]:  # fmt: skip
    """Per camera (T, 3) float32 gains to ``reference`` from every camera's ``frame_ratios`` of
    one take: the log ratio over the reference's, gaps filled from the nearest frames, smoothed
    over ``SMOOTH_S``. The reference's gains are 1.

    Raises:
        ValueError: ``reference`` has no ratios, or a camera has no usable frame in the take.
    """
    if reference not in ratios:
        raise ValueError(f"the reference camera {reference!r} is not among {sorted(ratios)}")
    out = {}
    for cam, r in ratios.items():
        if cam == reference:
            out[cam] = np.ones_like(r, np.float32)
            continue
        rel = np.log(r) - np.log(ratios[reference])
        ok = np.isfinite(rel).all(axis=1)
        if not ok.any():
            raise ValueError(f"camera {cam} sees no face beside {reference} in any frame: its "
                             "colours cannot be calibrated")
        t = np.arange(len(rel))
        filled = np.stack([np.interp(t, t[ok], rel[ok, c]) for c in range(3)], axis=1)
        out[cam] = np.exp(gaussian_filter1d(filled, SMOOTH_S * fps, axis=0,
                                            mode="nearest")).astype(np.float32)
    return out


def calibrate(images: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``images`` (B, H, W, 3) uint8 divided by their ``gains`` (B, 3), rounded and clipped."""
    x = images.astype(np.float32) / gains[:, None, None, :]
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)
