"""An async client of the avatar server: REST with httpx, the stream with websockets.

    async with AvatarClient("http://127.0.0.1:8000", api_key=None) as client:
        print(await client.avatars())
        async with await client.session(style="happy", tts=True) as session:
            said = await session.say("Hello there!")
            async for item in session.utterance(said["utterance_id"]):
                ...   # Packet (video / audio) or dict (a text message)

A session whose stream the server closes with 1012 (it is restarting or draining) is gone; the
``Session.reconnect`` method makes a new one with the same options, retrying with exponential
backoff (and the server's ``Retry-After``) until the server takes it.
"""

from __future__ import annotations

import asyncio
import json
import random
from collections.abc import AsyncIterator
from typing import Any

import httpx
import websockets
from websockets.exceptions import ConnectionClosed

from clients.python.avatar_client.wire import Packet, read_packet

MAX_MESSAGE = 2**24
"""The client's largest message: far above one 512 px RGBA frame (1 MiB + header)."""
RESTART = 1012


def style(preset: str | list[float] | tuple[float, float], intensity: float | None = None
          ) -> str | list[float] | dict[str, Any]:
    """A style for ``session``, ``say`` and ``set_style``: a preset name or a point of the
    style map, at an ``intensity`` (0: the avatar's neutral style, 1: the style itself, up to
    1.5; None: the server's default, 1)."""
    if intensity is None:
        return preset if isinstance(preset, str) else list(preset)
    key = "preset" if isinstance(preset, str) else "point"
    return {key: preset if isinstance(preset, str) else list(preset), "intensity": intensity}


class ClientError(Exception):
    """The server refused a request; ``status`` and ``code`` are its HTTP status and error code."""

    def __init__(self, status: int, code: str, message: str,
                 retry_after_s: float | None = None) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status, self.code, self.retry_after_s = status, code, retry_after_s


class StreamClosed(Exception):  # noqa: N818 (it is what happened, not a failure of ours)
    """The server closed the stream: ``code`` (1000, 1008, ...) and its last error message."""

    def __init__(self, code: int, error: dict | None) -> None:
        detail = "" if error is None else f": {error.get('code')} {error.get('message', '')}"
        super().__init__(f"stream closed with {code}{detail}")
        self.code, self.error = code, error

    @property
    def restart(self) -> bool:
        """The server is going away (1012): reconnect, to it or another replica."""
        return self.code == RESTART


def _raise_for(response: httpx.Response) -> dict:
    if response.status_code < 400:
        return response.json() if response.content else {}
    try:
        error = response.json()["error"]
    except (ValueError, KeyError, TypeError):
        error = {"code": f"http_{response.status_code}", "message": response.text[:200]}
    retry = response.headers.get("Retry-After")
    raise ClientError(response.status_code, error.get("code", "error"),
                      error.get("message", ""), float(retry) if retry else None)


class AvatarClient:
    """The server at ``base_url`` (``http(s)://host:port``), with an optional API key."""

    def __init__(self, base_url: str, api_key: str | None = None, *,
                 timeout_s: float = 60.0) -> None:
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.http = httpx.AsyncClient(base_url=base_url.rstrip("/"), headers=headers,
                                      timeout=timeout_s)

    async def __aenter__(self) -> AvatarClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.http.aclose()

    async def request(self, method: str, path: str, **kwargs: Any) -> dict:
        return _raise_for(await self.http.request(method, path, **kwargs))

    async def avatars(self) -> dict:
        """``{"avatars": [...], "default": id}``."""
        return await self.request("GET", "/v1/avatars")

    async def avatar(self, avatar_id: str) -> dict:
        return await self.request("GET", f"/v1/avatars/{avatar_id}")

    async def name_style(self, avatar_id: str, name: str, params: Any) -> dict:
        """Name the style of a reference performance: ``params`` (frames, 518) at the avatar's
        fps (a sidecar's ``params``, 2.5 to 60 s) -> ``{name, frames, z_style}``. The name then
        works as a preset on this server process."""
        rows = [[float(v) for v in row] for row in params]
        return await self.request("POST", f"/v1/avatars/{avatar_id}/styles",
                                  json={"name": name, "params": rows})

    async def named_styles(self, avatar_id: str) -> dict:
        """``{"styles": [{name, frames, z_style}], "cap": n}``: the styles named from examples."""
        return await self.request("GET", f"/v1/avatars/{avatar_id}/styles")

    async def forget_style(self, avatar_id: str, name: str) -> None:
        """Forget a named style (``ClientError`` 404 if there is none)."""
        await self.request("DELETE", f"/v1/avatars/{avatar_id}/styles/{name}")

    async def session(self, **options: Any) -> Session:
        """Create a session (``avatar``, ``style``, ``tts``, ``sidecar``) and open its stream."""
        session = Session(self, options)
        await session.open()
        return session


