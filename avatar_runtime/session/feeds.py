"""Open utterances: the input side of a ``GrowingClip`` (long text, streamed text, live audio).

A feed turns what a client sends into parts of one utterance and appends them to its clip, which
the session's ``Track`` plays meanwhile. The clip is made at the first part, so the utterance
starts (its ``started`` event, its first frame) as soon as there is something to say:

* ``TextFeed``: sentences, from a long text split up front or from chunks streamed in
  (``SentenceBuffer``), each spoken by the TTS engine (or animated in silence) in a worker
  thread, in order;
* ``AudioFeed``: live audio (PCM or Opus), aligned as it comes (``speech.live``); the frames it
  commits carry the user's own audio, resampled to ``AUDIO_RATE_HZ``.

``end`` appends the trail silence, closes the clip and returns the utterance's ``Timeline``
(every viseme frame, for the reply). Calls on one feed are serialised by its lock.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np

from avatar_runtime.errors import ParameterError
from avatar_runtime.session.growing import GrowingClip
from avatar_runtime.session.utterance import (
    AUDIO_RATE_HZ,
    LEAD_S,
    TRAIL_S,
    Timeline,
    Utterance,
    speak_piece,
)
from avatar_runtime.text.frames import frame_count
from avatar_runtime.text.sentences import SentenceBuffer
from avatar_runtime.text.visemes import SIL

FIRST_FRAME_WAIT_S = 0.5
"""A long text's second sentence is synthesized once its first frame is out (or after this):
the synthesis would otherwise take the cores the first frame renders on."""
MAX_OPEN_S = 1800.0
"""The longest an open or long utterance may grow (30 minutes)."""


class Feed:
    """An open utterance (module docstring); ``session`` is the ``AvatarSession``."""

    def __init__(self, session: Any, uid: str, z_style: np.ndarray, *, rate_hz: int,
                 lead: bool) -> None:
        self.session, self.uid, self.z, self.rate_hz = session, uid, z_style, rate_hz
        self.clip: GrowingClip | None = None
        self.parts: list[np.ndarray] = []
        self.lock = asyncio.Lock()
        self._lead = frame_count(LEAD_S, session.fps) if lead else 0
        self.text: list[str] = []
        self.alignment: str | None = None
        self._cancelled = False

    @property
    def stopped(self) -> bool:
        """Interrupted: cancelled, or its clip closed under it."""
        return self._cancelled or (self.clip is not None and self.clip.final)

    def cancel(self) -> None:
        """Interrupted before or while it plays: nothing more is queued."""
        self._cancelled = True
        if self.clip is not None:
            self.clip.finish()

    def add(self, visemes: np.ndarray, pcm: np.ndarray | None) -> None:
        """Append one part (the first makes the clip and queues the utterance)."""
        if len(visemes) == 0 or self._cancelled:
            return
        spf = self.rate_hz // self.session.fps
        if self.clip is None and self._lead:
            visemes = np.concatenate([np.full(self._lead, SIL, np.int64), visemes])
            if pcm is not None:
                pcm = np.concatenate([np.zeros(self._lead * spf, np.int16), pcm])
        if self.clip is None:
            track = self.session.track
            self.clip = track.open(self.uid, self.z, rate_hz=self.rate_hz, first=visemes,
                                   pcm=pcm, max_frames=round(MAX_OPEN_S * self.session.fps))
            self.session._opened(self.uid)
        else:
            self.clip.append(visemes, pcm)
        self.parts.append(np.asarray(visemes, np.int64))
        self.session.fed.set()

    def finish(self) -> Timeline:
        """Trail silence, close the clip; the utterance's timeline."""
        trail = np.full(frame_count(TRAIL_S, self.session.fps), SIL, np.int64)
        spf = self.rate_hz // self.session.fps
        if not self.stopped:  # (nothing said at all: the utterance is this moment of silence)
            self.add(trail, np.zeros(len(trail) * spf, np.int16) if self.rate_hz else None)
            assert self.clip is not None
            self.clip.finish()
        if self.clip is not None:
            self.session.underruns += self.clip.underruns
        self.session.fed.set()
        visemes = np.concatenate(self.parts) if self.parts else np.zeros(0, np.int64)
        return Timeline(visemes, self._lead, self.session.fps, None, " ".join(self.text),
                        self.alignment)


