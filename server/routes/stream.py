"""``WS /v1/sessions/{id}/stream``: the handshake checks, then the session's ``Connection``.

Every refusal happens before ``accept()``, as an HTTP response in the one JSON error shape
(RELIABILITY.md: uvicorn never refuses an upgrade itself): 403 for an Origin outside the
allow-list, 401 for a missing, used, expired or foreign ticket, 503 while draining, 409 when the
session already has its stream. A server without the denial extension gets close 1008.
"""

from __future__ import annotations

import logging

from fastapi import APIRouter, WebSocket

from server.auth import PROTOCOL, origin_allowed, ticket_from
from server.errors import ApiError, Conflict, Forbidden, Unavailable, api_error_response
from server.stream import Connection

router = APIRouter()
log = logging.getLogger("server")


@router.websocket("/v1/sessions/{session_id}/stream")
async def stream(ws: WebSocket, session_id: str) -> None:
    state = ws.app.state.server
    try:
        if not origin_allowed(ws.headers.get("origin"), state.settings,
                              host=ws.headers.get("host"), secure=ws.url.scheme == "wss"):
            raise Forbidden("this Origin may not open the stream (AVATAR_ALLOWED_ORIGINS)",
                            code="origin_not_allowed")
        offered = list(ws.scope.get("subprotocols") or [])
        state.tickets.redeem(ticket_from(offered, ws.query_params.get("ticket")), session_id)
        if state.manager.draining:
            raise Unavailable("the server is draining", code="draining", retry_after_s=5)
        session = state.manager.get(session_id)
        if session.connection is not None:
            raise Conflict("this session already has a stream")
    except ApiError as exc:
        state.metrics.ws_close.labels(f"http_{exc.status}").inc()
        await _deny(ws, exc)
        return
    connection = Connection(ws, session, state)
    session.connection = connection
    session.touch()
    await connection.run(subprotocol=PROTOCOL if PROTOCOL in offered else None)


async def _deny(ws: WebSocket, exc: ApiError) -> None:
    try:
        await ws.send_denial_response(api_error_response(exc))
    except RuntimeError:  # no denial extension: the closest close code
        await ws.close(1008, exc.code)
