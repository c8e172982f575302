"""The built-in landmark detector: MediaPipe face mesh, run in its own environment.

MediaPipe 0.10.21 (the last wheel that ships its face models) needs protobuf < 5, and the
training venv has protobuf 7 for onnx, so it lives in ``.venv-landmarks`` (``make
landmarks-env``) and runs as a subprocess, ``tools/landmarks/detect.py``, which writes the
landmark JSON of ``landmarks.py``. This module only starts it and reads the file, exactly as
it would read an external detector's.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from avatar_runtime.errors import AvatarError
from training.capture.landmarks import Landmarks, load_landmarks

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "landmarks" / "detect.py"
SCHEME = "mediapipe-478"
N_POINTS = 478
#: Frames per subprocess call (a 256 px batch is 100 MB of .npy).
BATCH = 500


def landmark_python() -> Path:
    """The tool environment's interpreter: ``AVATAR_LANDMARKS_PYTHON``, else .venv-landmarks."""
    path = Path(os.environ.get("AVATAR_LANDMARKS_PYTHON", ROOT / ".venv-landmarks" / "bin" /
                               "python"))  # fmt: skip
    if not path.is_file():
        raise AvatarError(f"the landmark detector's environment is missing ({path}); run "
                          "`make landmarks-env` (or set AVATAR_LANDMARKS_PYTHON)")  # fmt: skip
    return path


class MediaPipeDetector:
    """``Detector`` of ``landmarks.py`` on MediaPipe face mesh (478 points, irises included)."""

    name = "mediapipe-face-mesh 0.10.21"
    scheme = SCHEME

    def __init__(self, python: Path | None = None, timeout_s: float = 3600.0) -> None:
        self.python = python or landmark_python()
        self.timeout_s = timeout_s

    def detect(self, frames: np.ndarray) -> Landmarks:
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"frames must be (N, H, W, 3) uint8, got {frames.shape}")
        parts = [self._run(frames[i : i + BATCH]) for i in range(0, len(frames), BATCH)]
        return Landmarks(np.concatenate([p.points for p in parts]),
                         np.concatenate([p.score for p in parts]), parts[0].scheme,
                         parts[0].detector, parts[0].image_size)  # fmt: skip

    def _run(self, frames: np.ndarray) -> Landmarks:
        with tempfile.TemporaryDirectory(prefix="landmarks-") as tmp:
            src, out = Path(tmp) / "frames.npy", Path(tmp) / "landmarks.json"
            np.save(src, np.ascontiguousarray(frames), allow_pickle=False)
            proc = subprocess.run([str(self.python), str(TOOL), str(src), str(out)],
                                  capture_output=True, text=True, timeout=self.timeout_s,
                                  check=False)  # fmt: skip
            if proc.returncode != 0:
                raise AvatarError(f"the landmark detector failed (exit {proc.returncode}): "
                                  f"{proc.stderr.strip()[-500:]}")  # fmt: skip
            return load_landmarks(out)
