"""``AvatarVideoService``: the avatar server's face for a pipecat bot.

    transport.input() -> ... -> tts -> AvatarVideoService(url=...) -> transport.output()

It takes the pipeline's TTS audio (``TTSAudioRawFrame``) and streams it to the server as a live
utterance (``audio_start``, the chunks, ``end`` at ``TTSStoppedFrame``) over our Python client's
WebSocket. The server's stream comes back paced in real time: each frame slot's speech chunk,
then its picture. The service pushes them downstream as they come, ``TTSAudioRawFrame`` (at the
pipeline's output rate) then ``OutputImageRawFrame``, so the transport plays them in sync; between
turns the avatar idles and its frames keep coming. The TTS audio itself is not forwarded: the
avatar's stream carries it back beside the mouth that says it.

* **Interruptions** (``InterruptionFrame``): the avatar is told at once, and the frames of the
  cut utterance still on their way are dropped, so it stops within a frame period.
* **Styles:** ``style=`` when made, or an ``AvatarStyleFrame`` anywhere upstream, or
  ``set_style()``: a preset name, a point of the style map, or a style object
  (docs/protocol.md).
* **Restarts:** when the server's stream ends (a 1012 restart, a drop), the service makes a new
  session with backoff and goes on; the turn that was speaking is lost, later ones play.

Word timestamps from a TTS are not needed: the server aligns the mouth to the audio itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import random
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
from av.audio.frame import AudioFrame
from av.audio.resampler import AudioResampler
from pipecat.frames.frames import (
    CancelFrame,
    ControlFrame,
    EndFrame,
    Frame,
    InterruptionFrame,
    OutputImageRawFrame,
    StartFrame,
    TTSAudioRawFrame,
    TTSStoppedFrame,
)
from pipecat.processors.frame_processor import (
    FrameDirection,
    FrameProcessor,
    FrameProcessorSetup,
)
from websockets.exceptions import ConnectionClosed, InvalidHandshake

from clients.python.avatar_client import AvatarClient, ClientError, Session, StreamClosed

log = logging.getLogger("avatar_pipecat")
SERVER_RATE_HZ = 22050
"""The rate of the audio the server streams back (docs/protocol.md, section 2)."""
CHUNK_BYTES = 32_000
"""The largest live-audio message sent (the server's limit is 64 KiB a message, and 200
messages a second: 1 s of 16 kHz audio, 0.67 s at 24 kHz, in one)."""
FIRST_CONNECT_S = 10.0
"""How long the first turn waits for the first session (a bot may greet before it is open)."""


@dataclass
class AvatarStyleFrame(ControlFrame):
    """Speak in ``style`` from now on (a preset name, ``[x, y]``, or a style object)."""

    style: Any = None


class AvatarVideoService(FrameProcessor):
    """The avatar as a pipecat video service (module docstring)."""

    def __init__(self, *, url: str, api_key: str | None = None, avatar: str | None = None,
                 style: Any = None, background: tuple[int, int, int] | None = (0, 0, 0),
                 max_retry_delay_s: float = 5.0, **kwargs: Any) -> None:
        """
        Args:
            url: the avatar server (``http://127.0.0.1:8000``).
            api_key: its API key, if it has keys.
            avatar: the avatar id; None: the server's default.
            style: the style the session starts in.
            background: the colour the matte composites over (pipecat frames are RGB); None
                keeps RGBA frames.
            max_retry_delay_s: the longest wait between reconnection attempts.
        """
        super().__init__(**kwargs)
        self._url, self._api_key, self._avatar = url, api_key, avatar
        self._style, self._background = style, background
        self._max_delay = max_retry_delay_s
        self._client: AvatarClient | None = None
        self._session: Session | None = None
        self._reader: asyncio.Task | None = None
        self._connected = asyncio.Event()
        self._out_rate = SERVER_RATE_HZ
        self._resampler: AudioResampler | None = None
        self._live: str | None = None
        """The open live utterance's id, once its ``queued`` reply came."""
        self._opened: str | None = None
        """The request id of the ``audio_start`` sent for this turn (None: none open)."""
        self._end_wanted = False
        self._dropped: set[str] = set()
        self._requests = itertools.count(1)
        self.reconnects = 0

    # --- lifecycle ------------------------------------------------------------------------

    async def setup(self, setup: FrameProcessorSetup) -> None:
        await super().setup(setup)
        self._out_rate = setup.audio_out_sample_rate or SERVER_RATE_HZ

    async def _start(self, frame: StartFrame) -> None:
        if self._out_rate != SERVER_RATE_HZ:
            self._resampler = AudioResampler("s16", "mono", self._out_rate)
        self._client = AvatarClient(self._url, api_key=self._api_key)
        await self._client.__aenter__()
        self._reader = self.create_task(self._read())

    async def _stop(self) -> None:
        if self._reader is not None:
            await self.cancel_task(self._reader)
            self._reader = None
        if self._session is not None:
            with contextlib.suppress(ClientError, httpx.HTTPError, OSError):
                await self._session.close()
            self._session = None
        if self._client is not None:
            await self._client.__aexit__(None, None, None)
            self._client = None

    async def set_style(self, style: Any) -> None:
        """Speak in ``style`` from now on (kept for the sessions a reconnection makes)."""
        self._style = style
        if self._session is not None and self._connected.is_set():
            await self._session.send({"type": "set_style", "style": style})

    # --- the pipeline's frames ------------------------------------------------------------

    async def process_frame(self, frame: Frame, direction: FrameDirection) -> None:
        await super().process_frame(frame, direction)
        if isinstance(frame, StartFrame):
            await self.push_frame(frame, direction)
            await self._start(frame)
        elif isinstance(frame, (EndFrame, CancelFrame)):
            await self._stop()
            await self.push_frame(frame, direction)
        elif isinstance(frame, TTSAudioRawFrame):
            await self._speak(frame)
        elif isinstance(frame, TTSStoppedFrame):
            await self._end_turn()
            await self.push_frame(frame, direction)
        elif isinstance(frame, InterruptionFrame):
            await self._interrupt()
            await self.push_frame(frame, direction)
        elif isinstance(frame, AvatarStyleFrame):
            await self.set_style(frame.style)
        else:
            await self.push_frame(frame, direction)

    async def _speak(self, frame: TTSAudioRawFrame) -> None:
        """One chunk of the bot's speech to the server (a turn opens with its first)."""
        if not self._connected.is_set() and self.reconnects == 0:
            with contextlib.suppress(TimeoutError):  # the first session may still be opening
                await asyncio.wait_for(self._connected.wait(), FIRST_CONNECT_S)
        if self._session is None or not self._connected.is_set():
            return  # reconnecting: this turn is lost
        pcm = np.frombuffer(frame.audio, np.int16)
        if frame.num_channels > 1:
            pcm = pcm.reshape(-1, frame.num_channels).mean(axis=1).astype(np.int16)
        try:
            if self._opened is None:
                self._opened = f"pipecat-{next(self._requests)}"
                self._live, self._end_wanted = None, False
                message = {"type": "audio_start", "format": "pcm_s16le",
                           "sample_rate_hz": frame.sample_rate, "request_id": self._opened}
                await self._session.send(message | ({"style": self._style}
                                                    if self._style is not None else {}))
            data = pcm.tobytes()  # a TTS may push seconds at once: the server takes 64 KiB
            for i in range(0, len(data), CHUNK_BYTES):
                await self._session.send_audio(data[i:i + CHUNK_BYTES])
        except (OSError, ConnectionClosed):
            pass  # the reader sees the stream go and reconnects

    async def _end_turn(self) -> None:
        if self._opened is None:
            return
        if self._live is None:
            self._end_wanted = True  # sent when the queued reply names the utterance
            return
        await self._send({"type": "end", "utterance_id": self._live})
        self._opened = self._live = None

    async def _interrupt(self) -> None:
        if self._live is not None:
            self._dropped.add(self._live)
        await self._send({"type": "interrupt"})
        self._opened = self._live = None
        self._end_wanted = False

    async def _send(self, message: dict) -> None:
        if self._session is not None and self._connected.is_set():
            with contextlib.suppress(OSError, ConnectionClosed):
                await self._session.send(message)

    # --- the avatar's stream --------------------------------------------------------------

    async def _read(self) -> None:
        """The stream into frames, for as long as the pipeline runs; a stream that ends is
        replaced by a new session (with backoff)."""
        delay = 0.25
        while True:
            try:
                await self._open()
                delay = 0.25
                async for item in self._session.messages():
                    await self._deliver(item)
            except (StreamClosed, OSError, ClientError, httpx.HTTPError, ConnectionClosed,
                    InvalidHandshake) as exc:
                log.warning("avatar stream ended (%s); reconnecting", exc)
            self._connected.clear()
            self._opened = self._live = None
            self.reconnects += 1
            await asyncio.sleep(delay * (0.8 + 0.4 * random.random()))
            delay = min(self._max_delay, delay * 2)

    async def _open(self) -> None:
        assert self._client is not None
        if self._session is not None:
            with contextlib.suppress(ClientError, httpx.HTTPError, OSError, ConnectionClosed):
                await self._session.close()
        options = {"avatar": self._avatar, "style": self._style, "tts": False,
                   "format": "rgba"}
        self._session = Session(self._client, options)
        await self._session.open()
        self._connected.set()

    async def _deliver(self, item: Any) -> None:
        if isinstance(item, dict):
            await self._control(item)
            return
        if item.utterance_id is not None and item.utterance_id in self._dropped:
            return
        if item.is_video:
            await self.push_frame(self._image(item))
        else:
            await self.push_frame(TTSAudioRawFrame(self._audio(item.payload), self._out_rate, 1))

    async def _control(self, message: dict) -> None:
        kind = message.get("type")
        if kind == "queued" and message.get("request_id") == self._opened and self._opened:
            self._live = message["utterance_id"]
            if self._end_wanted:
                await self._end_turn()
        elif kind == "error":
            log.warning("avatar server: %s: %s", message.get("code"), message.get("message"))

    def _image(self, packet: Any) -> OutputImageRawFrame:
        size = (packet.width, packet.height)
        if self._background is None:
            return OutputImageRawFrame(image=packet.payload, size=size, format="RGBA")
        rgba = np.frombuffer(packet.payload, np.uint8).reshape(packet.height, packet.width, 4)
        a = rgba[..., 3:].astype(np.float32) / 255
        rgb = rgba[..., :3] * a + np.asarray(self._background, np.float32) * (1 - a)
        return OutputImageRawFrame(image=rgb.round().astype(np.uint8).tobytes(), size=size,
                                   format="RGB")

    def _audio(self, pcm: bytes) -> bytes:
        if self._resampler is None:
            return pcm
        frame = AudioFrame.from_ndarray(np.frombuffer(pcm, np.int16)[None, :], format="s16",
                                        layout="mono")
        frame.sample_rate = SERVER_RATE_HZ
        return b"".join(f.to_ndarray().tobytes() for f in self._resampler.resample(frame))
