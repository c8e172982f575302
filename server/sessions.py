"""Sessions: admission, lookup, idle reaping, drain, and freeing exactly once.

A session is made by ``POST /v1/sessions`` (admission happens there: global capacity 503,
per-key concurrency and creation rate 429, draining 503, each with ``Retry-After``) and holds
its slot until it is freed: by DELETE, by its stream closing for any reason, by the idle timeout,
or, if no stream connects, when its ticket lapses. Utterances said before the stream connects
wait and play once it does. ``free()`` is the one place a session's resources go (the runtime
session, its ticket, its gauge), so it runs once whichever path gets there first.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid
from collections import deque
from typing import TYPE_CHECKING, Any

from avatar_runtime.session import AvatarSession
from server.auth import RateWindow, Tickets
from server.avatars import Avatar
from server.errors import NotFound, RateLimited, Unavailable
from server.metrics import Metrics
from server.protocol import CloseCode, StreamClose
from server.settings import Settings

if TYPE_CHECKING:
    from server.faults import SlowEncodes
    from server.stream import Connection

log = logging.getLogger("server")
RETRY_AFTER_S = 5.0
SWEEP_S = 0.25
LAG_WINDOW = 40
"""Sweeps over which ``event_loop_lag_seconds`` is the worst lateness (10 s)."""


class ServerSession:
    """One client's session: the runtime session on an avatar and, once connected, its stream."""

    def __init__(self, session_id: str, key: str, avatar: Avatar, runtime: AvatarSession,
                 *, tts: bool, connect_by: float, sidecar: bool = False,
                 video_format: str = "rgba") -> None:
        self.id, self.key, self.avatar, self.runtime = session_id, key, avatar, runtime
        self.tts, self.sidecar, self.video_format = tts, sidecar, video_format
        self.connect_by = connect_by
        self.connection: Connection | None = None
        self.slow_encodes: SlowEncodes | None = None
        """The ``slow_encoder`` fault hook, when armed (``server.faults``)."""
        self.last_activity = time.monotonic()
        self.freed = False
        self.started = time.monotonic()

    def touch(self) -> None:
        self.last_activity = time.monotonic()

    @property
    def speaking(self) -> bool:
        """Connected, with an utterance queued or playing or its last frames on their way (said
        before the stream connects, an utterance waits: that is not speaking)."""
        c = self.connection
        return c is not None and (self.runtime.track.busy or bool(c.playing))

    def info(self) -> dict[str, Any]:
        c = self.connection
        return {"session_id": self.id, "avatar": self.avatar.id, "connected": c is not None,
                "speaking": self.speaking, "frames_sent": 0 if c is None else c.frames_sent,
                "frames_dropped": 0 if c is None else c.frames_dropped,
                "dropped": {"server": 0, "connection": 0} if c is None else c.dropped,
                "idle_s": round(time.monotonic() - self.last_activity, 2)}


