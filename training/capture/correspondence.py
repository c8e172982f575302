"""Which head-model vertex each detector landmark is: a fixed table per scheme, built once.

MediaPipe's 478 points sit on its own canonical face, not on ours. The table is found by
looking: the default head is rendered in ``VIEWS`` (yaw and pitch around the frontal camera,
neutral face, over grey), the detector runs on the renders, and each landmark takes the
vertex whose projections lie nearest to it summed over the views where the vertex is visible
(a vertex hidden in a view costs ``HIDDEN_PX``). Several views pin the depth that one view
cannot. The iris points (468-477) follow the gaze on the eye texture, not a vertex, and get
-1, as does any landmark whose best vertex is still ``MAX_RESIDUAL_PX`` off on average.

    .venv/bin/python -m training.capture.correspondence     # rewrites data/mediapipe-478.json

The committed table records its mean residual per landmark, so a reader sees how good each
point is; ``tests/training/test_face_mesh.py`` checks it against a fresh detection.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from avatar_runtime.render.camera import rotation_matrix
from avatar_runtime.render.head import HeadModel

DATA = Path(__file__).resolve().parent / "data"
#: (yaw, pitch) degrees of the renders the table is built from.
VIEWS = tuple((yaw, pitch) for yaw in (-24, -12, 0, 12, 24) for pitch in (-8, 0, 8))
#: Expressions rendered too (at pitch 0, every yaw), so that a landmark the detector puts on
#: a contour that slides over the mesh as the face moves (a lip line, the jaw line) costs what
#: it slides, and a point that moves with one vertex wins.
EXPRESSIONS = {"jaw_open": {"jaw_open": 0.7}, "smile": {"smile_l": 0.8, "smile_r": 0.8},
               "pucker": {"lip_pucker": 0.7}, "brows": {"brow_raise": 0.8},
               "talk": {"jaw_open": 0.35, "lip_stretch_l": 0.4, "lip_stretch_r": 0.4}}
SIZE = 512
HIDDEN_PX = 40.0
MAX_RESIDUAL_PX = 6.0
#: A landmark whose table residual is above this counts for less in the fit.
WEIGHT_PX = 2.5
IRIS = range(468, 478)
#: The parts a face-mesh landmark can lie on.
PARTS = ("cranium", "face", "nose", "lips", "eyes")


def table_path(scheme: str) -> Path:
    return DATA / f"{scheme}.json"


def load_correspondence(scheme: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(landmark indices, vertex indices, weights)`` of the usable points of ``scheme``'s
    table; a point's weight falls with its residual (``min(1, WEIGHT_PX / residual)``)."""
    path = table_path(scheme)
    if not path.is_file():
        from training.capture.format import CaptureError

        raise CaptureError(f"no correspondence table for landmark scheme {scheme!r} ({path}); "
                           "a detector of another scheme needs its own", path)  # fmt: skip
    data = json.loads(path.read_text())
    table = np.asarray(data["vertices"], dtype=np.int64)
    keep = np.flatnonzero(table >= 0)
    residual = np.asarray(data["residual_px"], dtype=np.float64)[keep]
    return keep, table[keep], np.minimum(1.0, WEIGHT_PX / np.maximum(residual, 1e-6))


