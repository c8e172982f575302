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
``OpenUtterances`` holds the session's methods for them; ``AvatarSession`` inherits it.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from typing import Any

import numpy as np

from avatar_runtime.errors import ParameterError
from avatar_runtime.session.growing import GrowingClip
from avatar_runtime.session.utterance import (
    AUDIO_RATE_HZ,
    LEAD_S,
    TRAIL_S,
    Style,
    Timeline,
    Utterance,
    parse_model,
    speak_piece,
    style_keyframes,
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
        # what plays: the parts and the silence of any underrun between them (input late)
        visemes = self.clip.written() if self.clip is not None else np.zeros(0, np.int64)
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
        """More text; speaks the sentences it completes.

        Raises:
            ParameterError: the utterance was interrupted, or ended by itself after waiting
                ``growing.OPEN_TIMEOUT_S`` for text.
        """
        async with self.lock:
            if self.stopped:
                raise ParameterError(f"utterance {self.uid} has ended (interrupted, or nothing "
                                     "came for too long); say a new one")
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
                raise ParameterError(f"utterance {self.uid} has ended (interrupted, or nothing "
                                     "came for too long); open a new one")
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


def done_future() -> asyncio.Future:
    """A future that is already done (an utterance with no rest to resolve)."""
    future = asyncio.get_running_loop().create_future()
    future.set_result(None)
    return future


class OpenUtterances:
    """``AvatarSession``'s methods for utterances that grow while they play (module
    docstring): the long text's later sentences, streamed text and live audio."""

    # set by AvatarSession
    engine: Any
    track: Any
    fps: int
    timelines: dict[str, Timeline]
    _feeds: dict[str, Feed]
    _said: dict[str, float]
    _started: dict[str, asyncio.Event]
    _tasks: set[asyncio.Task]
    _reading: bool
    max_duration_s: float
    # and its _check_open(), _keep(uid, timeline) and _start()

    async def _begin_growing(self, utt: Utterance, pieces: list[str], z: np.ndarray,
                             said: float) -> tuple[str, asyncio.Future]:
        """Long text (``pieces``, split up front) or an open one (``utt.more``)."""
        uid = uuid.uuid4().hex[:12]
        feed = TextFeed(self, uid, z, utt)
        self._said[uid] = said
        self._feeds[uid] = feed  # interruptible from here on
        try:
            if utt.more:
                await feed.push(utt.text or "")
                return uid, done_future()
            await feed.speak(pieces[:1])
        except BaseException:
            self._feeds.pop(uid, None)
            feed.cancel()
            raise
        task = asyncio.ensure_future(self._rest_of(uid, feed, pieces[1:]))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return uid, task

    async def _rest_of(self, uid: str, feed: TextFeed, pieces: list[str]) -> None:
        """A long text's later sentences; the utterance ends after them (or after what was
        spoken before an error or an interrupt)."""
        try:
            if self._reading:  # synthesized after the first frame, never competing with it
                await self.wait_started(uid, FIRST_FRAME_WAIT_S)
            await feed.speak(pieces)
        finally:
            self._feeds.pop(uid, None)
            self._keep(uid, feed.finish())

    async def append(self, utterance_id: str, text: str) -> None:
        """More text for an open utterance (``say`` with ``more``); speaks what it completes.

        Raises:
            ParameterError: no open text utterance ``utterance_id``.
            TextError / TTSError: as ``say`` (the utterance stays open).
        """
        feed = self._feed(utterance_id, TextFeed)
        if not feed.utt.more:
            raise ParameterError(f"utterance {utterance_id!r} is not open for more text")
        await feed.push(text)

    async def open_audio(self, fmt: str = "pcm_s16le", sample_rate_hz: int = 16000, *,
                         style: Any = None) -> str:
        """Open a live-audio utterance; feed it with ``feed_audio`` and close it with ``end``.
        The face follows the audio with at most ``speech.live.MAX_LAG_S`` of lookahead.

        Raises:
            AudioError: an unknown format or rate.
            RecognizerUnavailableError: no PocketSphinx.
        """
        self._check_open()
        z = style_keyframes(self.engine, parse_model(Style, style, "style"))[0][-1] \
            if style is not None else self.track.style
        uid = uuid.uuid4().hex[:12]
        loop = asyncio.get_running_loop()
        self._feeds[uid] = await loop.run_in_executor(None, lambda: AudioFeed(
            self, uid, z, fmt=fmt, sample_rate_hz=sample_rate_hz))
        return uid

    async def feed_audio(self, utterance_id: str, data: bytes) -> None:
        """One chunk of an open live-audio utterance (PCM bytes or one Opus packet)."""
        feed = self._feed(utterance_id, AudioFeed)
        if feed.first_chunk is None:
            feed.first_chunk = self._said[utterance_id] = time.perf_counter()
        await feed.push(data)

    async def end(self, utterance_id: str) -> Timeline:
        """Close an open utterance: it ends after what it has; returns its timeline."""
        self._check_open()
        feed = self._feeds.get(utterance_id)
        if feed is None or (isinstance(feed, TextFeed) and not feed.utt.more):
            raise ParameterError(f"no open utterance {utterance_id[:32]!r}")
        del self._feeds[utterance_id]
        if isinstance(feed, AudioFeed) and feed.first_chunk is None:
            self._said[utterance_id] = time.perf_counter()
        timeline = await feed.end()
        self._keep(utterance_id, timeline)
        return timeline

    def is_open(self, utterance_id: str) -> bool:
        """Whether ``utterance_id`` is open and still takes input."""
        feed = self._feeds.get(utterance_id)
        return feed is not None and not feed.stopped

    def _feed(self, uid: str, kind: type) -> Any:
        self._check_open()
        feed = self._feeds.get(uid)
        if not isinstance(feed, kind):
            what = "text" if kind is TextFeed else "live-audio"
            raise ParameterError(f"no open {what} utterance {uid[:32]!r}")
        return feed

    def _opened(self, uid: str) -> None:
        """A feed queued its utterance: the producer runs if there is a reader."""
        if self._reading:
            self._start()

    async def wait_started(self, uid: str, timeout_s: float) -> None:
        """Until ``uid``'s first frame is out (or ``timeout_s``): a long text's later sentences
        are synthesized after it, so they never delay it."""
        if uid not in self._said:  # out already (its TTFF was taken then)
            return
        event = self._started.setdefault(uid, asyncio.Event())
        try:
            await asyncio.wait_for(event.wait(), timeout_s)
        except TimeoutError:
            self._started.pop(uid, None)
