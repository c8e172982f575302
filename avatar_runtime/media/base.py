"""The writer base class and the straight-alpha compositing the writers share.

``FrameWriter`` owns what every output kind does alike: frame and audio validation, the frame
size fixed by the first frame, counters, and the close / abort life cycle behind the context
manager. The kinds themselves live in ``writers.py``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from types import TracebackType

import numpy as np

from avatar_runtime.errors import ParameterError


def composite_over(rgba: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """Lays straight-alpha RGBA over a solid colour: ``rgb * a + colour * (1 - a)``, rounded.

    Args:
        rgba: uint8 (..., 4), straight alpha.
        colour: the background as an (r, g, b) of ints in 0..255.

    Returns:
        uint8 (..., 3).

    Raises:
        ParameterError: not uint8 RGBA, or a colour that is not three ints in 0..255.
    """
    rgba = np.asarray(rgba)
    if rgba.dtype != np.uint8 or rgba.ndim < 1 or rgba.shape[-1] != 4:
        raise ParameterError(f"composite_over takes uint8 (..., 4) RGBA, got {rgba.shape} "
                             f"{rgba.dtype}")
    bg = check_colour(colour)
    a = rgba[..., 3:].astype(np.uint32)
    # Integer blend with round-half-up: exact at a = 0 and a = 255, no float temporaries.
    out = rgba[..., :3] * a + bg * (255 - a) + 127
    return (out // 255).astype(np.uint8)


def check_colour(colour: tuple[int, int, int]) -> np.ndarray:
    """``colour`` as a uint32 (3,) array; ParameterError unless it is three ints in 0..255."""
    c = np.asarray(colour)
    if c.shape != (3,) or c.dtype.kind not in "iu" or c.min() < 0 or c.max() > 255:
        raise ParameterError(f"a background colour is three ints in 0..255, got {colour!r}")
    return c.astype(np.uint32)


class FrameWriter(ABC):
    """Writes RGBA frames (and optionally mono PCM) to one output; use it as a context manager.

    Leaving the ``with`` normally closes the writer (flushes the encoders, writes the file);
    leaving it on an exception aborts it and removes what it wrote. Build one with
    :func:`open_writer`.

    Attributes:
        path: the output file or directory.
        kind: ``"webm"``, ``"mp4"`` or ``"png"``.
        fps: frames per second (an int).
        size: ``(width, height)``; ``None`` until the first frame when it was not given.
        frames_written: frames accepted so far.
        audio_samples_written: PCM samples accepted so far (at ``audio_rate_hz``).
    """

    def __init__(self, path: Path, kind: str, fps: int, size: tuple[int, int] | None,
                 audio_rate_hz: int | None) -> None:
        self.path, self.kind, self.fps, self.size = path, kind, fps, size
        self.audio_rate_hz = audio_rate_hz
        self.frames_written = 0
        self.audio_samples_written = 0
        self.closed = False

    def write(self, frames: np.ndarray) -> None:
        """Appends one uint8 (H, W, 4) RGBA frame or a batch (N, H, W, 4).

        Raises:
            ParameterError: wrong dtype/shape, odd sides, a size other than the first frame's,
                or a closed writer.
        """
        batch = self._check_frames(frames)
        self._write_frames(batch)
        self.frames_written += len(batch)

    def write_audio(self, pcm: np.ndarray) -> None:
        """Appends int16 mono PCM at ``audio_rate_hz``: the whole track at once or in chunks.

        Raises:
            ParameterError: not 1-D int16, no ``audio_rate_hz`` given at open, or closed.
        """
        self._check_open()
        if self.audio_rate_hz is None:
            raise ParameterError(f"{self.path}: open the writer with audio_rate_hz to write audio")
        pcm = np.asarray(pcm)
        if pcm.dtype != np.int16 or pcm.ndim != 1:
            raise ParameterError(f"audio is 1-D int16 mono PCM, got {pcm.shape} {pcm.dtype}")
        if len(pcm):
            self._write_audio(np.ascontiguousarray(pcm))
            self.audio_samples_written += len(pcm)

    def close(self) -> None:
        """Flushes and finishes the output; a second call does nothing.

        Raises:
            ParameterError: no frame was written (the partial output is removed).
        """
        if self.closed:
            return
        if self.frames_written == 0:
            self.abort()
            raise ParameterError(f"{self.path}: no frames were written")
        try:
            self._finish()
        except BaseException:
            self.abort()
            raise
        self.closed = True

    def abort(self) -> None:
        """Stops without finishing and removes what this writer wrote."""
        if not self.closed:
            self.closed = True
            self._discard()

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({str(self.path)!r}, kind={self.kind!r}, "
                f"frames_written={self.frames_written})")

    def _check_open(self) -> None:
        if self.closed:
            raise ParameterError(f"{self.path}: the writer is closed")

    def _check_frames(self, frames: np.ndarray) -> np.ndarray:
        self._check_open()
        batch = np.asarray(frames)
        if batch.ndim == 3:
            batch = batch[None]
        if batch.dtype != np.uint8 or batch.ndim != 4 or batch.shape[3] != 4:
            raise ParameterError(f"frames are uint8 (H, W, 4) or (N, H, W, 4) RGBA, got "
                                 f"{np.shape(frames)} {batch.dtype}")
        size = (batch.shape[2], batch.shape[1])
        if self.size is None:
            if size[0] % 2 or size[1] % 2 or 0 in size:
                raise ParameterError(f"frame sides must be even and > 0 (4:2:0 video), got "
                                     f"{size[0]}x{size[1]}")
            self.size = size
            self._start_video()
        elif size != self.size:
            raise ParameterError(f"frames are {size[0]}x{size[1]} but this writer's are "
                                 f"{self.size[0]}x{self.size[1]}")
        return batch

    # Subclass hooks.
    def _start_video(self) -> None:  # noqa: B027 (optional hook: PNGs need no set-up)
        """Called once, when the frame size becomes known."""

    @abstractmethod
    def _write_frames(self, batch: np.ndarray) -> None:
        """Encode or store a checked (N, H, W, 4) uint8 batch."""

    @abstractmethod
    def _write_audio(self, pcm: np.ndarray) -> None:
        """Encode or store checked int16 mono samples."""

    @abstractmethod
    def _finish(self) -> None:
        """Flush and put the output in place (a clean close)."""

    @abstractmethod
    def _discard(self) -> None:
        """Remove what was written (an abort)."""
