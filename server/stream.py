"""One WebSocket connection: a receive task, a pump, a sender, and a bounded queue between.

    runtime frames() --pump--> OutQueue (bounded) --sender--> WebSocket
    WebSocket --receive task--> say / interrupt / set_style / ping

The four tasks live in one ``TaskGroup``: whichever ends the connection (the client leaving, a
close the server decides, a pipeline error) cancels the others, and ``finally`` frees the
session, so a disconnect frees it as soon as the receive task sees it.

**Slow consumers.** The pump never waits for the client. The queue holds at most
``send_queue_frames`` video frames; a new one drops the oldest (counted in
``frames_dropped_total``); audio and control messages are never dropped. A connection whose
oldest waiting message is ``slow_client_lag_s`` behind the newest, or whose one send takes over
``send_timeout_s``, is closed with 1013. One slow client therefore costs a few frames of memory
and never slows the others: they share no queue.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from starlette.websockets import WebSocket, WebSocketDisconnect

from avatar_runtime.encode import LiveStreamEncoder
from avatar_runtime.errors import AudioError, AvatarError
from avatar_runtime.session import AudioChunk, Event, VideoFrame
from server.auth import TokenBucket
from server.protocol import (
    VIDEO_FORMATS,
    Append,
    AudioStart,
    CloseCode,
    End,
    Interrupt,
    Ping,
    Say,
    SetStyle,
    StreamClose,
    pack_audio,
    pack_chunk,
    pack_video,
    parse_client,
    sidecar_message,
)

if TYPE_CHECKING:
    from server.app import ServerState
    from server.sessions import ServerSession

log = logging.getLogger("server")
STATS_S = 1.0
AUDIO_MESSAGES_PER_S = 200
"""Live-audio messages a connection may send a second (bursts of twice that): 20 ms chunks
are 50."""


def _code(exc: BaseException) -> str:
    return "invalid_audio" if isinstance(exc, AudioError) else "invalid_request"


class ClientGone(Exception):  # noqa: N818 (a signal, not an error)
    """The client closed or dropped the connection (``code`` as the server saw it)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass(slots=True)
class Outbound:
    data: bytes | str
    pts: int
    utterance_id: str | None = None
    video: bool = False
    """A raw video frame: dropped first when the client is slow."""
    frame: bool = False
    """A video frame, raw or encoded: counted in ``frames_sent`` once written."""


class OutQueue:
    """The connection's outbound messages (module docstring for the policy)."""

    def __init__(self, max_video: int, state: ServerState) -> None:
        self.max_video = max_video
        self._items: deque[Outbound] = deque()
        self._video = 0
        self._ready = asyncio.Event()
        self._metrics = state.metrics
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._items)

    def put(self, item: Outbound) -> None:
        if item.video and self._video >= self.max_video:
            for i, old in enumerate(self._items):
                if old.video:
                    del self._items[i]
                    self._video -= 1
                    self._dropped(1)
                    break
        self._video += item.video
        self._items.append(item)
        self._metrics.send_queue_depth.inc()
        self._ready.set()

    def _dropped(self, n: int) -> None:
        self.dropped += n
        self._metrics.frames_dropped.labels("connection").inc(n)
        self._metrics.send_queue_depth.dec(n)

    def drop_utterances(self, ids: set[str]) -> None:
        """Forget queued video and audio of interrupted utterances (their events stay). Not
        counted as dropped: that count is for slow connections."""
        keep = deque(i for i in self._items if not (isinstance(i.data, bytes)
                                                    and i.utterance_id in ids))
        self._metrics.send_queue_depth.dec(len(self._items) - len(keep))
        self._items, self._video = keep, sum(i.video for i in keep)

    def lag_frames(self, newest_pts: int) -> int:
        return newest_pts - self._items[0].pts if self._items else 0

    async def get(self) -> Outbound:
        while not self._items:
            self._ready.clear()
            await self._ready.wait()
        item = self._items.popleft()
        self._video -= item.video
        self._metrics.send_queue_depth.dec()
        return item

    def clear(self) -> None:
        self._metrics.send_queue_depth.dec(len(self._items))
        self._items.clear()
        self._video = 0


