"""Face landmarks of a take: the documented JSON any detector can write, and its per-take cache.

A take's landmarks live beside its footage, one file per camera::

    takes/<take>/landmarks/<cam>.json
    {"format": "avatar-landmarks", "format_version": 1,
     "detector": "mediapipe-face-mesh 0.10.21", "scheme": "mediapipe-478",
     "image_size": [W, H], "n_points": 478,
     "frames": [{"points": [[x, y], ...], "score": 0.93}, null, ...]}

* one entry per video frame, in order; ``null`` where no face was found;
* ``points`` in pixels of the *recorded* image (distortion not removed; pixel centres at
  integer coordinates, x right, y down), ``n_points`` of them in the scheme's order;
* ``score`` in [0, 1]: the detector's confidence in the face (optional, default 1);
* ``scheme`` names the point order; the fit maps it to head-model vertices through a fixed
  correspondence (``training.capture.correspondence``), so a detector of another scheme
  needs its own.

``Detector`` is what the stage calls to fill a missing cache; ``load_landmarks`` reads one file
and refuses malformed ones with a ``CaptureError`` that names the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from training.capture.format import CaptureError, load_json_model

LANDMARKS_DIR = "landmarks"
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]


class LandmarkFrame(BaseModel):
    model_config = ConfigDict(extra="forbid")

    points: list[Annotated[list[Coord], Field(min_length=2, max_length=2)]]
    score: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0


class LandmarkFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["avatar-landmarks"] = "avatar-landmarks"
    format_version: Literal[1] = 1
    detector: Annotated[str, Field(min_length=1, max_length=200)]
    scheme: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
    image_size: Annotated[list[Annotated[int, Field(ge=8, le=8192)]],
                          Field(min_length=2, max_length=2)]  # fmt: skip
    n_points: Annotated[int, Field(ge=1, le=10_000)]
    frames: list[LandmarkFrame | None]

    @model_validator(mode="after")
    def _counts(self) -> LandmarkFile:
        for i, f in enumerate(self.frames):
            if f is not None and len(f.points) != self.n_points:
                raise ValueError(f"frames.{i}.points has {len(f.points)} points, n_points is "
                                 f"{self.n_points}")  # fmt: skip
        return self


@dataclass(frozen=True)
class Landmarks:
    """One camera's landmarks over a take, as arrays."""

    points: np.ndarray
    """(N, P, 2) float32 pixels; NaN where no face was found."""
    score: np.ndarray
    """(N,) float32; 0 where no face was found."""
    scheme: str
    detector: str
    image_size: tuple[int, int]

    @property
    def found(self) -> np.ndarray:
        return self.score > 0

    def to_json(self) -> dict:
        frames = [None if not ok else {"points": np.round(p, 3).tolist(),
                                       "score": round(float(s), 4)}
                  for p, s, ok in zip(self.points, self.score, self.found, strict=True)]
        return {"format": "avatar-landmarks", "format_version": 1, "detector": self.detector,
                "scheme": self.scheme, "image_size": list(self.image_size),
                "n_points": int(self.points.shape[1]), "frames": frames}  # fmt: skip


def load_landmarks(path: str | Path) -> Landmarks:
    """Read a landmark file (module docstring); raises ``CaptureError``."""
    f = load_json_model(Path(path), LandmarkFile)
    n, p = len(f.frames), f.n_points
    points = np.full((n, p, 2), np.nan, np.float32)
    score = np.zeros(n, np.float32)
    for i, fr in enumerate(f.frames):
        if fr is not None:
            points[i] = fr.points
            score[i] = max(fr.score, 1e-6)  # a found face with score 0 still counts as found
    return Landmarks(points, score, f.scheme, f.detector, (f.image_size[0], f.image_size[1]))


def save_landmarks(path: str | Path, landmarks: Landmarks) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.partial")
    tmp.write_text(json.dumps(landmarks.to_json(), separators=(",", ":")) + "\n", encoding="utf-8")
    tmp.replace(path)


class Detector(Protocol):
    """Finds a face's landmarks in RGB frames."""

    name: str
    """Written as the files' ``detector``."""
    scheme: str

    def detect(self, frames: np.ndarray) -> Landmarks:
        """(N, H, W, 3) uint8 frames -> their landmarks."""
        ...


def cached_landmarks(take_root: Path, camera: str, frames_of, detector: Detector,
                     n_frames: int, image_size: tuple[int, int]) -> Landmarks:  # fmt: skip
    """The take's landmarks of ``camera``: the cache when it is current, else ``detector`` on
    ``frames_of()`` (called only then), written to the cache.

    A cache is current when its scheme is the detector's and it has one entry per frame; one
    written by an external detector (another ``detector`` name) is used as it is.
    """
    path = take_root / LANDMARKS_DIR / f"{camera}.json"
    if path.is_file():
        cached = load_landmarks(path)
        if cached.scheme == detector.scheme and len(cached.score) == n_frames:
            if cached.image_size != tuple(image_size):
                raise CaptureError(f"{path} was detected on {cached.image_size} images, the video "
                                   f"is {tuple(image_size)}", path, "image_size")  # fmt: skip
            return cached
    found = detector.detect(frames_of())
    save_landmarks(path, found)
    return found
