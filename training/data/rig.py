"""The capture rig's cameras and clean background plates (paper Sec. 5: calibrated cameras
45 degrees apart at eye level, each with an empty-background frame).

``rig_cameras`` places 3, 5 or 8 look-at cameras around the head pivot with the serving camera's
framing; ``background_plate`` paints each camera's deterministic, room-like plate.
"""

from __future__ import annotations

import zlib

import numpy as np

from avatar_runtime.render.camera import PinholeCamera

#: The serving camera's framing (``training.head.build.default_camera``): aim, height, FOV.
TARGET = np.array([0.0, -0.02, 0.0])
EYE_HEIGHT = -0.012
FOV_Y_DEG = 32.0

def camera_yaws_deg(n: int) -> list[float]:
    """Camera azimuths (degrees, + toward +x, the actor's left) of an ``n``-camera rig.

    Raises:
        ValueError: ``n`` is not 3, 5 or 8.
    """
    rigs = {
        3: [-45.0, 0.0, 45.0],
        5: [-90.0, -45.0, 0.0, 45.0, 90.0],
        8: [45.0 * k for k in range(8)],
    }
    if n not in rigs:
        raise ValueError(f"a capture rig has 3, 5 or 8 cameras 45 degrees apart, not {n}")
    return rigs[n]


def rig_cameras(n: int, size: int, *, distance_m: float = 0.62) -> dict[str, PinholeCamera]:
    """The rig: ``cam0`` .. ``cam{n-1}`` in yaw order, each a ``size`` x ``size`` look-at camera
    at eye level, ``distance_m`` from the aim point, framed like the serving camera (the yaw 0
    camera at 0.62 m is ``default_camera``)."""
    cams = {}
    for k, yaw in enumerate(camera_yaws_deg(n)):
        a = np.radians(yaw)
        eye = TARGET + np.array(
            [distance_m * np.sin(a), EYE_HEIGHT - TARGET[1], distance_m * np.cos(a)]
        )
        cams[f"cam{k}"] = PinholeCamera.look_at(eye, TARGET, size=size, fov_y_deg=FOV_Y_DEG)
    return cams


def frontal_camera(size: int, n: int = 3) -> tuple[str, PinholeCamera]:
    """(name, camera) of the rig's yaw-0 camera: the serving camera's view."""
    k = camera_yaws_deg(n).index(0.0)
    return f"cam{k}", rig_cameras(n, size)[f"cam{k}"]


def _soft_box(x: np.ndarray, y: np.ndarray, box: np.ndarray, edge: float) -> np.ndarray:
    x0, y0, x1, y1 = box
    ramp = lambda d: np.clip(d / edge + 0.5, 0.0, 1.0)  # noqa: E731
    return ramp(x - x0) * ramp(x1 - x) * ramp(y - y0) * ramp(y1 - y)


def _muted(rng: np.random.Generator) -> np.ndarray:
    """A random furnishing colour, halfway to grey (rooms are rarely saturated)."""
    c = rng.uniform(40, 235, 3)
    return (0.5 * c + 0.5 * c.mean()).astype(np.float32)[:, None, None]


def background_plate(name: str, size: int, seed: int) -> np.ndarray:
    """The clean (H, W, 3) uint8 background plate of camera ``name``: a room-like wall with a
    gradient, a corner, a floor edge, a few soft shapes and mild noise; deterministic per
    (name, seed) and different for every camera."""
    if size < 8:
        raise ValueError(f"plate size must be at least 8 pixels, got {size}")
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    y, x = (np.mgrid[0:size, 0:size].astype(np.float32) + 0.5) / size
    hue = rng.uniform(0, 2 * np.pi)
    tint = 1.0 + rng.uniform(0.06, 0.18) * np.cos(hue - np.array([0.0, 2.1, 4.2]))
    wall = rng.uniform(150, 205) * tint  # a muted wall colour
    lamp = rng.uniform(0.1, 0.9, 2)
    light = (
        0.88 + 0.10 * (0.5 - y) + 0.12 * np.exp(-((x - lamp[0]) ** 2 + (y - lamp[1]) ** 2) / 0.18)
    )
    img = wall[:, None, None] * light[None].astype(np.float32)  # (3, H, W)
    edge = 1.5 / size
    corner = rng.uniform(0.08, 0.92)
    img *= 1.0 - rng.uniform(0.05, 0.14) * np.clip((x - corner) / edge + 0.5, 0, 1)[None]
    floor_y = rng.uniform(0.8, 0.95)
    floor = np.clip((y - floor_y) / edge + 0.5, 0, 1)[None]
    img = img * (1 - floor) + (rng.uniform(70, 130) * tint)[:, None, None] * (1.1 - 0.3 * y) * floor
    for _ in range(int(rng.integers(2, 5))):  # frames, shelves, a door, a window
        cx, cy = rng.uniform(0.05, 0.95), rng.uniform(0.1, 0.75)
        w, h = rng.uniform(0.06, 0.3), rng.uniform(0.05, 0.35)
        box = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
        a = 0.85 * _soft_box(x, y, box, 3 * edge)[None]
        img = img * (1 - a) + _muted(rng) * a
        if rng.random() < 0.5:  # a frame around a picture
            inner = box + np.array([1, 1, -1, -1]) * min(w, h) * 0.18
            a = 0.9 * _soft_box(x, y, inner, 2 * edge)[None]
            img = img * (1 - a) + _muted(rng) * a
    for _ in range(2):  # soft blobs: a plant, a lamp's glow
        c = rng.uniform(0, 1, 2)
        r = rng.uniform(0.04, 0.12)
        a = rng.uniform(0.25, 0.6) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2) / (2 * r * r))
        img = img * (1 - a[None]) + _muted(rng) * a
    img += rng.normal(0.0, 1.6, img.shape).astype(np.float32)
    return np.ascontiguousarray(np.clip(np.rint(np.moveaxis(img, 0, -1)), 0, 255), dtype=np.uint8)