class Connection:
    """The stream of one session (module docstring). ``server.webrtc`` subclasses it for a
    WebRTC peer: the same control, pump and lifecycle, with the media going to RTP tracks."""

    encodes = True
    """Whether the session's ``format`` is encoded here (the WebRTC peer encodes its own)."""

    def __init__(self, ws: WebSocket, session: ServerSession, state: ServerState) -> None:
        self.ws, self.session, self.state = ws, session, state
        s = state.settings
        self.queue = OutQueue(s.send_queue_frames, state)
        self.bucket = TokenBucket(s.control_messages_per_s, 2 * s.control_messages_per_s)
        self.audio_bucket = TokenBucket(AUDIO_MESSAGES_PER_S, 2 * AUDIO_MESSAGES_PER_S)
        self.live: str | None = None
        """The open live-audio utterance the client's binary messages feed."""
        self.ended_live = False
        """The last one ended under the client (its later chunks are dropped, not refused)."""
        self._replies: set[asyncio.Task] = set()  # queued replies of long texts
        self.frames_sent = 0
        self.done = asyncio.Event()
        self._close_requested = asyncio.Event()
        self._close: tuple[StreamClose, str] | None = None
        self._pts = 0
        self.playing: set[str] = set()
        """Utterances whose ``started`` the client got and whose end it has not yet."""
        self.encoder: LiveStreamEncoder | None = None
        self._encode_pool: ThreadPoolExecutor | None = None
        if session.video_format != "rgba" and self.encodes:  # one encoder, one encode thread
            self.encoder = LiveStreamEncoder(session.video_format, session.avatar.engine.size,
                                             session.avatar.engine.fps,
                                             bitrate=s.stream_bitrate)
            self._encode_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="encode")

    @property
    def dropped(self) -> dict[str, int]:
        """Video frames dropped: by the server (its pipeline fell behind the clock before
        sending, e.g. an encoder slower than real time) and for this connection (a slow
        client)."""
        return {"server": self.session.runtime.dropped, "connection": self.queue.dropped}

    @property
    def frames_dropped(self) -> int:
        return sum(self.dropped.values())

    def request_close(self, close: StreamClose, outcome: str) -> None:
        """Ask the connection to end with ``close`` (from the manager: DELETE, idle, drain)."""
        if self._close is None:
            self._close = (close, outcome)
        self._close_requested.set()

    def _control(self, message: dict) -> None:
        self.queue.put(Outbound(json.dumps(message), self._pts))

    async def run(self, subprotocol: str | None) -> None:
        """Accept, then stream until the connection ends; always frees the session (also when
        the handler itself is cancelled, as at a forced shutdown)."""
        outcome, freed_from = "error", time.perf_counter()
        try:
            close, outcome, client_code = await self._stream(subprotocol)
            freed_from = time.perf_counter()
            if close is not None:
                await self._close_with(close)
            code = close.code if close is not None else client_code
            self.state.metrics.ws_close.labels(str(code)).inc()
        except asyncio.CancelledError:
            outcome = "shutdown"
            raise
        finally:
            for task in self._replies:
                task.cancel()
            self.queue.clear()
            if self._encode_pool is not None:  # the encoder closes after any encode in flight
                self._encode_pool.submit(self.encoder.close)
                self._encode_pool.shutdown(wait=False)
            await self.state.manager.free(self.session, outcome)
            self.state.metrics.session_free.observe(time.perf_counter() - freed_from)
            self.done.set()

    async def _stream(self, subprotocol: str | None) -> tuple[StreamClose | None, str,
                                                               int | None]:
        """The four tasks; returns (the close to send, the outcome, the client's close code)."""
        close: StreamClose | None = None
        outcome, client_code = "error", None
        try:
            await self.ws.accept(subprotocol=subprotocol)
            self._control(self._ready_message())
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._receive())
                tg.create_task(self._pump())
                tg.create_task(self._send())
                tg.create_task(self._watch())
        except* (WebSocketDisconnect, OSError) as group:  # gone before or during accept
            client_code = getattr(group.exceptions[0], "code", 1006)
            outcome = "disconnected"
        except* ClientGone as group:
            client_code = group.exceptions[0].code  # type: ignore[attr-defined]
            outcome = "closed" if client_code in (1000, 1001) else "disconnected"
        except* StreamClose as group:
            close = group.exceptions[0]  # type: ignore[assignment]
            outcome = self._close[1] if self._close is not None else _outcome(close)
        except* Exception as group:
            exc = group.exceptions[0]
            log.error("stream of session %s failed: %s", self.session.id[:8], exc,
                      exc_info=not isinstance(exc, AvatarError))
            close = StreamClose(CloseCode.INTERNAL, "internal", "the avatar pipeline failed "
                                "for this session")
        return close, outcome, client_code

    def _ready_message(self) -> dict:
        a = self.session.avatar
        w, h = a.engine.size
        return {"type": "ready", "protocol": 1, "session_id": self.session.id,
                "avatar": a.id, "fps": a.engine.fps, "width": w, "height": h,
                "video_format": self.session.video_format, "audio_format": "pcm_s16le"}

    async def _close_with(self, close: StreamClose) -> None:
        with contextlib.suppress(Exception):
            async with asyncio.timeout(1.0):
                if close.code in (CloseCode.NORMAL, CloseCode.RESTART):
                    while len(self.queue):  # what was already streamed goes out first
                        item = await self.queue.get()
                        await (self.ws.send_text(item.data) if isinstance(item.data, str)
                               else self.ws.send_bytes(item.data))
                await self.ws.send_text(json.dumps(close.final_message()))
                await self.ws.close(int(close.code), close.reason)

    async def _receive(self) -> None:
        while True:
            message = await self.ws.receive()
            if message["type"] == "websocket.disconnect":
                raise ClientGone(int(message.get("code") or 1005))
            text = message.get("text")
            if text is None:
                await self._audio(message.get("bytes") or b"")
                continue
            if not self.bucket.take():
                raise StreamClose(CloseCode.POLICY, "message_flood", "more than "
                                  f"{self.state.settings.control_messages_per_s:g} messages a "
                                  "second")
            self.session.touch()
            m = None
            try:
                m = parse_client(text, tts=self.session.tts)
                await self._handle(m)
            except (ValueError, AvatarError) as exc:
                error = {"type": "error", "code": _code(exc), "message": str(exc)[:500]}
                request_id = getattr(m, "request_id", None) if m is not None \
                    else _request_id(text)
                if request_id is not None:  # echoed, so a client can tell which one failed
                    error["request_id"] = request_id
                self._control(error)

    async def _audio(self, data: bytes) -> None:
        """A binary message: audio of the open live utterance; without one, a policy close."""
        if not self.audio_bucket.take():
            raise StreamClose(CloseCode.POLICY, "message_flood", "more than "
                              f"{AUDIO_MESSAGES_PER_S} audio messages a second")
        if self.live is None:
            if self.ended_live:  # its utterance ended under it: the rest of its audio goes
                return
            raise StreamClose(CloseCode.POLICY, "binary_not_accepted",
                              "binary messages are live audio, after audio_start only")
        self.session.touch()
        runtime = self.session.runtime
        try:
            await runtime.feed_audio(self.live, data)
        except (ValueError, AvatarError) as exc:
            self._control({"type": "error", "code": _code(exc), "utterance_id": self.live,
                           "message": str(exc)[:500]})
            if not runtime.is_open(self.live):  # interrupted or starved: say so once
                self.live, self.ended_live = None, True

    async def _queued(self, m: Say, uid: str, rest: asyncio.Future) -> None:
        """``queued`` once the utterance is resolved (a long text: after its last sentence)."""
        try:
            await rest
        except (ValueError, AvatarError) as exc:
            self._control({"type": "error", "code": _code(exc), "request_id": m.request_id,
                           "utterance_id": uid, "message": str(exc)[:500]})
            return
        tl = self.session.runtime.timelines.get(uid)
        if tl is not None:
            self._control({"type": "queued", "request_id": m.request_id, "utterance_id": uid,
                           "duration_s": tl.duration_s, "frames": len(tl.visemes)})

    async def _handle(self, m: Say | Interrupt | SetStyle | Ping | Append | End | AudioStart
                      ) -> None:
        runtime = self.session.runtime
        if isinstance(m, Say):
            # in order with what follows (an interrupt stops it); a long text's later
            # sentences resolve meanwhile, and its queued reply comes when they have
            uid, rest = await runtime.begin(m.utterance)
            if m.utterance.more:
                self._control({"type": "queued", "request_id": m.request_id,
                               "utterance_id": uid, "open": True})
            elif rest.done():
                await self._queued(m, uid, rest)
            else:
                task = asyncio.ensure_future(self._queued(m, uid, rest))
                self._replies.add(task)
                task.add_done_callback(self._replies.discard)
        elif isinstance(m, Append):
            await runtime.append(m.utterance_id, m.text)
        elif isinstance(m, AudioStart):
            if self.live is not None:
                raise ValueError(f"live audio {self.live} is open; end it first")
            self.live = await runtime.open_audio(m.format, m.sample_rate_hz, style=m.style)
            self.ended_live = False
            self._control({"type": "queued", "request_id": m.request_id,
                           "utterance_id": self.live, "open": True})
        elif isinstance(m, End):
            if m.utterance_id == self.live:
                self.live = None
            tl = await runtime.end(m.utterance_id)
            self._control({"type": "complete", "request_id": m.request_id,
                           "utterance_id": m.utterance_id, "duration_s": tl.duration_s,
                           "frames": len(tl.visemes), "text": tl.text})
        elif isinstance(m, Interrupt):
            stopped = await runtime.interrupt(m.utterance_id)
            if self.live in stopped:
                self.live, self.ended_live = None, True
            self.queue.drop_utterances(set(stopped))
            if m.utterance_id is not None and not stopped:
                self._control({"type": "error", "code": "not_found", "request_id": m.request_id,
                               "message": f"no utterance {m.utterance_id!r} is playing or "
                                          "queued"})
        elif isinstance(m, SetStyle):
            await runtime.set_style(m.style)
        else:
            self._control({"type": "pong", "request_id": m.request_id, "pts": self._pts})

    async def _pump(self) -> None:
        runtime, fps = self.session.runtime, self.session.avatar.engine.fps
        limit = round(self.state.settings.slow_client_lag_s * fps)
        server_dropped = 0
        async with contextlib.aclosing(runtime.frames()) as frames:
            async for item in frames:
                self._pts = item.pts
                if runtime.dropped > server_dropped:  # the pump fell behind the runtime
                    self.state.metrics.frames_dropped.labels("server").inc(
                        runtime.dropped - server_dropped)
                    server_dropped = runtime.dropped
                if isinstance(item, VideoFrame):
                    if self.session.sidecar:
                        self._control(sidecar_message(item.pts, item.utterance_id, item.viseme,
                                                      item.params, repeated=item.repeated))
                    await self._video_out(item)
                elif isinstance(item, AudioChunk):
                    self._audio_out(item)
                elif isinstance(item, Event):
                    self._event(item)
                if self.queue.lag_frames(item.pts) > limit:
                    raise StreamClose(CloseCode.TRY_AGAIN, "slow_consumer", "the connection "
                                      f"fell over {self.state.settings.slow_client_lag_s:g} s "
                                      "behind the stream")
        raise StreamClose(CloseCode.NORMAL, "session_closed", "the session was closed")

    async def _video_out(self, item: VideoFrame) -> None:
        if self.encoder is not None:
            await self._encoded(item)
        else:
            self.queue.put(Outbound(pack_video(item.pts, item.utterance_id, item.rgba,
                                               repeated=item.repeated),
                                    item.pts, item.utterance_id, video=True, frame=True))

    def _audio_out(self, item: AudioChunk) -> None:
        self.queue.put(Outbound(pack_audio(item.pts, item.utterance_id, item.pcm,
                                           item.sample_rate_hz), item.pts, item.utterance_id))

    async def _encoded(self, item: VideoFrame) -> None:
        """One frame of an encoded stream. Its bytes are never dropped (the stream would break):
        a client too slow for them falls behind and meets the lag limit (1013)."""
        assert self.encoder is not None
        data = await asyncio.get_running_loop().run_in_executor(
            self._encode_pool, self._encode, item.rgba)
        fmt = VIDEO_FORMATS[self.encoder.format]
        self.queue.put(Outbound(pack_chunk(fmt, item.pts, item.utterance_id, data,
                                           self.encoder.size, repeated=item.repeated),
                                item.pts, frame=True))

    def _encode(self, rgba: np.ndarray) -> bytes:
        """One encode, on the connection's encode thread."""
        assert self.encoder is not None
        if self.session.slow_encodes is not None:  # the slow_encoder fault hook
            self.session.slow_encodes.wait()
        return self.encoder.encode(rgba)

    def _event(self, event: Event) -> None:
        if event.kind == "started":
            self.playing.add(event.utterance_id)
            self.session.touch()
            ttff = event.info.get("ttff_ms")
            if ttff is not None:
                self.state.metrics.ttff.observe(ttff / 1e3)
        else:
            self.playing.discard(event.utterance_id)
            self.session.touch()
        self._control({"type": event.kind, "utterance_id": event.utterance_id,
                       "pts": event.pts, **event.info})

    async def _send(self) -> None:
        timeout = self.state.settings.send_timeout_s
        while True:
            item = await self.queue.get()
            try:
                async with asyncio.timeout(timeout):
                    if isinstance(item.data, str):
                        await self.ws.send_text(item.data)
                    else:
                        await self.ws.send_bytes(item.data)
            except TimeoutError:
                raise StreamClose(CloseCode.TRY_AGAIN, "slow_consumer", "a send took over "
                                  f"{timeout:g} s") from None
            except (WebSocketDisconnect, OSError, RuntimeError):
                raise ClientGone(1006) from None
            if item.frame:
                self.frames_sent += 1
                self.state.metrics.frames_sent.inc()

    async def _watch(self) -> None:
        """Stats once a second; a close the manager asked for."""
        runtime = self.session.runtime
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(STATS_S):
                    await self._close_requested.wait()
            if self._close is not None:
                raise self._close[0]
            self._control({"type": "stats", "pts": self._pts, "frames_sent": self.frames_sent,
                           "frames_dropped": self.frames_dropped, "dropped": self.dropped,
                           "repeated": runtime.repeated,
                           "queue_depth": len(self.queue)})


def _request_id(text: str) -> str | None:
    """The ``request_id`` of a message that failed to parse, where it has a usable one."""
    with contextlib.suppress(ValueError, RecursionError):
        value = json.loads(text)
        rid = value.get("request_id") if isinstance(value, dict) else None
        if isinstance(rid, str) and len(rid) <= 64:  # the protocol's RequestId
            return rid
    return None


def _outcome(close: StreamClose) -> str:
    return {CloseCode.TRY_AGAIN: "slow_consumer", CloseCode.POLICY: "policy",
            CloseCode.INTERNAL: "error", CloseCode.RESTART: "shutdown",
            CloseCode.NORMAL: "closed"}.get(close.code, "error")
