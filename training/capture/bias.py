"""The detector's bias: where its landmarks sit relative to their vertices, learned once.

MediaPipe's points follow its own face prior, not our vertices: the correspondence table maps
each to the nearest vertex, but the detected point keeps a systematic offset from it that
changes with the expression (a lip contour slides over the lips as the mouth opens). Left in
the fit, that offset is explained away by wrong shape, b and depth (docs/capture.md). So the
offset is modelled, in head coordinates, as linear in b::

    landmark_j = V_j + d_j + sum_k b_k (B_kj + D_kj)

and ``d`` (P, 3) and ``D`` (6, P, 3) are learned on the *development* actor, whose truth is
known: its shoot's landmarks are triangulated through the true cameras (DLT, 2 or more views),
taken into head coordinates with the true pose, and regressed on the true b (ridge
``RIDGE``). The fit (``fit.fit_take``) then adds them to the template's landmark vertices
and blendshapes. The held-out actor never enters.

    .venv/bin/python -m training.capture.bias      # rewrites data/mediapipe-478-bias.npz
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from avatar_runtime.render.camera import PinholeCamera, rotation_matrix
from training.capture.correspondence import DATA

RIDGE = 1.0
"""Ridge weight on D, in units of frames (b has unit scale)."""
MIN_FRAMES = 20


def bias_path(scheme: str) -> Path:
    return DATA / f"{scheme}-bias.npz"


def load_bias(scheme: str, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """``(d (P, 3), D (6, P, 3))`` of ``scheme``'s mapped points; raises ``CaptureError``."""
    from training.capture.format import CaptureError

    path = bias_path(scheme)
    if not path.is_file():
        raise CaptureError(f"no detector bias for landmark scheme {scheme!r} ({path}); run "
                           "python -m training.capture.bias", path)  # fmt: skip
    with np.load(path) as z:
        d, big_d = z["d"].astype(np.float64), z["D"].astype(np.float64)
    if d.shape != (n_points, 3) or big_d.shape != (6, n_points, 3):
        raise CaptureError(f"{path} is for {d.shape[0]} points, the table maps {n_points}; "
                           "rebuild it", path)  # fmt: skip
    return d, big_d


def triangulate(cameras: list[PinholeCamera], points: np.ndarray) -> np.ndarray:
    """(T, P, 3) world points from (C, T, P, 2) undistorted pixels (NaN: not seen) by linear
    DLT; NaN where fewer than two views see a point."""
    c, t, p, _ = points.shape
    rows = []
    for k, cam in enumerate(cameras):
        proj = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]]) @ np.hstack(
            [cam.rotation, cam.translation[:, None]])  # (3, 4)
        u, v = points[k, ..., 0], points[k, ..., 1]
        seen = np.isfinite(u) & np.isfinite(v)
        for coord, row in ((u, 0), (v, 1)):
            eq = coord[..., None] * proj[2] - proj[row]  # (T, P, 4)
            rows.append(np.where(seen[..., None], np.nan_to_num(eq), 0.0))
    a = np.stack(rows, axis=2)  # (T, P, 2C, 4)
    n_seen = (np.abs(a).sum(-1) > 0).sum(-1) // 2
    _, _, vt = np.linalg.svd(a)
    h = vt[..., -1, :]
    x = h[..., :3] / h[..., 3:]
    return np.where((n_seen >= 2)[..., None], x, np.nan)


def fit_bias(world: np.ndarray, pose: np.ndarray, b: np.ndarray, local: np.ndarray,
             blend: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``(d, D)`` (module docstring) from triangulated ``world`` (T, P, 3), the true ``pose``
    (T, 6) and ``b`` (T, 6), the actor's neutral landmark vertices ``local`` (P, 3) and their
    blendshapes ``blend`` (6, P, 3)."""
    rot = np.stack([rotation_matrix(r) for r in pose[:, :3]])
    head = np.einsum("tji,tpj->tpi", rot, world - pose[:, None, 3:])  # R^T (X - t)
    resid = head - local[None] - np.einsum("tk,kpd->tpd", b, blend)  # (T, P, 3)
    n_points = local.shape[0]
    d = np.zeros((n_points, 3))
    big_d = np.zeros((6, n_points, 3))
    design = np.hstack([np.ones((len(b), 1)), b])  # (T, 7)
    reg = np.diag([0.0] + [RIDGE] * 6)
    for j in range(n_points):
        ok = np.isfinite(resid[:, j]).all(axis=1)
        if ok.sum() < MIN_FRAMES:
            continue
        x = design[ok]
        coef = np.linalg.solve(x.T @ x + reg, x.T @ resid[ok, j])  # (7, 3)
        d[j], big_d[:, j] = coef[0], coef[1:]
    return d, big_d


def main() -> int:
    """Shoot the development actor at 256 px (3 cameras, 250 frames), detect, triangulate and
    write the bias table."""
    import tempfile
    from dataclasses import replace

    from avatar_runtime.render.head import HeadModel
    from training.capture.correspondence import load_correspondence
    from training.capture.face_mesh import MediaPipeDetector
    from training.capture.format import CameraCalibration, CaptureFolder
    from training.capture.synth import synth_capture
    from training.data.build import get_config
    from training.head.identity import DEV_ACTOR

    scheme = "mediapipe-478"
    lm, vertices, _ = load_correspondence(scheme)
    config = replace(get_config("cpu"), takes=(250,))
    with tempfile.TemporaryDirectory(prefix="bias-") as tmp:
        summary = synth_capture(config, DEV_ACTOR, Path(tmp) / "capture", progress=False)
        truth = Path(summary["truth"])
        folder = CaptureFolder(summary["capture"])
        take = folder.takes["take1"]
        cams = {n: CameraCalibration.model_validate(c).camera()
                for n, c in json.loads((truth / "cameras.json").read_text())["cameras"].items()}
        detector = MediaPipeDetector()
        points = []
        for name in folder.cameras:
            found = detector.detect(take.frames(name))
            points.append(found.points[:, lm].astype(np.float64))  # the shoot has no distortion
        params = dict(np.load(truth / "takes" / "take1" / "params.npz"))
        head = HeadModel.load_npz(truth / "head" / "mesh.npz")
    world = triangulate([cams[n] for n in folder.cameras], np.stack(points))
    d, big_d = fit_bias(world, params["pose"], params["b"], head.vertices[vertices].astype(
        np.float64), head.blendshapes[:, vertices].astype(np.float64))
    path = bias_path(scheme)
    np.savez(path, d=d.astype(np.float32), D=big_d.astype(np.float32),
             landmarks=lm.astype(np.int32))  # fmt: skip
    size = np.linalg.norm(d, axis=1) * 1000
    print(f"wrote {path}: {len(lm)} points, static offset median {np.median(size):.2f} mm, "
          f"90th percentile {np.percentile(size, 90):.2f} mm; from actor {DEV_ACTOR}, "
          f"{len(params['b'])} frames, {len(folder.cameras)} cameras at {config.size} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
