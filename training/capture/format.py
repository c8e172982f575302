"""The capture folder: what a person with cameras (or one webcam) hands to ``avatar build``.

Layout (``docs/capture.md`` is the reference)::

    CAPTURE/
      capture.json                  {"format": "avatar-capture", "format_version": 1, "fps": 25}
      cameras.json                  per camera: OpenCV pinhole K, distortion, R, t, image size
      backgrounds/<cam>.png         optional: the empty-background plate of each camera
      takes/<take>/<cam>.mp4        one video per camera (any container PyAV reads: .mp4,
                                    .mkv, .webm, .mov, .avi), or <cam>/ holding an image sequence
      takes/<take>/audio.wav        the take's sound (any format PyAV reads: audio.*)
      takes/<take>/transcript.txt   what the take says, UTF-8
      speech/<take>/...             optional: more speech for the animation model alone, laid
                                    out as a take but filmed by any of the cameras (one webcam
                                    will do); its names must differ from the takes'

Cameras follow OpenCV: ``x_cam = R @ X_world + t`` (metres), pixel centres at integer
coordinates, ``dist`` in OpenCV's order ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``. Every camera
of ``cameras.json`` must have a video in every take, and every video a camera; the cameras'
frame counts must agree (the rig is synchronised); a speech take needs one camera or more.
``CaptureFolder`` checks all of this on
open and raises ``CaptureError`` naming the file and field at fault; it decodes nothing but
the container headers until a take's frames are asked for.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

import av
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from avatar_runtime.errors import AvatarError
from avatar_runtime.render.camera import PinholeCamera

CAPTURE_FILE, CAMERAS_FILE, TAKES_DIR = "capture.json", "cameras.json", "takes"
SPEECH_DIR = "speech"
AUDIO_STEM, TRANSCRIPT_FILE, BACKGROUNDS_DIR = "audio", "transcript.txt", "backgrounds"
VIDEO_SUFFIXES = (".mp4", ".mkv", ".webm", ".mov", ".avi")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".opus", ".mp3", ".m4a")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: Tolerance on R being a rotation (max |R^T R - I|, det within this of 1).
ROTATION_TOL = 1e-4
MAX_TRANSCRIPT_CHARS = 100_000


class CaptureError(AvatarError):
    """A capture folder cannot be used. ``path`` is the file at fault, ``field`` the entry."""

    def __init__(self, message: str, path: str | Path | None = None,
                 field: str | None = None) -> None:  # fmt: skip
        super().__init__(message)
        self.path = None if path is None else str(path)
        self.field = field


Float = Annotated[float, Field(allow_inf_nan=False)]
Row3 = Annotated[list[Float], Field(min_length=3, max_length=3)]


class CameraCalibration(BaseModel):
    """One camera of ``cameras.json`` (OpenCV conventions, module docstring)."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    image_size: Annotated[list[Annotated[int, Field(ge=8, le=8192)]],
                          Field(min_length=2, max_length=2)]  # fmt: skip
    """``[width, height]`` in pixels."""
    K: Annotated[list[Row3], Field(min_length=3, max_length=3)]
    dist: list[Float] = Field(default_factory=lambda: [0.0] * 5)
    R: Annotated[list[Row3], Field(min_length=3, max_length=3)]
    t: Row3

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, k: list[list[float]]) -> list[list[float]]:
        if k[1][0] or k[2][0] or k[2][1] or k[2][2] != 1.0:
            raise ValueError("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if k[0][1]:
            raise ValueError("K has a skew (K[0][1] != 0); the renderer's cameras have none")
        if k[0][0] <= 0 or k[1][1] <= 0:
            raise ValueError("K's focal lengths fx, fy must be > 0")
        return k

    @field_validator("dist")
    @classmethod
    def _distortion(cls, d: list[float]) -> list[float]:
        if len(d) not in (4, 5, 8):
            raise ValueError(f"dist has {len(d)} coefficients; OpenCV's model takes 4, 5 or 8 "
                             "(k1, k2, p1, p2[, k3[, k4, k5, k6]])")  # fmt: skip
        return d

    @field_validator("R")
    @classmethod
    def _rotation(cls, r: list[list[float]]) -> list[list[float]]:
        m = np.asarray(r)
        if np.abs(m.T @ m - np.eye(3)).max() > ROTATION_TOL or abs(np.linalg.det(m) - 1) > (
                ROTATION_TOL):  # fmt: skip
            raise ValueError("R is not a rotation matrix (orthonormal with determinant 1)")
        return r

    def camera(self) -> PinholeCamera:
        """As the renderer's camera (distortion aside: undistort points with ``undistort``)."""
        k = self.K
        return PinholeCamera(
            width=self.image_size[0], height=self.image_size[1], fx=k[0][0], fy=k[1][1],
            cx=k[0][2], cy=k[1][2], rotation=np.asarray(self.R, dtype=np.float64),
            translation=np.asarray(self.t, dtype=np.float64),
        )  # fmt: skip

    @classmethod
    def from_camera(cls, cam: PinholeCamera, dist: list[float] | None = None) -> CameraCalibration:
        return cls(image_size=[cam.width, cam.height],
                   K=[[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]],
                   dist=list(dist or [0.0] * 5), R=np.asarray(cam.rotation).tolist(),
                   t=np.asarray(cam.translation).tolist())  # fmt: skip


class CamerasFile(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: Literal["avatar-cameras"] = "avatar-cameras"
    format_version: Literal[1] = 1
    cameras: Annotated[dict[str, CameraCalibration], Field(min_length=1, max_length=64)]

    @field_validator("cameras")
    @classmethod
    def _names(cls, cams: dict[str, CameraCalibration]) -> dict[str, CameraCalibration]:
        for name in cams:
            if not NAME.match(name):
                raise ValueError(f"camera name {name!r} must be 1-64 of A-Z a-z 0-9 _ . - "
                                 "(it names files)")  # fmt: skip
        return cams


class CaptureFile(BaseModel):
    model_config = ConfigDict(extra="allow")

    format: Literal["avatar-capture"] = "avatar-capture"
    format_version: Literal[1] = 1
    fps: Annotated[float, Field(gt=0, le=240)]
    """Frames per second of every video and image sequence."""
    name: str | None = None


def load_json_model(path: Path, model: type[BaseModel]) -> Any:
    """``model`` from the JSON file ``path``; a ``CaptureError`` names the file and field."""
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CaptureError(f"{path.name} is missing", path) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(f"{path.name} is not UTF-8 JSON: {exc}", path) from None
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        raise CaptureError(f"{path.name}: {where or 'top level'}: {msg}", path, where) from None


@dataclass(frozen=True)
class VideoSource:
    """One camera's footage of one take: a video file or a directory of images."""

    path: Path
    n_frames: int
    size: tuple[int, int]
    """``(width, height)``."""


def probe_video(path: Path) -> VideoSource:
    """Frame count and size of a video file or image-sequence directory (headers only)."""
    if path.is_dir():
        images = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not images:
            raise CaptureError(f"{path} holds no {'/'.join(IMAGE_SUFFIXES)} images", path)
        from PIL import Image

        with Image.open(images[0]) as im:
            size = im.size
        return VideoSource(path, len(images), size)
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise CaptureError(f"{path} has no video stream", path)
            vs = container.streams.video[0]
            n = vs.frames or sum(1 for p in container.demux(vs) if p.size)
            return VideoSource(path, int(n), (vs.codec_context.width, vs.codec_context.height))
    except av.FFmpegError as exc:
        raise CaptureError(f"{path} is not a video PyAV can read: {exc}", path) from None


@dataclass(frozen=True)
class CaptureTake:
    """One take of a capture folder, checked (``CaptureFolder``)."""

    name: str
    root: Path
    videos: dict[str, VideoSource]
    audio: Path
    transcript: str

    @property
    def n_frames(self) -> int:
        return next(iter(self.videos.values())).n_frames

    @property
    def cameras(self) -> list[str]:
        """The cameras that filmed it, in ``cameras.json``'s order (every one, in a take)."""
        return list(self.videos)

    def frames(self, camera: str) -> np.ndarray:
        """(N, H, W, 3) uint8 frames of one camera, decoded whole."""
        path = self.videos[camera].path
        if path.is_dir():
            from PIL import Image

            images = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            return np.stack([np.asarray(Image.open(p).convert("RGB")) for p in images])
        from avatar_runtime.media import read_video

        return read_video(path).frames[..., :3]


class CaptureFolder:
    """A capture folder, checked on open (module docstring); raises ``CaptureError``."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise CaptureError(f"{self.root} is not a directory", self.root)
        self.meta: CaptureFile = load_json_model(self.root / CAPTURE_FILE, CaptureFile)
        self.calibration: CamerasFile = load_json_model(self.root / CAMERAS_FILE, CamerasFile)
        takes_dir = self.root / TAKES_DIR
        names = sorted(p.name for p in takes_dir.iterdir() if p.is_dir()) if takes_dir.is_dir() \
            else []  # fmt: skip
        if not names:
            raise CaptureError(f"{takes_dir} holds no take directories", takes_dir)
        self.takes: dict[str, CaptureTake] = {n: self._take(takes_dir / n) for n in names}
        speech_dir = self.root / SPEECH_DIR
        names = sorted(p.name for p in speech_dir.iterdir() if p.is_dir()) \
            if speech_dir.is_dir() else []  # fmt: skip
        self.speech: dict[str, CaptureTake] = {n: self._take(speech_dir / n, every_camera=False)
                                               for n in names}  # fmt: skip
        clash = sorted(set(self.speech) & set(self.takes))
        if clash:
            raise CaptureError(f"{speech_dir}: speech take(s) {', '.join(clash)} have the names "
                               "of takes; name them apart (they are trained on side by side)",
                               speech_dir / clash[0])  # fmt: skip

    @property
    def fps(self) -> float:
        return self.meta.fps

    @cached_property
    def cameras(self) -> dict[str, PinholeCamera]:
        return {n: c.camera() for n, c in self.calibration.cameras.items()}

    def background(self, camera: str) -> np.ndarray | None:
        """The camera's (H, W, 3) uint8 clean plate, or None when the folder has none."""
        path = self.root / BACKGROUNDS_DIR / f"{camera}.png"
        if not path.is_file():
            return None
        from PIL import Image

        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))

    def _take(self, root: Path, every_camera: bool = True) -> CaptureTake:
        if not NAME.match(root.name):
            raise CaptureError(f"take name {root.name!r} must be 1-64 of A-Z a-z 0-9 _ . -", root)
        cams = self.calibration.cameras
        videos: dict[str, VideoSource] = {}
        for entry in sorted(root.iterdir()):
            stem = entry.name if entry.is_dir() else entry.stem
            is_video = entry.is_dir() or entry.suffix.lower() in VIDEO_SUFFIXES
            if not is_video or stem in (AUDIO_STEM, "landmarks"):
                continue
            if stem not in cams:
                raise CaptureError(f"{entry} is footage of camera {stem!r}, which cameras.json "
                                   f"does not calibrate ({', '.join(cams)})", entry)  # fmt: skip
            if stem in videos:
                raise CaptureError(f"{root} has two videos of camera {stem!r}", entry)
            videos[stem] = probe_video(entry)
        missing = sorted(set(cams) - set(videos))
        if missing and (every_camera or not videos):
            raise CaptureError(f"{root} has no video of camera(s) {', '.join(missing)}", root)
        videos = {n: videos[n] for n in cams if n in videos}
        for name, v in videos.items():
            want = tuple(cams[name].image_size)
            if v.size != want:
                raise CaptureError(f"{v.path} is {v.size[0]}x{v.size[1]} but cameras.json gives "
                                   f"{name} image_size {want[0]}x{want[1]}", v.path,
                                   f"cameras.{name}.image_size")  # fmt: skip
        counts = {n: v.n_frames for n, v in videos.items()}
        if len(set(counts.values())) > 1:
            raise CaptureError(f"{root}: the cameras' frame counts differ ({counts}); the "
                               "videos of a take must be synchronised and trimmed alike", root)
        audio = sorted(p for p in root.iterdir()
                       if p.stem == AUDIO_STEM and p.suffix.lower() in AUDIO_SUFFIXES)
        if len(audio) != 1:
            raise CaptureError(f"{root} needs one audio file audio.{{wav,flac,...}}, found "
                               f"{len(audio)}", root)  # fmt: skip
        path = root / TRANSCRIPT_FILE
        try:
            transcript = path.read_text(encoding="utf-8").strip()
        except FileNotFoundError:
            raise CaptureError(f"{path} is missing (what the take says)", path) from None
        except UnicodeDecodeError:
            raise CaptureError(f"{path} is not UTF-8 text", path) from None
        if not transcript or len(transcript) > MAX_TRANSCRIPT_CHARS:
            raise CaptureError(f"{path} must hold 1-{MAX_TRANSCRIPT_CHARS} characters", path)
        return CaptureTake(root.name, root, videos, audio[0], transcript)
