"""``Track``: a session's animation timeline, frame by frame: idle, utterances, blends, interrupts.

Synchronous and deterministic (seeded), so it is tested on the parameters alone, without GL or a
clock. The timeline is a chain of segments:

* an *utterance* segment plays its ``Clip`` (visemes, keyframed styles, replayed motion) for
  exactly its frames, then the next queued utterance starts, or idle;
* an *idle* segment is a long stretch of silence in the current style, with the motion bank's
  blinks and head motion (``IDLE_FRAMES``; a new one follows when it runs out). Given the
  engine's ``IdleLoops``, idle plays the style's shared loop from the session's own phase, and
  its frames carry the loop's cached image (``TrackFrame.image``) once it is rendered, except
  while a blend runs: then the frame is a mix that must be rendered.

At every switch the new segment is blended in over ``BLEND_FRAMES`` with a smoothstep: from the
old segment as it goes on when that is idle (so speech starts with the eyes and head still
moving), and from the last frame shown when it is an utterance that ended or was interrupted, or
when a blend is still running (so an open mouth closes instead of snapping shut). Parameters are
computed a chunk at a time (``Animator.frames``), which equals the whole-utterance result.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from avatar_runtime.animation.animator import Animator, Motion
from avatar_runtime.animation.motion import MotionBank
from avatar_runtime.errors import ParameterError
from avatar_runtime.session.growing import GrowingClip
from avatar_runtime.session.utterance import Timeline
from avatar_runtime.text.visemes import SIL

BLEND_FRAMES = 6
"""Frames over which a new segment fades in (240 ms at 25 fps)."""
IDLE_FRAMES = 3000
"""Frames of one idle segment (2 minutes)."""
CHUNK = 25
"""Frames computed per animation call."""


@dataclass
class Clip:
    """What one segment animates: visemes (T,), keyframed styles and the replayed motion.

    ``styles`` (K, 128) with ``weights`` (K, T) summing to 1 per frame; K = 1 for one style.
    """

    visemes: np.ndarray
    styles: np.ndarray
    weights: np.ndarray
    motion: Motion | None = None
    _cache: dict[int, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.visemes)

    def chunk(self, animator: Animator, c: int) -> np.ndarray:
        """Parameters of frames ``[c * CHUNK, (c + 1) * CHUNK)`` (cached)."""
        out = self._cache.get(c)
        if out is None:
            t0, t1 = c * CHUNK, min((c + 1) * CHUNK, len(self))
            w = self.weights[:, t0:t1]
            out = np.zeros((t1 - t0, 518), np.float32)
            for k in np.flatnonzero(w.max(axis=1) > 0):
                out += w[k][:, None] * animator.frames(self.visemes, self.styles[k], t0, t1,
                                                       self.motion)
            self._cache = {c: out} | {k: v for k, v in self._cache.items() if k >= c - 1}
        return out

    def frame(self, animator: Animator, t: int) -> np.ndarray:
        return self.chunk(animator, t // CHUNK)[t % CHUNK]


def keyframe_weights(times_s: list[float], frames: int, fps: int) -> np.ndarray:
    """(K, frames) linear blend weights of keyframes at ``times_s`` (held outside them)."""
    t = np.arange(frames) / fps
    k = len(times_s)
    if k == 1:
        return np.ones((1, frames), np.float32)
    eye = np.eye(k)
    return np.stack([np.interp(t, times_s, eye[i]) for i in range(k)]).astype(np.float32)


@dataclass
class Segment:
    kind: str  # "idle" | "utterance"
    clip: Clip
    start: int
    uid: str | None = None
    timeline: Timeline | None = None

    @property
    def stop(self) -> int:
        return self.start + len(self.clip)


@dataclass
class TrackFrame:
    """One frame of the track: its parameters and what is playing."""

    index: int
    params: np.ndarray
    uid: str | None
    viseme: int
    audio: np.ndarray | None = None
    """The TTS samples that play during this frame (int16 mono), if any."""
    audio_rate: int = 0
    """Their sample rate."""
    events: list[tuple[str, str]] = field(default_factory=list)
    """(kind, utterance id) that happen at this frame: started, ended, interrupted."""
    image: np.ndarray | None = None
    """The frame's image when it is already rendered (an idle loop's), else None."""


class Track:
    """A session's timeline (module docstring).

    Args:
        animator: the bundle's animation models.
        z_style: the style idle starts in.
        motion: the motion bank, or None (the head then moves only as the net predicts).
        seed: seeds the motion chain.
        loops: the engine's ``IdleLoops`` (None: idle is animated and rendered per session).

    It starts idle; ``play_now`` starts an utterance at once instead, with no blend (an offline
    render).
    """

    def __init__(self, animator: Animator, z_style: np.ndarray, *, motion: MotionBank | None,
                 seed: int = 0, fps: int = 25, loops: Any = None) -> None:
        self.animator, self.motion, self.fps, self.loops = animator, motion, fps, loops
        self.rng = np.random.default_rng(seed)
        self.style = np.asarray(z_style, np.float32)
        self.cursor = 0
        self.queue: deque[Segment] = deque()
        self._lock = threading.Lock()
        self.current = self._idle(0)
        self.prev: Segment | None = None
        self.blend_start = -BLEND_FRAMES
        self.last: np.ndarray | None = None
        self._pending: list[tuple[str, str]] = []

    def clip(self, visemes: np.ndarray, styles: np.ndarray, times_s: list[float]) -> Clip:
        """A clip of ``visemes`` in keyframed ``styles`` with fresh motion from the bank."""
        frames = len(visemes)
        motion = None
        if self.motion is not None:
            motion = self.motion.latents(styles[0], frames, self.rng)
        weights = keyframe_weights(times_s, frames, self.fps)
        return Clip(np.asarray(visemes, np.int64), np.asarray(styles, np.float32), weights, motion)

    def _idle(self, start: int) -> Segment:
        loop = None if self.loops is None else self.loops.get(self.style)
        if loop is not None:
            return Segment("idle", loop.clip(int(self.rng.integers(len(loop.params))),
                                             IDLE_FRAMES), start)
        clip = self.clip(np.full(IDLE_FRAMES, SIL, np.int64), self.style[None], [0.0])
        return Segment("idle", clip, start)

    def enqueue(self, uid: str, timeline: Timeline, styles: np.ndarray,
                times_s: list[float]) -> None:
        """Queue an utterance; it starts when the one playing ends (at once from idle)."""
        with self._lock:
            self.queue.append(self._utterance(uid, timeline, styles, times_s))

    def _utterance(self, uid: str, timeline: Timeline, styles: np.ndarray,
                   times_s: list[float]) -> Segment:
        """An utterance segment (under the lock: the motion chain draws from ``rng``)."""
        if len(timeline.visemes) == 0:
            raise ParameterError("an utterance needs at least one frame")
        clip = self.clip(timeline.visemes, styles, times_s)
        return Segment("utterance", clip, -1, uid, timeline)

    def open(self, uid: str, z_style: np.ndarray, *, rate_hz: int, max_frames: int,
             first: np.ndarray, pcm: np.ndarray | None = None) -> GrowingClip:
        """Queue an utterance that grows while it plays (``GrowingClip``), starting with the
        part ``first`` (visemes) and its ``pcm``; returns the clip to append to."""
        with self._lock:
            draw = None
            if self.motion is not None:
                bank, rng = self.motion, np.random.default_rng(int(self.rng.integers(2**31)))
                draw = lambda n: bank.latents(z_style, n, rng)  # noqa: E731 (blocks, on demand)
            clip = GrowingClip(self.animator, z_style, draw, fps=self.fps, rate_hz=rate_hz,
                               max_frames=max_frames)
            clip.append(first, pcm)
            self.queue.append(Segment("utterance", clip, -1, uid))
            return clip

    def starving(self) -> tuple[GrowingClip, int] | None:
        """(the open clip, the frames it needs) when the next frame would read past its known
        end: the session waits for its data rather than play silence at once."""
        with self._lock:
            cur = self.current
            if cur.kind == "utterance" and isinstance(cur.clip, GrowingClip) \
                    and not cur.clip.final and self.cursor - cur.start >= cur.clip.write:
                return cur.clip, self.cursor - cur.start + 1
            return None

    def play_now(self, uid: str, timeline: Timeline, styles: np.ndarray,
                 times_s: list[float]) -> None:
        """Start an utterance at the next frame with no blend (an offline render's first)."""
        with self._lock:
            self._switch(self._utterance(uid, timeline, styles, times_s), hold=True)
            self.blend_start = -BLEND_FRAMES
            self._pending.append(("started", uid))

    def set_style(self, z_style: np.ndarray) -> None:
        """The session's style: idle is in it (at once, blended, when idle; after the utterance
        playing otherwise), and so are utterances queued later without a style of their own."""
        with self._lock:
            self.style = np.asarray(z_style, np.float32)
            if self.current.kind == "idle":
                self._switch(self._idle(self.cursor), hold=self._blending)

    def interrupt(self, uid: str | None = None) -> list[str]:
        """Stop ``uid`` (None: the one playing and every queued one); returns the ids stopped.
        The one playing stops at the next frame and idle fades in."""
        with self._lock:
            gone = [s for s in self.queue if uid is None or s.uid == uid]
            self.queue = deque(s for s in self.queue if not (uid is None or s.uid == uid))
            cur = self.current
            if cur.kind == "utterance" and (uid is None or cur.uid == uid):
                gone.insert(0, cur)
                self._switch(self._idle(self.cursor), hold=True)
            for seg in gone:
                if isinstance(seg.clip, GrowingClip):
                    seg.clip.finish()  # its feeder stops
            stopped = [seg.uid for seg in gone]
            self._pending += [("interrupted", u) for u in stopped if u is not None]
            return [u for u in stopped if u is not None]

    @property
    def busy(self) -> bool:
        """Whether an utterance is playing or queued."""
        with self._lock:
            return self.current.kind == "utterance" or bool(self.queue)

    @property
    def _blending(self) -> bool:
        """A blend is still running: a new switch must start from what is shown, not from the
        segment being blended in."""
        return self.cursor - self.blend_start < BLEND_FRAMES

    def _switch(self, seg: Segment, *, hold: bool) -> None:
        seg.start = self.cursor
        self.prev = None if hold else self.current
        self.current = seg
        self.blend_start = self.cursor

    def _next_segment(self, events: list[tuple[str, str]]) -> None:
        cur, f = self.current, self.cursor
        if cur.kind == "utterance" and f >= cur.stop:
            events.append(("ended", cur.uid or ""))
        if cur.kind == "idle" and self.queue or f >= cur.stop:
            nxt = self.queue.popleft() if self.queue else self._idle(f)
            self._switch(nxt, hold=cur.kind == "utterance" or f >= cur.stop or self._blending)
            if nxt.kind == "utterance":
                events.append(("started", nxt.uid or ""))

    def advance(self, n: int) -> list[TrackFrame]:
        """The next ``n`` frames."""
        out = []
        with self._lock:
            for _ in range(n):
                events, self._pending = self._pending, []
                self._next_segment(events)
                cur, f = self.current, self.cursor
                local = f - cur.start
                value = cur.clip.frame(self.animator, local)
                k = f - self.blend_start
                image = None
                if k < BLEND_FRAMES:
                    w = _smoothstep((k + 1) / (BLEND_FRAMES + 1))
                    prev = self.prev
                    if prev is not None and prev.start <= f < prev.stop:
                        before = prev.clip.frame(self.animator, f - prev.start)
                    else:
                        before = self.last if self.last is not None else value
                    value = (1.0 - w) * before + w * value
                elif cur.kind == "idle" and hasattr(cur.clip, "image"):
                    image = cur.clip.image(local)
                self.last = value
                uid = cur.uid if cur.kind == "utterance" else None
                audio = self._audio(cur, local) if uid is not None else None
                rate = audio[1] if audio is not None else 0
                out.append(TrackFrame(f, value, uid, int(cur.clip.visemes[local]),
                                      None if audio is None else audio[0], rate, events, image))
                self.cursor += 1
        return out

    def _audio(self, seg: Segment, local: int) -> tuple[np.ndarray, int] | None:
        """(samples, rate) of the utterance's audio during frame ``local``, or None without
        audio. Every frame of the utterance gets its ``rate / fps`` samples: the lead and trail
        slots carry silence and the last chunk of speech is padded with it."""
        if isinstance(seg.clip, GrowingClip):
            a = seg.clip.audio(local)
            return None if a is None else (a, seg.clip.rate_hz)
        tl = seg.timeline
        if tl is None or tl.speech is None:
            return None
        pcm, sr, j = tl.speech.pcm, tl.speech.sample_rate_hz, local - tl.speech_start
        a, b = round(j * sr / tl.fps), round((j + 1) * sr / tl.fps)
        if 0 <= a and b <= len(pcm):
            return pcm[a:b], sr
        out = np.zeros(b - a, np.int16)
        lo, hi = max(a, 0), min(b, len(pcm))
        if hi > lo:
            out[lo - a:hi - a] = pcm[lo:hi]
        return out, sr


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)
