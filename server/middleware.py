"""ASGI middleware: the request-body limit with a JSON 413.

FastAPI does not pass Starlette's body limit through, and Starlette's own 413 is plain text, so
this sits outermost: a ``Content-Length`` over the limit is refused without buffering anything; a
chunked body is read up to the limit (never more is buffered, so a 1 GB upload costs at most the
limit in memory) and refused the moment it passes it. Below the limit the body is replayed to the
app unchanged.

Before a 413 the rest of the body is read and thrown away (up to ``DRAIN_BYTES`` or
``DRAIN_S``; never buffered): a client still sending (Python's urllib, a browser) would
otherwise get a connection reset instead of the 413 (uvicorn stops reading once the response
is out, so the draining comes first).
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from server.errors import error_body

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]
DRAIN_BYTES = 64 * 2**20
"""The most of a refused body read (and discarded) so that its sender sees the 413."""
DRAIN_S = 10.0
"""The longest a refused body is drained."""


async def drain(receive: Receive, more: bool) -> None:
    """Read and discard the rest of a refused request body (bounded in bytes and time)."""
    import asyncio

    left = DRAIN_BYTES
    try:
        async with asyncio.timeout(DRAIN_S):
            while more and left > 0:
                message = await receive()
                if message["type"] != "http.request":
                    return
                left -= len(message.get("body", b""))
                more = message.get("more_body", False)
    except TimeoutError:
        return


async def send_json_error(send: Send, status: int, code: str, message: str) -> None:
    body = json.dumps(error_body(code, message)).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """Refuse HTTP request bodies over ``max_bytes`` with a JSON 413; paths ending in one of
    ``large_suffixes`` (the ones that take audio) may send ``large_bytes``."""

    def __init__(self, app: ASGIApp, max_bytes: int, large_bytes: int = 0,
                 large_suffixes: tuple[str, ...] = ()) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.large_bytes = max(large_bytes, max_bytes)
        self.large_suffixes = large_suffixes

    def _too_large(self, limit: int) -> str:
        return f"the request body is over the limit of {limit} bytes"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        limit = self.large_bytes if path.endswith(self.large_suffixes) else self.max_bytes
        length = dict(scope.get("headers") or ()).get(b"content-length")
        if length is not None:
            try:
                declared = int(length[:20])
            except ValueError:
                await send_json_error(send, 400, "bad_request", "Content-Length is not a number")
                return
            if declared > limit:
                await drain(receive, True)
                await send_json_error(send, 413, "payload_too_large", self._too_large(limit))
                return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await drain(receive, message.get("more_body", False))
                await send_json_error(send, 413, "payload_too_large", self._too_large(limit))
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        body, replayed = b"".join(chunks), False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)
