"""``create_app(settings)``: the FastAPI app, its lifespan and the state its routes share.

The lifespan verifies, loads and warms every bundle (``server.avatars``), starts the session
manager, and at shutdown ends every session with 1012 before the engines close. Nothing here
runs at import time: each app gets its own settings, metrics registry and sessions, so tests
can run several side by side.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from fastapi import FastAPI, Request
from fastapi.middleware.cors import CORSMiddleware

from server.auth import ApiKeys, Tickets
from server.avatars import Avatars
from server.errors import install_handlers
from server.metrics import Metrics
from server.middleware import BodyLimit
from server.sessions import SessionManager
from server.settings import Settings

log = logging.getLogger("server")


@dataclass
class ServerState:
    """What every route reaches through ``request.app.state.server``."""

    settings: Settings
    metrics: Metrics
    avatars: Avatars
    manager: SessionManager
    tickets: Tickets
    keys: ApiKeys
    drain_task: asyncio.Task | None = None
    renders: asyncio.Semaphore = field(default_factory=lambda: asyncio.Semaphore(1))

    def start_drain(self) -> asyncio.Task:
        """Begin draining (once); the task ends when every session has ended."""
        if self.drain_task is None:
            self.drain_task = asyncio.get_running_loop().create_task(
                self.manager.drain(self.settings.drain_timeout_s))
        return self.drain_task


def create_app(settings: Settings | None = None) -> FastAPI:
    """The server app for ``settings`` (default: from the environment, ``AVATAR_*``)."""
    from server.routes import avatars, health, render, sessions, stream, whep

    settings = settings or Settings()
    metrics = Metrics()
    tickets = Tickets(settings.ticket_ttl_s)
    state = ServerState(settings, metrics, Avatars(settings, metrics),
                        SessionManager(settings, metrics, tickets), tickets,
                        ApiKeys(settings.key_values()))

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        metrics.watch_loop(asyncio.get_running_loop())
        state.manager.start()
        await state.avatars.load()
        state.manager.max_sessions = state.avatars.max_sessions()
        metrics.observe_capacity(state.avatars.loaded.values(), state.manager.max_sessions)
        if state.avatars.loaded and settings.port:
            log.info("ready: %s; API docs at http://%s:%d/docs", ", ".join(state.avatars.loaded),
                     settings.host, settings.port)
        try:
            yield
        finally:
            await state.manager.aclose()
            if state.drain_task is not None:
                state.drain_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await state.drain_task
            await asyncio.to_thread(state.avatars.close)

    app = FastAPI(
        title="Style-aware avatar server",
        version="1.0.0",
        summary="Text or phoneme timings in, a photo-real head with an alpha matte out, in real "
                "time over a WebSocket (docs/protocol.md).",
        lifespan=lifespan,
    )
    app.state.server = state
    install_handlers(app)

    @app.middleware("http")
    async def count(request: Request, call_next):  # noqa: ANN001, ANN202
        response = await call_next(request)
        metrics.http_requests.labels(str(response.status_code)).inc()
        return response

    for module in (health, avatars, sessions, render, stream, whep):
        app.include_router(module.router)
    if settings.web_root is not None:
        from server.routes.web import mount_web

        mount_web(app, settings.web_root)
    if settings.faults:
        from server.routes import debug

        app.include_router(debug.router)
        log.warning("debug fault hooks are enabled (AVATAR_FAULTS=1)")
    if settings.allowed_origins:  # never "*", never with credentials (Settings refuses "*")
        app.add_middleware(CORSMiddleware, allow_origins=settings.allowed_origins,
                           allow_credentials=False, allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Authorization", "Content-Type"], max_age=600)
    # say and render take audio: base64 is 4/3 of the bytes, plus the rest of the request
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes,
                       large_bytes=settings.max_audio_bytes * 4 // 3 + settings.max_body_bytes,
                       large_suffixes=("/say", "/say/audio", "/v1/render", "/styles"))
    return app
