"""What ``AvatarSession.frames()`` yields: video frames, audio chunks and events, and the bounded
queue they wait in.

Every item carries ``pts``: the index of the 25 fps frame slot it belongs to, counted from the
session's first frame (``pts / fps`` seconds). An audio chunk with pts k plays during video
frame k, so audio and mouth line up by construction.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

EventKind = Literal["started", "ended", "interrupted"]


@dataclass(frozen=True, slots=True)
class VideoFrame:
    """One rendered frame.

    Attributes:
        pts: frame slot index.
        rgba: (H, W, 4) uint8, straight alpha; the alpha channel is the matte.
        utterance_id: the utterance this frame shows, None when idle.
        params: (518,) the animation parameters ``[x_mouth | x_eyes | x_pose]`` it was made from.
        viseme: the viseme ID of this frame (0, silence, when idle).
        repeated: True when the pipeline ran late and this slot repeats the previous image.
        cached: True when the image is the style's idle loop's, not rendered for this frame.
    """

    pts: int
    rgba: np.ndarray
    utterance_id: str | None
    params: np.ndarray
    viseme: int
    repeated: bool = False
    cached: bool = False

    @property
    def matte(self) -> np.ndarray:
        """(H, W) uint8 alpha."""
        return self.rgba[..., 3]


@dataclass(frozen=True, slots=True)
class AudioChunk:
    """TTS audio that plays during frame slot ``pts``: int16 mono PCM."""

    pts: int
    pcm: np.ndarray
    sample_rate_hz: int
    utterance_id: str


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happens at frame slot ``pts``: an utterance ``started``, ``ended`` or was
    ``interrupted``; ``info`` holds extra numbers (e.g. ``ttff_ms`` on started)."""

    kind: EventKind
    utterance_id: str
    pts: int
    info: dict[str, Any] = field(default_factory=dict)


Frame = VideoFrame | AudioChunk | Event


MAX_BACKLOG = 3000
"""Most items (audio chunks and events) that may wait for a reader: two minutes of frames."""


class FrameQueue:
    """The session's outbound queue: at most ``max_video`` video frames wait; when a slow reader
    lets it fill, the oldest video frame is dropped (``dropped`` counts them). Audio and events
    are never dropped, so a reader that stops reading altogether is an error once
    ``max_backlog`` items wait (``put`` raises). ``close()`` ends the reader's iteration after
    what is queued."""

    def __init__(self, max_video: int, max_backlog: int = MAX_BACKLOG) -> None:
        self.max_video = max_video
        self.max_backlog = max_backlog
        self._items: deque[Frame] = deque()
        self._video = 0
        self._ready = asyncio.Event()
        self._room = asyncio.Event()
        self._room.set()
        self._closed = False
        self.dropped = 0

    def put(self, item: Frame) -> None:
        """Queue ``item`` (see the class docstring).

        Raises:
            AvatarError: ``max_backlog`` items are already waiting for the reader.
        """
        if self._closed:
            return
        if len(self._items) >= self.max_backlog:
            from avatar_runtime.errors import AvatarError

            raise AvatarError(f"the reader fell {len(self._items)} items behind; the session "
                              "stops rather than hold more")
        if isinstance(item, VideoFrame):
            if self._video >= self.max_video:
                for i, old in enumerate(self._items):
                    if isinstance(old, VideoFrame):
                        del self._items[i]
                        self._video -= 1
                        self.dropped += 1
                        break
            self._video += 1
            if self._video >= self.max_video:
                self._room.clear()
        self._items.append(item)
        self._ready.set()

    def __len__(self) -> int:
        return len(self._items)

    @property
    def video_waiting(self) -> int:
        return self._video

    async def get(self) -> Frame | None:
        """The next item, or None once closed and empty."""
        while not self._items:
            if self._closed:
                return None
            self._ready.clear()
            await self._ready.wait()
        item = self._items.popleft()
        if isinstance(item, VideoFrame):
            self._video -= 1
            if self._video < self.max_video:
                self._room.set()
        return item

    async def wait_for_room(self) -> None:
        """Wait until fewer than ``max_video`` video frames wait (or the queue is closed)."""
        await self._room.wait()

    def close(self) -> None:
        self._closed = True
        self._ready.set()
        self._room.set()
