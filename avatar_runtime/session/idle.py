"""Idle loops: what a listening avatar shows, rendered once per style and shared by its sessions.

An idle (listening) session shows silence in its style: the animation net on the silence viseme
plus the motion bank's blinks and head motion. Rendering that live costs as much as speech. So
each engine keeps, per style, one *loop*: ``LOOP_FRAMES`` frames of idle parameters whose end
runs seamlessly into their start (the ``LOOP_FADE`` frames past the end are cross-faded into the
first ones, with a smoothstep), rendered once in the background (``BACKGROUND`` deadlines on the
scheduler: never before a frame with a real deadline) and then replayed. An idle frame then costs
no rendering at all.

Sessions stay distinct: each plays the loop from its own phase. Until the loop's images are
ready, and during every blend into or out of speech, frames are rendered live from the same
parameters: the cached image of a loop frame is exactly what the live path would draw for it
(same models, same tier), so switching between the two shows no pop (``tests/test_idle.py``
measures the frame-to-frame change at every switch). ``capacity`` loops are kept, least recently
used first out (a loop of 125 256² frames is 33 MB).
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from avatar_runtime.session.scheduler import BACKGROUND
from avatar_runtime.session.track import Clip
from avatar_runtime.text.visemes import SIL

if TYPE_CHECKING:
    from avatar_runtime.session.engine import Engine

LOOP_FRAMES = 125
"""Frames of one loop (5 s at 25 fps)."""
LOOP_FADE = 25
"""Frames past the loop's end cross-faded into its start (1 s), so the seam does not show."""
LOOPS_KEPT = 4
"""Loops kept per engine (least recently used first out)."""


def style_key(z_style: np.ndarray) -> bytes:
    """The cache key of a style: its ``z_style`` rounded to 1e-4 (map points and presets that
    decode to the same vector share a loop)."""
    q = np.round(np.asarray(z_style, np.float64) * 1e4).astype(np.int64)
    return hashlib.sha256(q.tobytes()).digest()[:16]


def seamless(params: np.ndarray, frames: int, fade: int) -> np.ndarray:
    """``frames`` loop frames from ``frames + fade`` parameters: the first ``fade`` are blended
    from the frames that follow the end (weight 1 at the seam) into their own, so the last frame
    runs into the first as frame ``frames - 1`` into ``frames`` would."""
    if len(params) < frames + fade:
        raise ValueError(f"a loop of {frames} + {fade} frames needs that many parameters")
    out = params[:frames].copy()
    k = np.arange(fade, dtype=np.float32)
    w = (k + 1) / (fade + 1)
    w = (w * w * (3.0 - 2.0 * w))[:, None]
    out[:fade] = (1.0 - w) * params[frames:frames + fade] + w * params[:fade]
    return out


@dataclass
class IdleLoop:
    """One style's loop: (L, 518) parameters and, once rendered, their (L, H, W, 4) images."""

    key: bytes
    params: np.ndarray
    images: np.ndarray | None = None
    done: int = 0
    """Frames rendered so far."""
    failed: BaseException | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def ready(self) -> bool:
        return self.images is not None and self.done == len(self.params)

    def image(self, i: int) -> np.ndarray | None:
        """The cached image of frame ``i`` (mod the length), or None while not rendered."""
        return self.images[i % len(self.params)] if self.ready else None  # type: ignore[index]

    def clip(self, phase: int, frames: int) -> LoopClip:
        return LoopClip(self, phase % len(self.params), frames)


class LoopClip:
    """A ``Clip`` look-alike for ``Track``: ``frames`` frames of the loop from ``phase``."""

    def __init__(self, loop: IdleLoop, phase: int, frames: int) -> None:
        self.loop, self.phase, self.frames = loop, phase, frames
        self.visemes = np.broadcast_to(np.int64(SIL), (frames,))

    def __len__(self) -> int:
        return self.frames

    def frame(self, animator: object, t: int) -> np.ndarray:
        p = self.loop.params
        return p[(self.phase + t) % len(p)]

    def image(self, t: int) -> np.ndarray | None:
        return self.loop.image(self.phase + t)


