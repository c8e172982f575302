"""MediaPipe face mesh over frames, written as the landmark JSON of docs/capture.md.

Runs in its own environment (.venv-landmarks: MediaPipe 0.10.21 needs protobuf < 5); it
imports nothing of this repository, and the capture stage reads only the file it writes::

    .venv-landmarks/bin/python tools/landmarks/detect.py FRAMES.npy OUT.json

``FRAMES.npy`` is (N, H, W, 3) uint8 RGB. Each frame is a still (``static_image_mode``: no
tracking between frames, so one frame's miss does not carry over), refined (478 points with
the irises). A found face's ``score`` is MediaPipe face detection's confidence (the
short-range BlazeFace model the mesh itself starts from), run on the same frame with a low
threshold so that every face the mesh finds gets one (0 where that detector alone misses it).
Exit status 0 with the JSON written, 2 on bad input (a message on stderr).
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ logs: errors only
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402

SCHEME = "mediapipe-478"
N_POINTS = 478


def detect(frames: np.ndarray, min_confidence: float = 0.5) -> list[dict | None]:
    from mediapipe.python.solutions import face_detection, face_mesh

    out: list[dict | None] = []
    h, w = frames.shape[1:3]
    with (face_mesh.FaceMesh(static_image_mode=True, refine_landmarks=True, max_num_faces=1,
                             min_detection_confidence=min_confidence) as mesh,
          face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.05) as fd):
        for frame in frames:
            frame = np.ascontiguousarray(frame)
            result = mesh.process(frame)
            if not result.multi_face_landmarks:
                out.append(None)
                continue
            lm = result.multi_face_landmarks[0].landmark
            # normalised [0, 1] image coordinates of pixel edges -> pixels, centres at integers
            pts = [[round(p.x * w - 0.5, 3), round(p.y * h - 0.5, 3)] for p in lm]
            found = fd.process(frame).detections or []
            score = max((d.score[0] for d in found), default=0.0)
            out.append({"points": pts, "score": round(float(score), 4)})
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: detect.py FRAMES.npy OUT.json", file=sys.stderr)
        return 2
    try:
        frames = np.load(argv[0], allow_pickle=False)
    except (OSError, ValueError) as exc:
        print(f"cannot read {argv[0]}: {exc}", file=sys.stderr)
        return 2
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        print(f"{argv[0]} must be (N, H, W, 3) uint8, got {frames.shape} {frames.dtype}",
              file=sys.stderr)
        return 2
    import mediapipe

    doc = {"format": "avatar-landmarks", "format_version": 1,
           "detector": f"mediapipe-face-mesh {mediapipe.__version__}", "scheme": SCHEME,
           "image_size": [int(frames.shape[2]), int(frames.shape[1])], "n_points": N_POINTS,
           "frames": detect(frames)}
    tmp = argv[1] + ".partial"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, separators=(",", ":"))
    os.replace(tmp, argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