class Session:
    """One server session and its stream (see the module docstring)."""

    def __init__(self, client: AvatarClient, options: dict[str, Any]) -> None:
        self.client, self.options = client, {k: v for k, v in options.items() if v is not None}
        self.info: dict = {}
        self.ready: dict = {}
        self.ws: Any = None
        self.last_error: dict | None = None

    @property
    def id(self) -> str:
        return self.info["session_id"]

    async def open(self) -> None:
        self.info = await self.client.request("POST", "/v1/sessions", json=self.options)
        self.ws = await websockets.connect(
            self.info["stream_url"], max_size=MAX_MESSAGE, compression=None,
            subprotocols=["avatar.v1", f"avatar.ticket.{self.info['ticket']}"])
        self.ready = json.loads(await self.ws.recv())

    async def reconnect(self, *, attempts: int = 10, first_delay_s: float = 0.5,
                        max_delay_s: float = 10.0) -> None:
        """A new session with the same options, after a 1012 (backoff with jitter).

        Raises:
            ClientError / OSError: the server still refused after ``attempts`` tries.
        """
        await self._drop_socket()
        delay = first_delay_s
        for attempt in range(attempts):
            try:
                await self.open()
                return
            except ClientError as exc:
                if exc.status not in (429, 503) or attempt == attempts - 1:
                    raise
                wait = exc.retry_after_s or delay
            except (OSError, httpx.HTTPError, websockets.InvalidHandshake):
                if attempt == attempts - 1:
                    raise
                wait = delay
            await asyncio.sleep(min(max_delay_s, wait) * (0.8 + 0.4 * random.random()))
            delay = min(max_delay_s, delay * 2)

    async def say(self, text: str | None = None, **utterance: Any) -> dict:
        """Queue an utterance (``text`` or ``phonemes`` / ``visemes`` / ..., ``style``,
        ``tts``); returns ``{utterance_id, duration_s, frames, visemes}``."""
        body = ({"text": text} if text is not None else {}) | utterance
        return await self.client.request("POST", f"/v1/sessions/{self.id}/say", json=body)

    async def say_audio(self, audio: bytes, *, transcript: str | None = None,
                        style: str | dict | None = None) -> dict:
        """Queue a recording (any container the server reads: WAV, FLAC, MP3, Ogg/WebM Opus,
        AAC/M4A) as a multipart upload; the mouth follows it and the stream carries it back.
        ``style``: a preset name or a style object (sent as JSON). Returns the ``say`` reply
        with ``alignment`` and ``transcript``."""
        if style is not None and not isinstance(style, str):
            style = json.dumps(style)
        data = {k: v for k, v in (("transcript", transcript), ("style", style)) if v}
        return await self.client.request("POST", f"/v1/sessions/{self.id}/say/audio",
                                         files={"audio": ("audio", audio)}, data=data)

    async def start_audio(self, *, sample_rate_hz: int = 16000, fmt: str = "pcm_s16le",
                          style: Any = None) -> None:
        """Open a live-audio utterance; its ``queued`` reply (with the id) comes on the
        stream. Then ``send_audio`` each chunk and ``end`` it."""
        message = {"type": "audio_start", "format": fmt, "sample_rate_hz": sample_rate_hz}
        await self.send(message | ({"style": style} if style is not None else {}))

    async def send_audio(self, chunk: bytes) -> None:
        """One chunk of live audio (PCM s16le bytes, or one Opus packet)."""
        await self.ws.send(chunk)

    async def append(self, utterance_id: str, text: str) -> None:
        """More text for an utterance opened with ``send({"type": "say", ..., "more": True})``."""
        await self.send({"type": "append", "utterance_id": utterance_id, "text": text})

    async def end(self, utterance_id: str) -> None:
        """No more input for an open utterance (streamed text or live audio)."""
        await self.send({"type": "end", "utterance_id": utterance_id})

    async def interrupt(self, utterance_id: str | None = None) -> list[str]:
        body = {} if utterance_id is None else {"utterance_id": utterance_id}
        reply = await self.client.request("POST", f"/v1/sessions/{self.id}/interrupt",
                                          json=body)
        return reply["interrupted"]

    async def send(self, message: dict) -> None:
        """A text message over the stream (``say``, ``append``, ``end``, ``audio_start``,
        ``interrupt``, ``set_style``, ``ping``)."""
        await self.ws.send(json.dumps(message))

    async def messages(self) -> AsyncIterator[Packet | dict]:
        """Everything the server sends, until it closes the stream.

        Raises:
            StreamClosed: the server closed it (``restart`` tells a 1012 apart).
        """
        try:
            while True:
                message = await self.ws.recv()
                if isinstance(message, bytes):
                    yield read_packet(message)
                    continue
                data = json.loads(message)
                if data.get("type") == "error":
                    self.last_error = data
                yield data
        except ConnectionClosed as exc:
            code = exc.rcvd.code if exc.rcvd is not None else 1006
            raise StreamClosed(code, self.last_error) from None

    async def utterance(self, utterance_id: str) -> AsyncIterator[Packet | dict]:
        """The stream from now until the utterance has ended (or was interrupted)."""
        async for item in self.messages():
            yield item
            if isinstance(item, dict) and item.get("type") in ("ended", "interrupted") \
                    and item.get("utterance_id") == utterance_id:
                return

    async def _drop_socket(self) -> None:
        if self.ws is not None:
            await self.ws.close()
            self.ws = None

    async def close(self) -> None:
        """End the session (DELETE) and close the stream."""
        if self.info:
            try:
                await self.client.request("DELETE", f"/v1/sessions/{self.id}")
            except (ClientError, httpx.HTTPError):
                pass  # already gone (closed by the server, or it restarted)
        await self._drop_socket()

    async def __aenter__(self) -> Session:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
