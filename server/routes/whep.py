"""WHEP (RFC 9725): ``POST /v1/sessions/{id}/whep`` with an SDP offer plays the session over
WebRTC (``server.webrtc``, docs/protocol.md §6).

The offer comes with the session's ticket, as for the WebSocket (``Authorization: Bearer
<ticket>``, the WHEP way, or ``?ticket=``), and the same checks: Origin, the ticket (once, this
session only), draining, and one stream a session. The offer is checked before the ticket is
spent, so a malformed one (400 ``invalid_sdp``) or one without VP8/H.264 and Opus (422
``no_acceptable_codec``) can be fixed and sent again. The answer (201, ``application/sdp``) holds
every host candidate: no trickle ICE, so ``PATCH`` on the resource is 405. ``DELETE`` on the
``Location`` it names (a capability URL) ends the session.
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response

from server.auth import origin_allowed
from server.deps import State, errors
from server.errors import (
    ApiError,
    Conflict,
    Forbidden,
    NotFound,
    Unavailable,
    UnsupportedMediaType,
)
from server.protocol import CloseCode, StreamClose
from server.webrtc import RtcConnection, check_offer, open_peer

router = APIRouter(prefix="/v1/sessions", tags=["webrtc"])
SessionId = Annotated[str, Path(max_length=64)]
SDP = "application/sdp"
MAX_OFFER_BYTES = 64 * 1024


def _ticket(request: Request, query: str | None) -> str | None:
    auth = request.headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else query


@router.post("/{session_id}/whep", status_code=201, response_class=Response,
             summary="WHEP: post an SDP offer (recvonly video and audio, optionally a data "
                     "channel) and get the answer; the session then plays over WebRTC",
             responses={201: {"content": {SDP: {}}, "description": "the SDP answer; "
                              "Location: the WHEP resource (DELETE ends the session)"},
                        **errors(401, 403, 404, 409, 415, 503)})
async def offer(state: State, request: Request, session_id: SessionId,
                ticket: Annotated[str | None, Query(max_length=256)] = None) -> Response:
    if not origin_allowed(request.headers.get("origin"), state.settings,
                          host=request.headers.get("host"),
                          secure=request.url.scheme == "https"):
        raise Forbidden("this Origin may not open the stream (AVATAR_ALLOWED_ORIGINS)",
                        code="origin_not_allowed")
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != SDP:
        raise UnsupportedMediaType(f"a WHEP offer is {SDP}, not {kind or 'untyped'}")
    body = await request.body()
    if len(body) > MAX_OFFER_BYTES:
        raise ApiError(f"an offer of {len(body)} bytes is over {MAX_OFFER_BYTES}",
                       code="invalid_sdp")
    try:
        sdp = body.decode("utf-8")
    except UnicodeDecodeError:
        raise ApiError("the offer is not UTF-8 text", code="invalid_sdp") from None
    check_offer(sdp)
    state.tickets.redeem(_ticket(request, ticket), session_id)
    if state.manager.draining:
        raise Unavailable("the server is draining", code="draining", retry_after_s=5)
    session = state.manager.get(session_id)
    if session.connection is not None:
        raise Conflict("this session already has a stream")
    peer, answer = await open_peer(state, session, sdp)
    return Response(answer, status_code=201, media_type=SDP,
                    headers={"Location": f"/v1/sessions/{session_id}/whep/{peer.resource}"})


@router.delete("/{session_id}/whep/{resource}", status_code=204, response_class=Response,
               summary="End a WHEP session (its Location)", responses=errors(404))
async def end(state: State, session_id: SessionId,
              resource: Annotated[str, Path(max_length=64)]) -> Response:
    session = state.manager.sessions.get(session_id)
    connection = None if session is None else session.connection
    if not (isinstance(connection, RtcConnection)
            and secrets.compare_digest(connection.resource, resource)):
        raise NotFound("no such WHEP resource")
    await state.manager.end(session, StreamClose(CloseCode.NORMAL, "deleted",
                                                 "the WHEP resource was deleted"), "deleted")
    return Response(status_code=204)
