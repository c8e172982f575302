"""Run the server under uvicorn with the production flags, draining on SIGTERM.

``serve(settings)`` is what ``avatar serve`` and ``python -m server`` call. The first SIGTERM or
SIGINT starts a drain (readiness 503, no new sessions, running utterances finish within
``drain_timeout_s``, then every stream closes with 1012 and a retry hint) and only then lets
uvicorn shut down; a second signal exits at once. So ``docker stop`` and a Kubernetes SIGTERM
both end streams cleanly, with or without a preStop hook that calls ``POST /admin/drain``.
"""

from __future__ import annotations

import asyncio
import logging
import re
from typing import Any

import uvicorn
from fastapi import FastAPI

from server.app import create_app
from server.settings import Settings, uvicorn_options

log = logging.getLogger("server")


SECRET_QUERY = re.compile(r"(?i)\b(ticket|token|key)=[^&\s\"']*")


class RedactSecrets(logging.Filter):
    """Blank ``ticket=``/``token=``/``key=`` query values in log records: uvicorn's WebSocket
    layer logs each handshake's path *with* its query string, whatever the access-log setting."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.msg = record.getMessage()
            record.args = None
        if isinstance(record.msg, str) and "=" in record.msg:
            record.msg = SECRET_QUERY.sub(lambda m: f"{m.group(1)}=<redacted>", record.msg)
        return True


def install_redaction() -> None:
    """Put ``RedactSecrets`` on the loggers that can see request URLs (idempotent)."""
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "server"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())


class DrainingServer(uvicorn.Server):
    """uvicorn's server whose first exit signal drains the app first."""

    def __init__(self, config: uvicorn.Config, app: FastAPI) -> None:
        super().__init__(config)
        self._app = app
        self._draining = False
        self._loop: asyncio.AbstractEventLoop | None = None

    async def serve(self, sockets: Any = None) -> None:
        self._loop = asyncio.get_running_loop()
        await super().serve(sockets)

    def handle_exit(self, sig: int, frame: Any) -> None:
        state = getattr(self._app.state, "server", None)
        if self._draining or state is None or not self.started or self._loop is None:
            super().handle_exit(sig, frame)
            return
        self._draining = True
        log.info("signal %s: draining before shutdown", sig)
        loop = self._loop

        def drain() -> None:
            state.start_drain().add_done_callback(lambda _: setattr(self, "should_exit", True))

        loop.call_soon_threadsafe(drain)


def build_server(settings: Settings) -> DrainingServer:
    """The app for ``settings`` in a ``DrainingServer`` with the production flags."""
    install_redaction()
    app = create_app(settings)
    return DrainingServer(uvicorn.Config(app, **uvicorn_options(settings)), app)


def serve(settings: Settings) -> None:
    """Serve until a signal ends it (blocking)."""
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s:     %(name)s: %(message)s")
    build_server(settings).run()
