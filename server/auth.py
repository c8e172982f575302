"""Who may call: API keys on REST, single-use stream tickets, the Origin allow-list, rate windows.

* **API keys** (``Authorization: Bearer <key>``) guard every ``/v1`` and ``/admin`` route when
  keys are configured; with none, the server is open and may only listen on loopback
  (``Settings``). A key is known inside the server only by a short hash (``key_id``), which is
  what per-key limits count and what logs could show.
* **Tickets** let a browser open the stream without holding the key: ``POST /v1/sessions``
  returns one; it is good for one connection to that session only, for ``ticket_ttl_s``. It is
  sent as the WebSocket subprotocol ``avatar.ticket.<ticket>`` (never echoed back: the server
  selects ``avatar.v1``) or as ``?ticket=``; the access log is off, and our own logs never write
  a ticket or a key.
* **Origin**: a browser's handshake must come from an allowed origin: the configured list, or
  the server's own origin (the page it serves; on an open server only under a loopback name,
  which keeps DNS-rebinding pages out). A client without an Origin header is not a browser and
  needs only its ticket, which no page can take from another.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

from server.errors import RateLimited, Unauthorized
from server.settings import Settings, is_loopback

TICKET_PROTOCOL = "avatar.ticket."
PROTOCOL = "avatar.v1"
ANONYMOUS = "anonymous"


def key_id(key: str) -> str:
    """A short, stable, non-secret name for an API key."""
    return "key-" + hashlib.sha256(key.encode()).hexdigest()[:10]


class ApiKeys:
    """The configured keys; ``check(header)`` -> the caller's ``key_id``."""

    def __init__(self, keys: list[str]) -> None:
        self._keys = [k.encode() for k in keys]

    @property
    def open(self) -> bool:
        return not self._keys

    def check(self, authorization: str | None) -> str:
        """The ``key_id`` of the bearer key in ``authorization``.

        Raises:
            Unauthorized: keys are configured and the header is missing or wrong.
        """
        if self.open:
            return ANONYMOUS
        scheme, _, token = (authorization or "").partition(" ")
        if scheme.lower() != "bearer" or not token:
            raise Unauthorized("this server needs an API key: Authorization: Bearer <key>")
        given = token.strip().encode()
        # compare against every key (constant time per key) so timing says nothing
        if not any([hmac.compare_digest(given, k) for k in self._keys]):
            raise Unauthorized("the API key is not valid")
        return key_id(given.decode())


@dataclass
class _Ticket:
    session_id: str
    expires: float


class Tickets:
    """Single-use, short-lived stream tickets (stored as hashes, never logged)."""

    def __init__(self, ttl_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.ttl_s = ttl_s
        self._clock = clock
        self._tickets: dict[str, _Ticket] = {}

    @staticmethod
    def _hash(ticket: str) -> str:
        return hashlib.sha256(ticket.encode()).hexdigest()

    def issue(self, session_id: str) -> str:
        self.sweep()
        ticket = secrets.token_urlsafe(24)
        self._tickets[self._hash(ticket)] = _Ticket(session_id, self._clock() + self.ttl_s)
        return ticket

    def redeem(self, ticket: str | None, session_id: str) -> None:
        """Use ``ticket`` for ``session_id``; it is gone afterwards whatever the outcome.

        Raises:
            Unauthorized: no ticket, an unknown, used or expired one, or one for another session.
        """
        if not ticket:
            raise Unauthorized("the stream needs a ticket (subprotocol avatar.ticket.<ticket> "
                               "or ?ticket=) from POST /v1/sessions")
        entry = self._tickets.pop(self._hash(ticket), None)
        if entry is None or entry.expires < self._clock():
            raise Unauthorized("the ticket is unknown, used or expired")
        if entry.session_id != session_id:
            raise Unauthorized("the ticket is for another session")

    def revoke(self, session_id: str) -> None:
        self._tickets = {h: t for h, t in self._tickets.items() if t.session_id != session_id}

    def sweep(self) -> None:
        now = self._clock()
        self._tickets = {h: t for h, t in self._tickets.items() if t.expires >= now}


def ticket_from(subprotocols: list[str], query_ticket: str | None) -> str | None:
    """The ticket of a handshake: from an ``avatar.ticket.<t>`` subprotocol, else ``?ticket=``."""
    for proto in subprotocols:
        if proto.startswith(TICKET_PROTOCOL):
            return proto[len(TICKET_PROTOCOL):]
    return query_ticket


def origin_allowed(origin: str | None, settings: Settings, *, host: str | None,
                   secure: bool) -> bool:
    """Whether a handshake with this Origin header may proceed (module docstring).

    Args:
        origin: the Origin header (None: not a browser).
        host: the Host header the client addressed the server by.
        secure: the connection is ``wss`` (so a same-origin page is ``https``).
    """
    if origin is None or origin in settings.allowed_origins:
        return True
    parts = urlsplit(origin)
    if parts.scheme != ("https" if secure else "http") or not parts.hostname or not host:
        return False
    if parts.netloc.lower() != host.lower():
        return False
    # same origin as the server: fine behind API keys; an open server only on a loopback
    # name, so a DNS-rebinding page (evil.example resolving to 127.0.0.1) is refused
    return bool(settings.api_keys) or is_loopback(parts.hostname)


class RateWindow:
    """At most ``limit`` events per key in any ``window_s`` (a sliding log; fake-clock testable)."""

    def __init__(self, limit: int, window_s: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.limit, self.window_s, self._clock = limit, window_s, clock
        self._events: dict[str, deque[float]] = {}

    def hit(self, key: str) -> None:
        """Count one event for ``key``.

        Raises:
            RateLimited: ``limit`` events already happened in the window (with Retry-After).
        """
        now = self._clock()
        events = self._events.setdefault(key, deque())
        while events and events[0] <= now - self.window_s:
            events.popleft()
        if len(events) >= self.limit:
            raise RateLimited(f"more than {self.limit} new sessions in {self.window_s:g} s for "
                              "this key", retry_after_s=events[0] + self.window_s - now)
        events.append(now)
        if len(self._events) > 10_000:  # forget idle keys
            self._events = {k: v for k, v in self._events.items() if v}


class TokenBucket:
    """``rate`` messages per second with bursts of ``burst``; ``take()`` False when empty."""

    def __init__(self, rate: float, burst: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self._clock = rate, burst, clock
        self._tokens, self._at = burst, clock()

    def take(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True
