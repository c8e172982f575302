"""``AvatarSession``: utterances in, paced RGBA frames out (the one small async pipeline).

    async with AvatarSession(engine) as session:
        uid = await session.say(Utterance(text="Hello", style="happy"))
        async for item in session.frames():   # VideoFrame | AudioChunk | Event
            ...

One producer task per session runs the frame loop: the ``Track`` says what each frame shows, the
engine renders it on the process's two compute workers (never on the event loop; two batches in
flight, ``PIPELINE_DEPTH``; each frame's deadline is its slot, and the ``FrameScheduler`` serves
the earliest deadline of all sessions first), and the frame is released at its slot on a 25 fps
clock driven by pts: never early. Idle frames whose image the style's idle loop already holds
are not rendered at all. Every slot is released on its clock, never early and never in a burst:
a render not back by its slot repeats the last image there (``VideoFrame.repeated``) while the
animation and the audio move on, and its image is shown when it comes (the next repeat's), so
a slow machine shows fewer fresh images, never a stream behind the clock. Only after the event
loop itself stalls do the slots it missed go out at once. ``realtime=False`` drops the clock:
frames come as fast as they render and the reader is waited for.
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.bundle.loader import Bundle
from avatar_runtime.errors import AvatarError, ParameterError
from avatar_runtime.session.engine import Engine
from avatar_runtime.session.feeds import OpenUtterances, done_future
from avatar_runtime.session.frames import (
    MAX_BACKLOG,
    AudioChunk,
    Event,
    Frame,
    FrameQueue,
    VideoFrame,
)
from avatar_runtime.session.track import Track, TrackFrame
from avatar_runtime.session.utterance import (
    Style,
    Timeline,
    Utterance,
    parse_model,
    resolve_timeline,
    style_keyframes,
)
from avatar_runtime.text.sentences import split_sentences

KEEP_TIMELINES = 64
"""Timelines kept for ``timelines`` (the most recent utterances)."""
PIPELINE_DEPTH = 2
"""Batches in flight: one being refined while the next is decoded and rasterized."""
FEED_MARGIN_S = 0.08
"""An open utterance's next frame is waited for until this long before its slot (its render
time); then it is silence (``GrowingClip``)."""


class AvatarSession(OpenUtterances):
    """One avatar conversation (module docstring).

    Args:
        engine: a shared ``Engine``, or a bundle / bundle path to make one for this session.
        profile: the profile for an engine made here.
        style: the style the session starts in (default: the bundle's default preset).
        realtime: pace frames at 25 fps (False: as fast as possible, waiting for the reader).
        seed: seeds the idle and speech motion; None: random.
        max_video_queue: video frames that may wait for a slow reader before the oldest drops.
        max_duration_s: the longest utterance accepted whole (one sentence of text, audio,
            timings); text of several sentences is spoken sentence by sentence, each under it.
        sentence_by_sentence: speak text of several sentences one sentence at a time, starting
            at the first (False: resolve it whole first, as one utterance under the limit).
    """

    def __init__(self, engine: Engine | Bundle | str | Path, profile: str = "cpu", *,
                 style: Any = None, realtime: bool = True, seed: int | None = None,
                 max_video_queue: int = 8, max_duration_s: float = 120.0,
                 sentence_by_sentence: bool = True) -> None:
        self._owns_engine = not isinstance(engine, Engine)
        self.engine = Engine(engine, profile) if self._owns_engine else engine
        try:
            styles, _ = style_keyframes(self.engine, parse_model(Style, style, "style")) \
                if style is not None else (self.engine.z_style(None)[None], None)
        except BaseException:
            if self._owns_engine:
                self.engine.close()
            raise
        seed = int(np.random.default_rng().integers(2**31)) if seed is None else seed
        self.track = Track(self.engine.animator, styles[-1], motion=self.engine.motion,
                           seed=seed, fps=self.engine.fps, loops=self.engine.idle)
        self.realtime = realtime
        self.max_duration_s = max_duration_s
        self.sentence_by_sentence = sentence_by_sentence
        self.fps = self.engine.fps
        self.underruns = 0
        """Frames of open utterances played as silence because their input came late."""
        self.forced = 0
        """Live-audio frames committed early because the renderer could not wait."""
        self._started: dict[str, asyncio.Event] = {}
        self._queue: FrameQueue | None = None
        self._max_video = max_video_queue
        self.max_backlog = MAX_BACKLOG
        """Items that may wait for the reader before the session stops (``FrameQueue``)."""
        self._task: asyncio.Task | None = None
        self._said: dict[str, float] = {}
        self.timelines: dict[str, Timeline] = {}
        """The resolved timeline (visemes, duration, TTS speech) of the last utterances said."""
        self._closed = False
        self._reading = False
        self.error: BaseException | None = None
        self.repeated = 0
        """Slots that repeated the previous image because rendering ran late."""
        self.cached = 0
        """Frames shown from the style's idle loop, not rendered."""
        self.ttff_ms: list[float] = []
        """say() -> first frame of each utterance, in ms."""
        self._feeds: dict[str, Any] = {}
        self._tasks: set[asyncio.Task] = set()
        self.fed = asyncio.Event()
        """Set when an open utterance gets a part or ends (the producer's wake-up)."""
        self.fault: BaseException | None = None
        """A debug hook (the server's ``AVATAR_FAULTS``): the next render of this session raises
        it in the render worker; the session's reader then gets it from ``frames()``."""
        self.clock_start: float | None = None
        """The event-loop time of pts 0: frame pts is released at ``clock_start + pts / fps``."""

    async def __aenter__(self) -> AvatarSession:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    def _check_open(self) -> None:
        if self._closed:
            raise AvatarError("this session is closed")
        if self.error is not None:
            raise AvatarError(f"this session stopped after an error: {self.error}")

    async def say(self, utterance: Utterance | str | dict) -> str:
        """Queue an utterance; returns its id once it is resolved (its ``timelines`` entry is
        there). Frames start once the one before it has ended; said before ``frames()`` has a
        reader, it waits for the reader (the clock starts then).

        Raises:
            ParameterError / TextError / TimingError: a bad utterance (nothing is queued).
            TTSError: speech synthesis failed.
            AvatarError: the session closed before the utterance was resolved.
        """
        uid, rest = await self.begin(utterance)
        try:
            await rest
        except asyncio.CancelledError:
            if self._closed:  # the session ended under it (closed, or its pipeline failed)
                raise AvatarError("this session closed before the utterance was resolved"
                                  + ("" if self.error is None else f": {self.error}")) from None
            raise
        return uid

    async def begin(self, utterance: Utterance | str | dict) -> tuple[str, asyncio.Future]:
        """Queue an utterance and return as soon as it is queued: (its id, a future done when
        the rest is resolved). Only a long text has a rest (its later sentences); an error
        there ends the utterance after what was spoken and is the future's exception.

        Raises:
            as ``say``, for the utterance or its first sentence.
        """
        self._check_open()
        utt = parse_model(Utterance, utterance, "utterance")
        said = time.perf_counter()
        engine = self.engine
        if utt.style is not None:  # before the text and TTS work: a bad style fails fast
            styles, times = style_keyframes(engine, utt.style)
        else:
            styles, times = self.track.style[None], [0.0]
        loop = asyncio.get_running_loop()
        if utt.more and len(times) > 1:
            raise ParameterError("an open utterance (more) takes one style, not keyframes: "
                                 "their times need the whole utterance")
        if utt.text is not None and len(times) == 1 and (utt.more or self.sentence_by_sentence):
            pieces = [utt.text] if utt.more else await loop.run_in_executor(
                None, lambda: split_sentences(utt.text, max_chars=engine.frontend.max_chars))
            if utt.more or len(pieces) > 1:  # spoken sentence by sentence, as they come
                return await self._begin_growing(utt, pieces, styles[0], said)
        tts = engine.tts if utt.spoken else None
        aligner = engine.aligner if utt.audio is not None else None
        timeline = await asyncio.get_running_loop().run_in_executor(None, lambda: resolve_timeline(
            utt, engine.frontend, tts, max_duration_s=self.max_duration_s, aligner=aligner))
        self._check_open()
        uid = uuid.uuid4().hex[:12]
        self._said[uid] = said
        self._keep(uid, timeline)
        self.track.enqueue(uid, timeline, styles, times)
        if self._reading:
            self._start()
        return uid, done_future()

    def _keep(self, uid: str, timeline: Timeline) -> None:
        self.timelines[uid] = timeline
        while len(self.timelines) > KEEP_TIMELINES:
            self.timelines.pop(next(iter(self.timelines)))

    async def interrupt(self, utterance_id: str | None = None) -> list[str]:
        """Stop one utterance (None or ``"all"``: the one playing and all queued); returns the
        ids stopped. The face settles into idle within ``BLEND_FRAMES``."""
        self._check_open()
        stopped = self.track.interrupt(None if utterance_id in (None, "all") else utterance_id)
        for uid in list(self._feeds):  # open ones too, even before their first part
            if utterance_id in (None, "all") or uid == utterance_id:
                self._feeds.pop(uid).cancel()
                if uid not in stopped:
                    stopped.append(uid)
        return stopped

    async def set_style(self, style: Any) -> None:
        """The session's style: what idle shows (blended in) and what later utterances without
        a style of their own are spoken in. An utterance's own style is for it alone."""
        self._check_open()
        styles, _ = style_keyframes(self.engine, parse_model(Style, style, "style"))
        # off the loop: a style new to the engine makes its idle loop (the animation net, ~10 ms)
        await asyncio.to_thread(self.track.set_style, styles[-1])

    @property
    def dropped(self) -> int:
        """Video frames dropped because the reader was slow."""
        return 0 if self._queue is None else self._queue.dropped

    async def frames(self) -> AsyncIterator[Frame]:
        """Every frame, audio chunk and event, in pts order, until ``aclose()``.

        Raises:
            AvatarError: a second reader, or the pipeline failed (the failure is re-raised).
        """
        self._check_open()
        if self._reading:
            raise AvatarError("frames() already has a reader")
        self._reading = True
        self._start()
        assert self._queue is not None
        try:
            while (item := await self._queue.get()) is not None:
                yield item
        finally:
            self._reading = False
        if self.error is not None:
            raise self.error

    async def video(self) -> AsyncIterator[VideoFrame]:
        """Only the video frames of ``frames()``."""
        async for item in self.frames():
            if isinstance(item, VideoFrame):
                yield item

    def _start(self) -> None:
        if self._task is None and not self._closed:
            self._queue = FrameQueue(self._max_video, self.max_backlog)
            self._task = asyncio.get_running_loop().create_task(self._run())

    async def _run(self) -> None:
        """The frame loop: keep ``PIPELINE_DEPTH`` renders in flight, release each slot on its
        clock: a render not back by its slot repeats the last image there, and its image, when
        it comes, is the next repeat's."""
        assert self._queue is not None
        loop = asyncio.get_running_loop()
        engine, period = self.engine, 1.0 / self.fps
        batch = max(1, engine.profile.batch)
        start = self.clock_start = loop.time()
        # per batch: the render's future, its images (idle loop frames, read-only, not copied)
        # or None (repeat)
        pending: deque[tuple[list[TrackFrame], asyncio.Future | list | None]] = deque()
        late: deque[asyncio.Future] = deque()  # renders whose slots all passed, still running
        last: np.ndarray | None = None
        arrived: np.ndarray | None = None  # a late render's image, not shown yet

        def collect() -> None:
            nonlocal arrived
            while late and late[0].done():
                arrived = late.popleft().result()[-1]  # a failed render raises here

        try:
            while not self._closed:
                collect()
                # an idle loop's frames need no render: keep only one of them ahead, so speech
                # said meanwhile starts a frame sooner (TTFF)
                while len(pending) + len(late) < (1 if pending and isinstance(pending[-1][1], list)
                                                  and self.realtime else PIPELINE_DEPTH):
                    behind = int((loop.time() - start) / period) + 1 - self.track.cursor
                    can_repeat = last is not None or bool(late) or any(
                        f is not None for _, f in pending)
                    if self.realtime and behind > 0 and can_repeat:
                        # the loop itself stalled: these slots are past; they repeat an image,
                        # the animation and the audio move on
                        pending.append((await asyncio.to_thread(self.track.advance, behind),
                                        None))
                        continue
                    await self._wait_for_feed(loop, start, period)
                    # off the loop: every 25 frames this runs the animation net (~3 ms)
                    frames = await asyncio.to_thread(self.track.advance, batch)
                    if all(tf.image is not None for tf in frames):
                        self.cached += len(frames)
                        pending.append((frames, [tf.image for tf in frames]))
                        continue
                    params = np.stack([tf.params for tf in frames])
                    deadline = start + frames[0].index * period if self.realtime else None
                    fault, self.fault = self.fault, None
                    job = engine.submit(params, deadline) if fault is None else \
                        engine.submit(params, deadline, fault=fault)
                    pending.append((frames, asyncio.wrap_future(job)))
                if not pending:  # every render in flight is late: this slot repeats
                    pending.append((await asyncio.to_thread(self.track.advance, 1), None))
                frames, source = pending.popleft()
                cached = isinstance(source, list)
                images = source if source is None or cached else None
                for i, tf in enumerate(frames):
                    slot = start + tf.index * period
                    if isinstance(source, asyncio.Future):
                        if not source.done():
                            paced = self.realtime and (last is not None or bool(late))
                            # wait for the render until its slot, no longer (the first: fully)
                            await asyncio.wait({source}, timeout=max(0.0, slot - loop.time())
                                               if paced else None)
                        if source.done():
                            images = source.result()
                            for old in late:  # older renders: this image is newer
                                old.cancel()
                            late.clear()
                            arrived = None
                    if self.realtime:  # on its slot; past slots (a stall) one loop turn apart,
                        # so the reader takes each rather than the queue dropping them
                        await asyncio.sleep(max(0.0, slot - loop.time()))
                    if images is None:
                        collect()
                        if arrived is not None:  # a late render came back: shown now
                            last, arrived = arrived, None
                            self._emit(tf, last)
                        else:
                            assert last is not None
                            self.repeated += 1
                            self._emit(tf, last, repeated=True)
                    else:
                        last = images[i]
                        self._emit(tf, last, cached=cached)
                    if not self.realtime:  # wait for the reader rather than drop
                        await self._queue.wait_for_room()
                if isinstance(source, asyncio.Future) and not source.done():
                    late.append(source)  # its slots passed; its image is the next repeat's
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # surfaced to the reader by frames()
            self.error = exc
        finally:
            for source in [s for _, s in pending] + list(late):
                if isinstance(source, asyncio.Future):  # frames no one will show: not rendered
                    source.cancel()
            self._queue.close()

    async def _wait_for_feed(self, loop: asyncio.AbstractEventLoop, start: float,
                             period: float) -> None:
        """An open utterance whose next frame has not arrived: wait for it until just before
        that frame must render (``FEED_MARGIN_S``; unpaced, until it comes or closes), then
        ask its feed to commit what it has (live audio: its best guess so far), so that the
        frame plays with its own audio instead of silence."""
        starving = self.track.starving()
        if starving is None:
            return
        clip, need = starving
        deadline = start + self.track.cursor * period - FEED_MARGIN_S if self.realtime \
            else float("inf")
        while (now := self.track.starving()) is not None and now[0] is clip:
            self.fed.clear()
            left = deadline - loop.time()
            if left <= 0:
                if clip.on_starve is not None:
                    clip.on_starve(now[1])
                return
            try:
                await asyncio.wait_for(self.fed.wait(), None if left == float("inf") else left)
            except TimeoutError:
                pass

    def _emit(self, tf: TrackFrame, rgba: np.ndarray, *, repeated: bool = False,
              cached: bool = False) -> None:
        assert self._queue is not None
        for kind, uid in tf.events:
            info = {}
            if kind == "started" and uid in self._started:
                self._started.pop(uid).set()
            if kind == "started" and uid in self._said:
                ttff = (time.perf_counter() - self._said.pop(uid)) * 1e3
                self.ttff_ms.append(ttff)
                info["ttff_ms"] = round(ttff, 2)
            self._said.pop(uid, None)
            self._queue.put(Event(kind, uid, tf.index, info))  # type: ignore[arg-type]
        if tf.audio is not None and tf.uid is not None and tf.audio.size:
            self._queue.put(AudioChunk(tf.index, tf.audio, tf.audio_rate, tf.uid))
        self._queue.put(VideoFrame(tf.index, rgba, tf.uid, tf.params, tf.viseme, repeated,
                                   cached))

    async def aclose(self) -> None:
        """Stop the producer, end ``frames()`` and free the engine if this session made it."""
        if self._closed:
            return
        self._closed = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        if self._queue is not None:
            self._queue.close()
        for feed in self._feeds.values():
            feed.cancel()
        self._feeds.clear()
        for task in list(self._tasks):
            task.cancel()
        if self._owns_engine:
            await asyncio.get_running_loop().run_in_executor(None, self.engine.close)
