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

The clean plate is one still at one exposure, while the frames drift from it. A plate at another
exposure than its frame is a background the renderer can match only with a haze of foreground
over all of it (a rebuild's matte sat near 15/255 off the head: docs/renderer.md, "The clear
background"). ``plate_ratios`` measures each frame's colour over its plate's on the background,
far from the raster mask, and ``RenderPairs`` brings the plate to its frame's exposure with it.

``RenderPairs`` divides each captured frame and its camera's plate by the gain of that frame
(``calibrate``); training, validation and every evaluation of the renderer read them so.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_erosion, gaussian_filter1d, maximum_filter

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
BACKGROUND_PX = 32
"""A plate and its frame are compared this far (at 256 px) from the raster mask and further:
past the hair the mesh lacks and the head's cast shadow (``training/data/capture.py``)."""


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
        out[cam] = _filled_smoothed(rel, ok, SMOOTH_S * fps)
    return out


def _filled_smoothed(log_ratio: np.ndarray, ok: np.ndarray, sigma: float) -> np.ndarray:
    """exp of (T, 3) log ratios with the rows not ``ok`` taken from the nearest that are,
    smoothed by a Gaussian of ``sigma`` frames (none at 0); float32."""
    t = np.arange(len(log_ratio))
    filled = np.stack([np.interp(t, t[ok], log_ratio[ok, c]) for c in range(3)], axis=1)
    if sigma > 0:
        filled = gaussian_filter1d(filled, sigma, axis=0, mode="nearest")
    return np.exp(filled).astype(np.float32)


def plate_ratios(iorig: np.ndarray, frames: np.ndarray, plate: np.ndarray) -> np.ndarray:
    """(T, 3) float32 captured over plate colour per frame and channel: the median of their
    ratio over the background (``BACKGROUND_PX`` and further from the raster mask, without the
    plate's dark and the frame's saturated pixels), at half resolution, gaps filled from the
    nearest frames. Not smoothed: a frame's median over thousands of wall pixels is already
    steady, and a smoothing over ``SMOOTH_S`` would flatten a drift of a few seconds' period.
    The plate times these is the background at each frame's exposure and white balance.

    Args:
        iorig: (T, H, W, 4) uint8, the raster RGB with its binary mask as alpha.
        frames: (T, H, W, 3) uint8, the captured frames of the same camera.
        plate: (H, W, 3) uint8, the camera's clean plate.

    Raises:
        ValueError: no frame shows enough background (``MIN_PIXELS``) to compare.
    """
    reach = max(1, round(BACKGROUND_PX * iorig.shape[1] / 256))
    p = plate[::2, ::2].astype(np.float32)
    lit = (p >= DARK).all(-1)
    log_r = np.zeros((len(iorig), 3))
    ok = np.zeros(len(iorig), bool)
    for t in range(len(iorig)):
        near = maximum_filter(np.asarray(iorig[t, ::2, ::2, 3]) > 127, size=reach + 1)
        frame = np.asarray(frames[t, ::2, ::2])
        use = ~near & lit & (frame < SATURATED).all(-1)
        if use.sum() >= MIN_PIXELS:
            log_r[t] = np.log(np.median(np.maximum(frame[use], 0.5) / p[use], axis=0))
            ok[t] = True
    if not ok.any():
        raise ValueError("no frame shows enough background beside the clean plate to match "
                         "the plate's exposure to the frames'")
    return _filled_smoothed(log_r, ok, 0.0)


def calibrate(images: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``images`` (B, H, W, 3) uint8 divided by their ``gains`` (B, 3), rounded and clipped."""
    x = images.astype(np.float32) / gains[:, None, None, :]
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)