class IdleLoops:
    """An engine's idle loops (module docstring); thread-safe.

    Args:
        engine: whose animation models make the parameters and whose scheduler renders them.
        frames, fade, capacity: ``LOOP_FRAMES``, ``LOOP_FADE``, ``LOOPS_KEPT``.
    """

    def __init__(self, engine: Engine, *, frames: int = LOOP_FRAMES, fade: int = LOOP_FADE,
                 capacity: int = LOOPS_KEPT) -> None:
        self.engine, self.frames, self.fade, self.capacity = engine, frames, fade, capacity
        self._loops: OrderedDict[bytes, IdleLoop] = OrderedDict()
        self._lock = threading.Lock()
        self.enabled = True
        """False: ``get`` returns None and idle renders live (the benchmark's baseline)."""

    def get(self, z_style: np.ndarray) -> IdleLoop | None:
        """The loop of ``z_style``, made (and its rendering queued) on first use."""
        if not self.enabled:
            return None
        key = style_key(z_style)
        with self._lock:
            loop = self._loops.get(key)
            if loop is not None and loop.failed is not None:
                del self._loops[key]  # its rendering failed (a fault, a closed engine): retry
                loop = None
            if loop is not None:
                self._loops.move_to_end(key)
                return loop
        loop = IdleLoop(key, self._params(z_style, key))
        with self._lock:
            if key in self._loops:  # made by another thread meanwhile
                return self._loops[key]
            self._loops[key] = loop
            while len(self._loops) > self.capacity:
                self._loops.popitem(last=False)
        self._render(loop)
        return loop

    def _params(self, z_style: np.ndarray, key: bytes) -> np.ndarray:
        e, n = self.engine, self.frames + self.fade
        rng = np.random.default_rng(int.from_bytes(key[:8], "little"))
        style = np.asarray(z_style, np.float32)[None]
        motion = None if e.motion is None else e.motion.latents(style[0], n, rng)
        clip = Clip(np.full(n, SIL, np.int64), style, np.ones((1, n), np.float32), motion)
        params = np.concatenate([clip.chunk(e.animator, c) for c in range(-(-n // 25))])
        return seamless(params[:n], self.frames, self.fade)

    def _render(self, loop: IdleLoop) -> None:
        """Queue every frame of the loop as background work, one frame a job."""
        h, w = self.engine.size
        loop.images = np.zeros((len(loop.params), h, w, 4), np.uint8)

        def store(i: int, fut) -> None:
            exc = RuntimeError("cancelled") if fut.cancelled() else fut.exception()
            with loop._lock:
                if exc is not None:
                    loop.failed = exc
                    return
                loop.images[i] = fut.result()[0]  # type: ignore[index]
                loop.done += 1
                if loop.done == len(loop.params):  # shown as they are: nobody may write them
                    loop.images.setflags(write=False)  # type: ignore[union-attr]

        for i in range(len(loop.params)):
            try:
                fut = self.engine.submit(loop.params[i:i + 1], BACKGROUND)
            except RuntimeError as exc:  # the scheduler closed
                loop.failed = exc
                return
            fut.add_done_callback(lambda f, i=i: store(i, f))

    def ready(self) -> int:
        """Loops whose images are all rendered."""
        with self._lock:
            return sum(1 for loop in self._loops.values() if loop.ready)

    def wait(self, z_style: np.ndarray, timeout: float = 60.0) -> bool:
        """Block until the loop of ``z_style`` is rendered (benchmarks, tests)."""
        loop = self.get(z_style)
        end = time.monotonic() + timeout
        while loop is not None and not loop.ready and loop.failed is None:
            if time.monotonic() > end:
                return False
            time.sleep(0.01)
        return loop is not None and loop.ready

    def clear(self) -> None:
        with self._lock:
            self._loops.clear()
