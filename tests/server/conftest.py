"""Fixtures for the server tests: settings over the tiny bundle, a real uvicorn, a client.

The tiny test bundle (128 px, real models through the real exporter; RELIABILITY.md tier T1)
keeps these tests about server mechanics. ``live_server`` runs uvicorn with the production flags
(``uvicorn_options``) on an ephemeral port in a thread and captures every log record, so tests
can assert there was no traceback and no secret in the logs.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets

from server.protocol import unpack
from server.run import build_server
from server.settings import Settings

MAX_FRAME = 2**20
"""The client's max_size: far above one 128 px frame (64 KiB + header), RELIABILITY R-11."""


@pytest.fixture(scope="session")
def bundles(tiny_bundle) -> Path:
    """A bundle directory holding the tiny bundle as avatar ``tiny``."""
    return tiny_bundle.parent


def make_settings(bundles: Path, **overrides: Any) -> Settings:
    return Settings(**({"bundles": bundles, "seed": 0, "port": 0, "calibrate_s": 0.3} | overrides))


class Logs(logging.Handler):
    """Every record of the uvicorn and server loggers while a server runs."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def text(self) -> str:
        fmt = logging.Formatter()
        return "\n".join(fmt.format(r) for r in self.records)

    def tracebacks(self) -> list[str]:
        return [r.getMessage() for r in self.records if r.exc_info]


class LiveServer:
    """A real uvicorn serving ``create_app(settings)`` in a thread."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.server = build_server(settings)
        self.logs = Logs()
        self._thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        for name in ("uvicorn", "server"):
            logging.getLogger(name).addHandler(self.logs)
        self._thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not start:\n" + self.logs.text())
            time.sleep(0.02)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        return self

    @property
    def state(self):  # noqa: ANN201
        return self.server._app.state.server

    def metric(self, name: str, **labels: str) -> float:
        value = self.state.metrics.registry.get_sample_value(name, labels or None)
        return 0.0 if value is None else value

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self._thread.join(30)
        for name in ("uvicorn", "server"):
            logging.getLogger(name).removeHandler(self.logs)
        assert not self._thread.is_alive(), "the server did not stop"


@contextlib.contextmanager
def live_server(bundles: Path, **overrides: Any) -> Iterator[LiveServer]:
    with LiveServer(make_settings(bundles, **overrides)) as server:
        yield server


async def new_session(client: httpx.AsyncClient, **body: Any) -> dict:
    r = await client.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def connect(info: dict, *, ticket: str | None = None, **kwargs: Any):  # noqa: ANN201
    """``websockets.connect`` to a session's stream with its ticket as a subprotocol."""
    ticket = info["ticket"] if ticket is None else ticket
    kwargs.setdefault("max_size", MAX_FRAME)
    kwargs.setdefault("open_timeout", 10)
    return websockets.connect(info["stream_url"],
                              subprotocols=["avatar.v1", f"avatar.ticket.{ticket}"], **kwargs)


async def read_until(ws, kind: str, *, utterance_id: str | None = None,  # noqa: ANN001
                     timeout_s: float = 20.0) -> tuple[list[dict], list[tuple[dict, bytes]]]:
    """(control messages, binary messages) received until a control message of ``kind`` (for
    ``utterance_id`` when given)."""
    texts: list[dict] = []
    binaries: list[tuple[dict, bytes]] = []
    async with asyncio.timeout(timeout_s):
        while True:
            message = await ws.recv()
            if isinstance(message, bytes):
                binaries.append(unpack(message))
                continue
            data = json.loads(message)
            texts.append(data)
            if data["type"] == kind and (utterance_id is None
                                         or data.get("utterance_id") == utterance_id):
                return texts, binaries


async def wait_free(server, timeout_s: float = 3.0) -> float:
    """Seconds until no session is left."""
    t0 = time.perf_counter()
    while server.state.manager.sessions:
        assert time.perf_counter() - t0 < timeout_s, "the session was not freed"
        await asyncio.sleep(0.01)
    return time.perf_counter() - t0


def free_port() -> int:
    """A TCP port nothing listens on now (for a server that must keep its port)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(coro):  # noqa: ANN001, ANN201
    return asyncio.run(coro)
