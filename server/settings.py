"""The server's one settings object and the uvicorn flags that go with it.

Every field is read from the environment as ``AVATAR_<FIELD>`` (``AVATAR_MAX_SESSIONS=4``; lists
as JSON, ``AVATAR_API_KEYS='["k1","k2"]'``) or from a ``.env`` file. Nothing is created at import
time: ``create_app(settings)`` takes one (default: ``Settings()``, read from the environment then),
and ``avatar serve`` builds one from the environment and its flags. ``uvicorn_options(settings)``
is the one place the production uvicorn flags live; ``avatar serve`` and the tests' real server
both use it, so tests run what production runs.
"""

from __future__ import annotations

import ipaddress
import json
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

LOOPBACK_NAMES = {"localhost", "ip6-localhost"}


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) only ever means this machine."""
    host = host.strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def default_bundles() -> Path:
    """The directory of ``avatars/default`` (the working directory's, else the checkout's)."""
    from avatar_runtime.cli import default_bundle

    return default_bundle().parent


def default_web_root() -> Path | None:
    """``clients/web`` of the checkout this package is in, if it is there."""
    root = Path(__file__).resolve().parents[1] / "clients" / "web"
    return root if (root / "index.html").is_file() else None


class Settings(BaseSettings):
    """What an operator sets (docs/server.md has the table; every field is ``AVATAR_<FIELD>``)."""

    model_config = SettingsConfigDict(env_prefix="AVATAR_", env_nested_delimiter="__",
                                      env_file=".env", env_ignore_empty=True, extra="ignore",
                                      use_attribute_docstrings=True,
                                      hide_input_in_errors=True)  # keys never in a log

    env: Literal["development", "production"] = "development"
    """``production`` refuses debug fault hooks (``faults``)."""
    host: str = "127.0.0.1"
    """Interface to listen on; anything but loopback needs ``api_keys``."""
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    """TCP port (0: any free port)."""
    public_url: str | None = None
    """The URL clients reach *this* server at (``https://host/pods/avatar-0``); the session's
    ``stream_url`` and ``session_url`` are built on it, so every call about a session reaches
    the replica that holds it (docs/deploy.md). None: the URL of the request."""
    bundles: Path = Field(default_factory=default_bundles)
    """A directory of avatar bundles: each sub-directory with a manifest.json is one avatar, its
    directory name the avatar id."""
    web_root: Path | None = Field(default_factory=lambda: default_web_root())
    """The web client's directory, served at ``/``; none: no page."""
    profile: Literal["cpu", "paper"] = "cpu"
    """Runtime profile: ``cpu`` (onnxruntime CPU) or ``paper`` (CUDA, onnxruntime-gpu)."""
    allow_cpu_fallback: bool = False
    """Let the ``paper`` profile run on the CPU when CUDA is missing (slow; for trying it out)."""
    max_sessions: Annotated[int, Field(ge=1, le=1024)] | Literal["auto"] = "auto"
    """Sessions at once across all keys. ``auto``: what the start-up calibration measured this
    machine holds at ``capacity_duty`` (docs/performance.md); a number overrides it (a warning
    is logged when it exceeds the calibrated capacity)."""
    capacity_duty: Annotated[float, Field(gt=0, le=1)] = 0.3
    """The share of time a session is assumed to speak when ``max_sessions`` is ``auto`` (1.0:
    every session may speak at once and still be real time)."""
    tier: Literal["auto", "full", "light"] = "auto"
    """The renderer's quality tier: ``auto`` picks the best one that holds 25 fps on this
    machine (logged, and exported by ``/readyz`` and ``/metrics``); a name forces that tier."""
    idle_loops: bool = True
    """Listening sessions replay their style's idle loop, rendered once (about 33 MB per style,
    4 styles kept per avatar), instead of rendering every idle frame (docs/runtime.md)."""
    calibrate_s: Annotated[float, Field(gt=0, le=60)] = 2.0
    """Seconds the start-up calibration renders, split over the tiers."""
    max_sessions_per_key: Annotated[int, Field(ge=1, le=1024)] = 2
    """Sessions one API key may hold at once (429 beyond). Without API keys every caller is the
    one key ``anonymous``: the limit is for all of them together."""
    sessions_per_minute_per_key: Annotated[int, Field(ge=1, le=100_000)] = 10
    """Session creations a key may make in any 60 s (429 beyond). Without API keys every caller
    is the one key ``anonymous``: the limit is for all of them together."""
    api_keys: Annotated[list[SecretStr], NoDecode] = []
    """Bearer keys for REST; empty: the API is open, which is only allowed on a loopback host."""
    allowed_origins: Annotated[list[str], NoDecode] = []
    """Origins (``scheme://host[:port]``) a browser may open the stream from, besides the
    server's own, and that may call the REST API cross-origin (CORS, without credentials). A
    connection without an Origin header (not a browser) needs only its ticket."""
    max_text_chars: Annotated[int, Field(ge=1, le=20_000)] = 20_000
    """Longest text of one utterance, counted after normalization (text of more than one
    sentence is spoken sentence by sentence, so its length costs no time to first frame)."""
    max_utterance_s: Annotated[float, Field(gt=0, le=600)] = 30.0
    """Longest utterance given whole (timings, audio, one sentence of text); text of several
    sentences and streamed text may run longer, sentence by sentence, up to 30 minutes."""
    max_body_bytes: Annotated[int, Field(ge=1024, le=64 * 2**20)] = 256 * 1024
    """Largest REST request body; larger gets a JSON 413."""
    max_audio_bytes: Annotated[int, Field(ge=1024, le=16 * 2**20)] = 8 * 2**20
    """Largest encoded audio of one ``say`` (REST: JSON base64 or multipart); its body may be
    this, base64-encoded, plus ``max_body_bytes``. Its length is capped by
    ``max_utterance_s``."""
    max_named_styles: Annotated[int, Field(ge=0, le=1024)] = 32
    """Styles named from examples (``POST /v1/avatars/{id}/styles``) each avatar keeps; they
    live in the process's memory, about 1 KB each."""
    ws_max_message_bytes: Annotated[int, Field(ge=1024, le=2**24)] = 65536
    """Largest WebSocket message a client may send (uvicorn closes 1009 above it)."""
    ticket_ttl_s: Annotated[float, Field(gt=0, le=600)] = 30.0
    """How long a stream ticket is valid; a session nobody connects to ends when it lapses."""
    idle_timeout_s: Annotated[float, Field(gt=0, le=86_400)] = 300.0
    """A connected session with no utterance and no client message for this long is closed."""
    max_session_s: Annotated[float, Field(gt=0, le=7 * 86_400)] = 8 * 3600.0
    """The longest a session may last, however busy (its stream closes 1008 then)."""
    drain_timeout_s: Annotated[float, Field(ge=0, le=3600)] = 30.0
    """How long a drain waits for running utterances before closing sessions with 1012."""
    stream_bitrate: Annotated[int, Field(ge=50_000, le=50_000_000)] = 1_000_000
    """Target bits per second of an encoded (WebM) stream."""
    send_queue_frames: Annotated[int, Field(ge=1, le=64)] = 4
    """Video frames that may wait for one slow connection; the oldest is dropped beyond."""
    slow_client_lag_s: Annotated[float, Field(gt=0, le=60)] = 2.0
    """A connection whose oldest waiting message is this far behind the stream is closed 1013."""
    send_timeout_s: Annotated[float, Field(gt=0, le=60)] = 2.0
    """One WebSocket send that takes longer closes the connection 1013."""
    control_messages_per_s: Annotated[float, Field(gt=0, le=10_000)] = 20.0
    """Sustained client messages per second per connection (bursts of twice that); a flood
    closes 1008."""
    ws_ping_interval_s: Annotated[float, Field(gt=0, le=600)] = 5.0
    """The server pings every connection this often."""
    ws_ping_timeout_s: Annotated[float, Field(gt=0, le=600)] = 10.0
    """A connection that has not answered a ping for this long is closed (1011)."""
    webrtc_stun_urls: Annotated[list[str], NoDecode] = []
    """STUN servers WHEP peers gather through (``stun:host:port``); none: host candidates only,
    enough on a LAN or loopback."""
    webrtc_turn_urls: Annotated[list[str], NoDecode] = []
    """TURN servers (``turn:host:port?transport=udp``) with the username and credential below,
    for peers behind NATs that STUN cannot cross."""
    webrtc_turn_username: str | None = None
    webrtc_turn_credential: SecretStr | None = None
    webrtc_connect_timeout_s: Annotated[float, Field(gt=0, le=120)] = 15.0
    """A WHEP peer that has not connected (ICE and DTLS) this long after its answer is closed
    and its session freed."""
    webrtc_consent_interval_s: Annotated[float, Field(gt=0, le=60)] = 5.0
    """ICE consent checks (RFC 7675) run about this far apart; a peer that misses 6 in a row
    has gone, and its session is freed within 6 x (1.2 x this + 0.5 s): 39 s by default."""
    graceful_shutdown_s: Annotated[float, Field(ge=0, le=3600)] = 20.0
    """After the drain, how long uvicorn waits for connections before it exits anyway."""
    forwarded_allow_ips: str = "127.0.0.1"
    """Proxies whose X-Forwarded-* headers are trusted."""
    access_log: bool = False
    """uvicorn's access log (off: request lines would show whatever a client put in a URL)."""
    faults: bool = False
    """Debug fault hooks (``POST /debug/faults``) for reliability tests; refused in production."""
    seed: int | None = None
    """Seeds every session's motion (tests); None: random."""

    @field_validator("api_keys", "allowed_origins", "webrtc_stun_urls", "webrtc_turn_urls",
                     mode="before")
    @classmethod
    def _list_from_env(cls, value: Any) -> Any:
        """A JSON list (``'["k1","k2"]'``) or comma-separated values (``k1,k2``)."""
        if not isinstance(value, str):
            return value
        text = value.strip()
        if text.startswith("["):
            try:
                return json.loads(text)
            except json.JSONDecodeError as e:
                raise ValueError(f"not a JSON list ({e.msg} at character {e.pos})") from None
        return [item.strip() for item in text.split(",") if item.strip()]

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if not self.api_keys and not is_loopback(self.host):
            raise ValueError(f"serving on {self.host} without API keys would be open to the "
                             "network; set AVATAR_API_KEYS or serve on 127.0.0.1")
        if self.faults and self.env == "production":
            raise ValueError("AVATAR_FAULTS is a debug switch and is refused with "
                             "AVATAR_ENV=production")
        if self.public_url is not None and (not self.public_url.startswith(("http://",
                                                                             "https://"))
                                            or self.public_url.endswith("/")):
            raise ValueError(f"public_url {self.public_url!r} must be http(s)://host[/path] "
                             "without a trailing slash")
        for url in self.webrtc_stun_urls + self.webrtc_turn_urls:
            if not url.startswith(("stun:", "stuns:", "turn:", "turns:")):
                raise ValueError(f"ICE server {url!r} must be a stun:, stuns:, turn: or turns: URL")
        if self.webrtc_turn_urls and (self.webrtc_turn_username is None
                                      or self.webrtc_turn_credential is None):
            raise ValueError("webrtc_turn_urls need webrtc_turn_username and "
                             "webrtc_turn_credential")
        for origin in self.allowed_origins:
            if origin == "*" or "://" not in origin or origin.endswith("/"):
                raise ValueError(f"allowed origin {origin!r} must be scheme://host[:port] "
                                 "(no wildcard, no trailing slash)")
        return self

    def key_values(self) -> list[str]:
        return [k.get_secret_value() for k in self.api_keys]


def _kind_name(annotation: Any) -> str:
    """``int`` for ``Annotated[int, ...]``, the quoted values of a ``Literal``."""
    if get_origin(annotation) is Literal:
        return " or ".join(f"`{v}`" for v in get_args(annotation))
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    return getattr(annotation, "__name__", str(annotation))


def settings_reference() -> str:
    """The Markdown table of every setting (docs/server.md embeds it; a test keeps it current)."""
    rows = ["| variable | type | default | what |", "|---|---|---|---|"]
    for name, info in Settings.model_fields.items():
        if info.default_factory is not None:
            default = {"bundles": "`avatars/`", "web_root": "`clients/web/`"}.get(name,
                                                                               "(computed)")
        else:
            default = f"`{json.dumps(info.default)}`" if info.default is not None else "none"
        if get_origin(info.annotation) is Literal:
            kind = " or ".join(f"`{a}`" for a in get_args(info.annotation))
        elif get_origin(info.annotation) is Union and any(
                get_origin(a) is Literal for a in get_args(info.annotation)):
            kind = " or ".join(_kind_name(a) for a in get_args(info.annotation))
        else:
            kind = getattr(info.annotation, "__name__", None) or str(info.annotation)
            kind = {"list": "JSON list or a,b"}.get(kind, kind).replace("|", "or")
        doc = " ".join((info.description or "").split()).replace("|", "\\|")
        rows.append(f"| `AVATAR_{name.upper()}` | {kind} | {default} | {doc} |")
    return "\n".join(rows) + "\n"


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """The uvicorn ``Config`` arguments production runs with (RELIABILITY.md item 4)."""
    return {
        "host": settings.host,
        "port": settings.port,
        "ws": "websockets-sansio",
        "ws_max_size": settings.ws_max_message_bytes,
        "ws_per_message_deflate": False,
        "ws_ping_interval": settings.ws_ping_interval_s,
        "ws_ping_timeout": settings.ws_ping_timeout_s,
        "timeout_graceful_shutdown": settings.graceful_shutdown_s,
        "server_header": False,
        "proxy_headers": True,
        "forwarded_allow_ips": settings.forwarded_allow_ips,
        "access_log": settings.access_log,
        "lifespan": "on",
        "log_level": "info",
    }
