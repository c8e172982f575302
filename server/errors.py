"""The server's error tree and the one JSON shape every HTTP error has.

Every 4xx and 5xx body is ``{"error": {"code": str, "message": str}}`` (plus ``retry_after_s`` on
429/503): ours, Starlette's 404/405, FastAPI's 422 and the body limit's 413 alike. The runtime's
``AvatarError`` tree maps onto it here, and onto WebSocket close codes in ``protocol.py``::

    ApiError (status, code)
    ├── Unauthorized      401 unauthorized       missing or wrong API key / ticket
    ├── Forbidden         403 forbidden          Origin not allowed
    ├── NotFound          404 not_found
    ├── Conflict          409 conflict           the session's state does not allow it
    ├── PayloadTooLarge   413 payload_too_large
    ├── UnsupportedMediaType 415 unsupported_media_type   a WHEP offer that is not SDP
    ├── Invalid           422 invalid_request    a value the runtime refused (an SDP offer:
    │                                            invalid_sdp, no_acceptable_codec)
    ├── RateLimited       429 rate_limited       per-key limits (Retry-After)
    └── Unavailable       503 unavailable        no capacity, draining, not ready (Retry-After)
"""

from __future__ import annotations

import logging
import math
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from avatar_runtime.errors import (
    AudioError,
    AvatarError,
    BundleError,
    ParameterError,
    RecognizerUnavailableError,
    RenderError,
    StyleLimitError,
    TextError,
    TTSError,
    TTSUnavailableError,
)

log = logging.getLogger("server")

STATUS_CODES = {400: "bad_request", 401: "unauthorized", 403: "forbidden", 404: "not_found",
                405: "method_not_allowed", 406: "not_acceptable", 409: "conflict",
                413: "payload_too_large", 415: "unsupported_media_type",
                422: "invalid_request", 429: "rate_limited", 500: "internal",
                503: "unavailable"}


class ApiError(Exception):
    """An HTTP error with its JSON code; ``retry_after_s`` adds a ``Retry-After`` header."""

    status = 400
    code = "bad_request"

    def __init__(self, message: str, *, code: str | None = None,
                 retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.retry_after_s = retry_after_s


class Unauthorized(ApiError):
    status, code = 401, "unauthorized"


class Forbidden(ApiError):
    status, code = 403, "forbidden"


class NotFound(ApiError):
    status, code = 404, "not_found"


class Conflict(ApiError):
    status, code = 409, "conflict"


class PayloadTooLarge(ApiError):
    status, code = 413, "payload_too_large"


class UnsupportedMediaType(ApiError):
    status, code = 415, "unsupported_media_type"


class Invalid(ApiError):
    status, code = 422, "invalid_request"


class RateLimited(ApiError):
    status, code = 429, "rate_limited"


class Unavailable(ApiError):
    status, code = 503, "unavailable"


def from_avatar_error(exc: AvatarError) -> ApiError:
    """The HTTP error for a runtime error: bad input is 422, missing engines and bundles 503."""
    if isinstance(exc, RecognizerUnavailableError):
        return Unavailable(str(exc), code="recognizer_unavailable")
    if isinstance(exc, AudioError):
        return Invalid(str(exc), code="invalid_audio")
    if isinstance(exc, TTSUnavailableError):
        return Unavailable(str(exc), code="tts_unavailable")
    if isinstance(exc, (ParameterError, TextError)):
        return Invalid(str(exc))
    if isinstance(exc, TTSError):
        return Invalid(str(exc), code="tts_failed")
    if isinstance(exc, BundleError):
        return Unavailable(str(exc), code="bundle_invalid")
    if isinstance(exc, RenderError):
        return Unavailable(str(exc), code="render_failed")
    if isinstance(exc, StyleLimitError):
        return Conflict(str(exc), code="too_many_styles")
    return Conflict(str(exc))  # e.g. a session that is closed or stopped after an error


def error_body(code: str, message: str, **extra: object) -> dict:
    return {"error": {"code": code, "message": message, **extra}}


def error_response(status: int, code: str, message: str,
                   retry_after_s: float | None = None) -> JSONResponse:
    """The one error response shape (with ``Retry-After`` when given)."""
    headers, extra = {}, {}
    if retry_after_s is not None:
        seconds = max(1, math.ceil(retry_after_s))  # waiting exactly this long is enough
        headers["Retry-After"] = str(seconds)
        extra["retry_after_s"] = seconds
    return JSONResponse(error_body(code, message, **extra), status_code=status, headers=headers)


def api_error_response(exc: ApiError) -> JSONResponse:
    return error_response(exc.status, exc.code, exc.message, exc.retry_after_s)


def validation_message(exc: RequestValidationError) -> str:
    """One sentence for the first problem of a request that failed validation."""
    errors = exc.errors()
    if not errors:
        return "the request is not valid"
    first = errors[0]
    loc = ".".join(str(p) for p in first.get("loc", ()) if p != "body")
    msg = str(first.get("msg", "invalid")).removeprefix("Value error, ")
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{loc + ': ' if loc else ''}{msg}{more}"[:500]


def install_handlers(app: FastAPI) -> None:
    """Route every error the app can raise to the one JSON shape."""

    @app.exception_handler(ApiError)
    async def _api(_: Request, exc: ApiError) -> JSONResponse:
        return api_error_response(exc)

    @app.exception_handler(AvatarError)
    async def _avatar(_: Request, exc: AvatarError) -> JSONResponse:
        return api_error_response(from_avatar_error(exc))

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return error_response(422, "invalid_request", validation_message(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        status = exc.status_code
        code = STATUS_CODES.get(status, f"http_{status}")
        detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(status).phrase
        response = error_response(status, code, detail)
        for name, value in (exc.headers or {}).items():
            response.headers[name] = value
        return response

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        return error_response(500, "internal", "internal server error")
