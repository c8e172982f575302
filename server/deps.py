"""Route dependencies: the shared state, the caller's key, and the error models for OpenAPI."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel

from server.app import ServerState

_bearer = HTTPBearer(auto_error=False, description="An API key (AVATAR_API_KEYS); none "
                     "needed when the server runs without keys on loopback.")


def get_state(request: Request) -> ServerState:
    return request.app.state.server


State = Annotated[ServerState, Depends(get_state)]


def require_key(state: State, credentials: Annotated[HTTPAuthorizationCredentials | None,
                                                     Depends(_bearer)]) -> str:
    """The caller's ``key_id`` (``anonymous`` on an open server); 401 otherwise."""
    header = None if credentials is None else f"{credentials.scheme} {credentials.credentials}"
    return state.keys.check(header)


Key = Annotated[str, Depends(require_key)]


class ErrorDetail(BaseModel):
    code: str
    message: str
    retry_after_s: int | None = None


class ErrorResponse(BaseModel):
    """Every 4xx/5xx body."""

    error: ErrorDetail


_DESCRIPTIONS = {400: "Bad request", 401: "Missing or wrong API key (or ticket)",
                 403: "Origin not allowed", 404: "Not found",
                 409: "Conflict with the session's state", 413: "Request body too large",
                 415: "Unsupported media type",
                 422: "Invalid request", 429: "Per-key limit (Retry-After)",
                 503: "No capacity, draining, or not ready (Retry-After)"}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route can answer (plus 400, 413, 422)."""
    wanted = sorted({*codes, 400, 413, 422})
    return {code: {"model": ErrorResponse, "description": _DESCRIPTIONS[code]}
            for code in wanted}


AUTH = (401,)