class TextFeed(Feed):
    """Sentences of text, spoken one after another."""

    def __init__(self, session: Any, uid: str, z_style: np.ndarray, utt: Utterance) -> None:
        engine = session.engine
        self.tts = engine.tts if utt.spoken else None
        super().__init__(session, uid, z_style, rate_hz=AUDIO_RATE_HZ if self.tts else 0,
                         lead=True)
        self.utt = utt
        self.buffer = SentenceBuffer(max_chars=engine.frontend.max_chars)

    async def speak(self, pieces: list[str]) -> None:
        """Speak ``pieces`` in order (stops when interrupted)."""
        loop = asyncio.get_running_loop()
        engine = self.session.engine
        for piece in pieces:
            if self.stopped:
                return
            visemes, pcm = await loop.run_in_executor(None, lambda p=piece: speak_piece(
                p, self.utt, engine.frontend, self.tts,
                max_duration_s=self.session.max_duration_s))
            if self.stopped:
                return
            first = self.clip is None
            self.add(visemes, pcm)
            self.text.append(piece)
            if first and len(pieces) > 1 and self.session._reading:  # (streamed text)
                await self.session.wait_started(self.uid, FIRST_FRAME_WAIT_S)

    async def push(self, text: str) -> None:
        """More text; speaks the sentences it completes."""
        async with self.lock:
            await self.speak(self.buffer.push(text))

    async def end(self) -> Timeline:
        async with self.lock:
            await self.speak(self.buffer.flush())
            return self.finish()


class AudioFeed(Feed):
    """Live audio, aligned as it arrives (``speech.live``).

    Frame ``k`` plays samples ``[k * spf, (k + 1) * spf)`` of the session-rate stream. The
    aligner commits frames on a worker thread (``push``) or on the event loop (``force``, when
    the renderer cannot wait); ``_take`` appends them in commit order with their samples, and
    samples still inside the resampler when their frame is taken are silence there and dropped
    when they come, so sound and mouth never drift.
    """

    def __init__(self, session: Any, uid: str, z_style: np.ndarray, *, fmt: str,
                 sample_rate_hz: int) -> None:
        from avatar_runtime.speech.live import LiveAligner, LiveAudio

        super().__init__(session, uid, z_style, rate_hz=AUDIO_RATE_HZ, lead=False)
        self.audio = LiveAudio(fmt, sample_rate_hz, AUDIO_RATE_HZ)
        self.aligner = LiveAligner(session.engine.aligner.recognizer, session.fps)
        self.alignment = "live"
        self._pcm = np.zeros(0, np.int16)  # session-rate samples not yet in a part
        self._skip = 0  # samples already played as silence, to drop when they arrive
        self._pcm_lock = threading.Lock()
        self.first_chunk: float | None = None

    def _samples(self, out: np.ndarray) -> None:
        with self._pcm_lock:
            drop = min(self._skip, len(out))
            self._skip -= drop
            self._pcm = np.concatenate([self._pcm, out[drop:]])

    def _take(self) -> None:
        """Append the frames committed so far (on the event loop)."""
        visemes = self.aligner.take()
        if not visemes or self.stopped:
            return
        n = len(visemes) * (self.rate_hz // self.session.fps)
        with self._pcm_lock:
            pcm, self._pcm = self._pcm[:n], self._pcm[n:]
            self._skip += n - len(pcm)
        self.add(np.asarray(visemes, np.int64), pcm)

    def force(self, frames: int) -> None:
        """The renderer needs ``frames`` frames now: commit what the audio reaches."""
        if self.clip is not None and not self.stopped:
            self.aligner.force(frames)
            self._take()

    def add(self, visemes: np.ndarray, pcm: np.ndarray | None) -> None:
        first = self.clip is None
        super().add(visemes, pcm)
        if first and self.clip is not None:
            self.clip.on_starve = self.force

    async def push(self, data: bytes) -> None:
        """One chunk of audio (raises ``AudioError`` for a bad one; the stream goes on)."""
        async with self.lock:
            if self.stopped:
                raise ParameterError("this utterance was interrupted")
            if self.audio.samples > MAX_OPEN_S * self.audio.rate_hz:
                raise ParameterError(f"live audio may last at most {MAX_OPEN_S:g} s")

            def work() -> None:
                p16, out = self.audio.push(data)
                self._samples(out)
                self.aligner.feed(p16)

            await asyncio.get_running_loop().run_in_executor(None, work)
            self._take()

    async def end(self) -> Timeline:
        async with self.lock:
            def work() -> None:
                p16, out = self.audio.flush()
                self._samples(out)
                self.aligner.feed(p16)
                self.aligner.finish()

            if not self.stopped:
                await asyncio.get_running_loop().run_in_executor(None, work)
                self._take()
            else:
                self.aligner.close()
            self.session.forced += self.aligner.forced
            return self.finish()

    def cancel(self) -> None:
        super().cancel()
        self.aligner.close()