class SessionManager:
    """Every session of the server (module docstring)."""

    def __init__(self, settings: Settings, metrics: Metrics, tickets: Tickets) -> None:
        self.settings, self.metrics, self.tickets = settings, metrics, tickets
        self.sessions: dict[str, ServerSession] = {}
        self.rate = RateWindow(settings.sessions_per_minute_per_key)
        self.draining = False
        self._sweeper: asyncio.Task | None = None
        self._freeing: set[asyncio.Task] = set()
        self.max_sessions = settings.max_sessions if isinstance(settings.max_sessions, int) else 1
        """The session limit in force (the app sets it from the calibration once loaded)."""

    def start(self) -> None:
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep())

    @property
    def headroom(self) -> int:
        return self.max_sessions - len(self.sessions)

    def admit(self, key: str) -> None:
        """Raise the 503/429 a new session from ``key`` would get now; count it otherwise."""
        if self.draining:
            raise Unavailable("the server is draining; try another replica",
                              code="draining", retry_after_s=RETRY_AFTER_S)
        if self.headroom <= 0:
            raise Unavailable(f"the server is at its limit of {self.max_sessions} "
                              "sessions", code="at_capacity", retry_after_s=RETRY_AFTER_S)
        mine = sum(1 for s in self.sessions.values() if s.key == key)
        if mine >= self.settings.max_sessions_per_key:
            raise RateLimited(f"this key already holds {mine} sessions, its limit",
                              retry_after_s=RETRY_AFTER_S)
        self.rate.hit(key)

    def create(self, key: str, avatar: Avatar, *, style: Any = None, tts: bool = True,
               sidecar: bool = False, video_format: str = "rgba") -> tuple[ServerSession, str]:
        """A new session and its stream ticket (``admit`` first; style errors raise here)."""
        self.admit(key)
        runtime = AvatarSession(avatar.engine, style=style, realtime=True,
                                seed=self.settings.seed,
                                max_duration_s=self.settings.max_utterance_s)
        session_id = uuid.uuid4().hex
        session = ServerSession(session_id, key, avatar, runtime, tts=tts, sidecar=sidecar,
                                video_format=video_format,
                                connect_by=time.monotonic() + self.settings.ticket_ttl_s)
        self.sessions[session_id] = session
        self.metrics.set_active(len(self.sessions), self.max_sessions)
        log.info("session %s created on %s (%d held)", session_id[:8], avatar.id,
                 len(self.sessions))
        return session, self.tickets.issue(session_id)

    def get(self, session_id: str, key: str | None = None) -> ServerSession:
        """The session; another key's session is reported as missing, never as forbidden."""
        session = self.sessions.get(session_id)
        if session is None or (key is not None and session.key != key):
            raise NotFound(f"no session {session_id[:64]!r}")
        return session

    async def free(self, session: ServerSession, outcome: str) -> None:
        """Release everything the session holds (once)."""
        if session.freed:
            return
        session.freed = True
        self.sessions.pop(session.id, None)
        self.tickets.revoke(session.id)
        self.metrics.set_active(len(self.sessions), self.max_sessions)
        self.metrics.sessions_total.labels(outcome).inc()
        log.info("session %s ended: %s (%d held)", session.id[:8], outcome, len(self.sessions))
        await session.runtime.aclose()

    async def end(self, session: ServerSession, close: StreamClose, outcome: str) -> None:
        """End a session: its stream closes with ``close`` if connected, then it is freed."""
        if session.connection is not None:
            session.connection.request_close(close, outcome)
            with contextlib.suppress(asyncio.TimeoutError):
                async with asyncio.timeout(self.settings.send_timeout_s + 1.0):
                    await session.connection.done.wait()
        await self.free(session, outcome)

    async def _sweep(self) -> None:
        """Expire sessions nobody connected to; close idle ones; measure loop lag."""
        loop = asyncio.get_running_loop()
        lags: deque[float] = deque(maxlen=LAG_WINDOW)
        while True:
            due = loop.time() + SWEEP_S
            await asyncio.sleep(SWEEP_S)
            lags.append(max(0.0, loop.time() - due))
            self.metrics.loop_lag.set(max(lags))
            now = time.monotonic()
            for s in list(self.sessions.values()):
                if s.connection is None and now > s.connect_by:
                    self.spawn(self.free(s, "expired"))
                elif s.connection is not None and now - s.started > self.settings.max_session_s:
                    s.connection.request_close(StreamClose(
                        CloseCode.POLICY, "session_time_limit", "the session reached its limit "
                        f"of {self.settings.max_session_s:g} s"), "policy")
                elif (s.connection is not None and not s.speaking
                      and now - s.last_activity > self.settings.idle_timeout_s):
                    s.connection.request_close(StreamClose(
                        CloseCode.NORMAL, "idle_timeout",
                        f"no utterance or message for {self.settings.idle_timeout_s:g} s"),
                        "idle_timeout")
                    s.touch()

    def spawn(self, coro) -> None:  # noqa: ANN001
        """Run ``coro`` as a task the manager holds (and awaits at shutdown)."""
        task = asyncio.get_running_loop().create_task(coro)
        self._freeing.add(task)
        task.add_done_callback(self._freeing.discard)

    async def drain(self, timeout_s: float) -> None:
        """Stop admitting; let running utterances finish (up to ``timeout_s``); then end every
        session with 1012."""
        self.draining = True
        log.info("draining: %d sessions, up to %.0f s", len(self.sessions), timeout_s)
        deadline = time.monotonic() + timeout_s
        # the tracks' state has no event to await: poll it
        while any(s.speaking for s in self.sessions.values()) and time.monotonic() < deadline:  # noqa: ASYNC110, E501
            await asyncio.sleep(0.1)
        await self.close_all("drained", "server_draining")

    async def close_all(self, outcome: str, code: str) -> None:
        close = StreamClose(CloseCode.RESTART, code, "the server is going away; reconnect "
                            "(another replica, or this one after its restart)",
                            retry_after_s=RETRY_AFTER_S)
        await asyncio.gather(*(self.end(s, close, outcome) for s in list(self.sessions.values())))

    async def aclose(self) -> None:
        """At shutdown: every session ends with 1012."""
        if self._sweeper is not None:
            self._sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._sweeper
        await self.close_all("shutdown", "server_shutdown")
        if self._freeing:
            await asyncio.gather(*self._freeing, return_exceptions=True)