def _visible(world: np.ndarray, normals: np.ndarray, eye: np.ndarray, uv: np.ndarray,
             depth: np.ndarray) -> np.ndarray:  # fmt: skip
    """Vertices facing the camera and not behind another (a z-buffer of 4 px cells)."""
    facing = np.einsum("vi,vi->v", normals, eye - world) > 0
    cell = np.floor(uv / 4).astype(np.int64)
    ok = (cell >= 0).all(1) & (cell < SIZE // 4).all(1)
    zbuf = np.full((SIZE // 4, SIZE // 4), np.inf)
    np.minimum.at(zbuf, (cell[ok, 1], cell[ok, 0]), depth[ok])
    front = np.zeros(len(world), bool)
    front[ok] = depth[ok] <= zbuf[cell[ok, 1], cell[ok, 0]] + 0.004
    return facing & front


def build_table(detector, head: HeadModel, atlas: np.ndarray) -> dict:
    """The table (module docstring) from renders of ``head``."""
    from avatar_runtime.render.raster import RasterThread
    from training.head.build import default_camera

    cam = default_camera(SIZE)
    shots = [(yaw, pitch, np.zeros(6)) for yaw, pitch in VIEWS]
    for weights in EXPRESSIONS.values():
        w = np.zeros(len(head.expression_names))
        for name, value in weights.items():
            w[head.expression_names.index(name)] = value
        shots += [(yaw, 0, head.expression_to_b(w)) for yaw in sorted({y for y, _ in VIEWS})]
    frames, poses, bs = [], [], []
    with RasterThread(head, atlas, cam, (SIZE, SIZE)) as gl:
        for yaw, pitch, b in shots:
            pose = np.array([np.radians(pitch), np.radians(yaw), 0, 0, 0, 0])
            rgba = gl.render(b, pose).rgba[0].astype(np.float32)
            a = rgba[..., 3:] / 255.0
            frames.append(np.rint(rgba[..., :3] * a + 128.0 * (1 - a)).astype(np.uint8))
            poses.append(pose)
            bs.append(b)
    found = detector.detect(np.stack(frames))
    part = np.asarray(head.part_names)[head.part]
    cand = np.flatnonzero(np.isin(part, PARTS))
    eye = -cam.rotation.T @ cam.translation
    n_lm = found.points.shape[1]
    cost = np.zeros((n_lm, len(cand)))
    views_used = 0
    for v, (pose, b) in enumerate(zip(poses, bs, strict=True)):
        if not found.found[v]:
            continue
        views_used += 1
        rot = rotation_matrix(pose[:3])
        local = head.vertices[cand] + np.einsum("k,kvd->vd", b, head.blendshapes[:, cand])
        world = local @ rot.T
        normals = head.normals[cand] @ rot.T
        uv = cam.project(world)
        depth = (world @ cam.rotation.T + cam.translation)[:, 2]
        vis = _visible(world, normals, eye, uv, depth)
        d = np.linalg.norm(found.points[v][:, None, :] - uv[None], axis=-1)  # (L, C)
        cost += np.where(vis[None], np.minimum(d, HIDDEN_PX), HIDDEN_PX)
    if views_used < 3:
        raise RuntimeError(f"the detector found the rendered head in {views_used} of "
                           f"{len(shots)} renders; at least 3 are needed")  # fmt: skip
    best = cost.argmin(1)
    residual = cost[np.arange(n_lm), best] / views_used
    vertices = cand[best]
    vertices[(residual > MAX_RESIDUAL_PX)] = -1
    if n_lm > max(IRIS):
        vertices[list(IRIS)] = -1
    return {"scheme": found.scheme, "detector": found.detector, "views": [list(v) for v in VIEWS],
            "expressions": EXPRESSIONS,
            "views_found": views_used, "image_size": SIZE,
            "vertices": [int(v) for v in vertices],
            "residual_px": [round(float(r), 2) for r in residual]}  # fmt: skip


def main() -> int:
    from training.capture.face_mesh import MediaPipeDetector
    from training.head.build import build_head

    head, atlas, _ = build_head()
    table = build_table(MediaPipeDetector(), head, atlas)
    DATA.mkdir(exist_ok=True)
    path = table_path(table["scheme"])
    path.write_text(json.dumps(table, separators=(",", ":")) + "\n")
    usable = [r for v, r in zip(table["vertices"], table["residual_px"], strict=True) if v >= 0]
    print(f"wrote {path}: {len(usable)} of {len(table['vertices'])} landmarks mapped, mean "
          f"residual {np.mean(usable):.2f} px at {SIZE} px ({table['views_found']} views)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
