"""WebRTC delivery: a WHEP offer answered by a peer that plays the session (docs/protocol.md §6).

    runtime frames() --pump--> PackedVideo  (VP8 or H.264: colour | matte) --RTP--> peer
                          \\--> SpeechAudio  (Opus; silence between utterances) --RTP--> peer
    data channel <--> the WebSocket's control messages (say, interrupt, set_style, events)

``RtcConnection`` is the WebSocket ``Connection`` with ``RtcChannel`` in the socket's place, so
control, pump, admission, drain and freeing are the same code; only the media differ. aiortc
encodes (its encoders drop alpha, hence the packed matte, as in ``mp4-h264-packed``) and paces
nothing itself: ``recv()`` returns each frame when the runtime releases it, so RTP timestamps
follow the frame slots and audio slot *k* leaves with video slot *k* (A/V sync by RTP time).

A peer that vanishes stops answering ICE consent checks (RFC 7675); after ``CONSENT_MISSES`` in
a row aioice closes the transport and the session is freed (``Settings.webrtc_consent_interval_s``
gives the bound).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
from collections import deque
from collections.abc import Callable
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import aioice.ice
import av
import numpy as np
from aiortc import (
    MediaStreamTrack,
    RTCConfiguration,
    RTCIceServer,
    RTCPeerConnection,
    RTCSessionDescription,
)
from aiortc.sdp import SessionDescription

from avatar_runtime.encode.live import pack_alpha
from avatar_runtime.session import AudioChunk, VideoFrame
from avatar_runtime.session.utterance import AUDIO_RATE_HZ
from server.errors import ApiError, Invalid
from server.stream import Connection

if TYPE_CHECKING:
    from server.app import ServerState
    from server.sessions import ServerSession
    from server.settings import Settings

VIDEO_CODECS = ("VP8", "H264")
AUDIO_CODECS = ("opus",)
RTP_VIDEO_CLOCK = 90_000
CONSENT_MISSES = aioice.ice.CONSENT_FAILURES
PENDING_MESSAGES = 256
"""Control messages kept for a data channel that is not open yet (the oldest go first)."""
MAX_BUFFERED = 1 << 20
"""A data channel with more unsent bytes than this is a slow consumer (closed like one)."""
AUDIO_DEPTH = 50
"""Audio slots that may wait for the encoder (2 s at 25 fps); beyond, the oldest go."""
OPUS_RATE_HZ = 48_000
OPUS_PACKET = 960
"""Samples of one 20 ms Opus packet at 48 kHz."""


def check_offer(sdp: str) -> SessionDescription:
    """The parsed offer, or the 4xx it gets: ``invalid_sdp`` (400) for what is not an offer we
    can read, ``no_acceptable_codec`` (422) when no video codec (VP8, H.264) or, with an audio
    section, no Opus is offered."""
    if not sdp.lstrip().startswith("v=0"):
        raise ApiError("the body is not an SDP offer (it must begin with v=0)", code="invalid_sdp")
    try:
        desc = SessionDescription.parse(sdp)
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise ApiError(f"malformed SDP: {exc}", code="invalid_sdp") from None
    kinds = [m.kind for m in desc.media]
    if "video" not in kinds:
        raise ApiError("the offer has no video section (m=video)", code="invalid_sdp")
    for m in desc.media:
        if m.kind not in ("audio", "video"):
            continue
        if m.direction not in (None, "recvonly", "sendrecv"):
            raise ApiError(f"the offer's {m.kind} section is {m.direction}: a WHEP viewer "
                           "receives (recvonly)", code="invalid_sdp")
        if m.ice.usernameFragment is None or m.dtls is None or not m.dtls.fingerprints:
            raise ApiError(f"the offer's {m.kind} section has no ICE credentials or DTLS "
                           "fingerprint", code="invalid_sdp")
        offered = {c.name for c in m.rtp.codecs}
        wanted = VIDEO_CODECS if m.kind == "video" else AUDIO_CODECS
        if not {c.lower() for c in offered} & {w.lower() for w in wanted}:
            raise Invalid(f"no acceptable {m.kind} codec: the offer has "
                          f"{', '.join(sorted(offered)) or 'none'}; this server sends "
                          f"{' or '.join(wanted)}", code="no_acceptable_codec")
    return desc


def ice_servers(settings: Settings) -> list[RTCIceServer]:
    """The configured STUN/TURN servers; none (host candidates) by default. Never aiortc's own
    default, a public STUN server: nothing is reached that the operator did not set."""
    servers = [RTCIceServer(urls=url) for url in settings.webrtc_stun_urls]
    if settings.webrtc_turn_urls:
        assert settings.webrtc_turn_credential is not None
        servers.append(RTCIceServer(urls=settings.webrtc_turn_urls,
                                    username=settings.webrtc_turn_username,
                                    credential=settings.webrtc_turn_credential.get_secret_value()))
    return servers


class PackedVideo(MediaStreamTrack):
    """The session's frames, colour and matte side by side, as RTP video (module docstring)."""

    kind = "video"

    def __init__(self, fps: int, depth: int, on_sent: Callable[[], None],
                 on_dropped: Callable[[], None]) -> None:
        super().__init__()
        self._tick = RTP_VIDEO_CLOCK // fps
        self._frames: deque[VideoFrame] = deque()
        self._ready = asyncio.Event()
        self._depth, self._on_sent, self._on_dropped = depth, on_sent, on_dropped

    def put(self, frame: VideoFrame) -> None:
        if len(self._frames) >= self._depth:  # the encoder fell behind: the oldest goes
            self._frames.popleft()
            self._on_dropped()
        self._frames.append(frame)
        self._ready.set()

    async def recv(self) -> av.VideoFrame:
        while not self._frames:
            self._ready.clear()
            await self._ready.wait()
        item = self._frames.popleft()
        out = av.VideoFrame.from_ndarray(pack_alpha(item.rgba), format="rgb24")
        out.pts, out.time_base = item.pts * self._tick, Fraction(1, RTP_VIDEO_CLOCK)
        self._on_sent()
        return out


class SpeechAudio(MediaStreamTrack):
    """Speech as RTP audio (Opus), every frame slot's chunk, silence where none is spoken: the
    track never pauses, so the receiver's jitter buffer and RTP clock run evenly.

    The chunks are resampled here to 48 kHz and handed out 20 ms at a time, one Opus packet a
    frame: aiortc stamps every packet of one encode with the same RTP time, so a 40 ms frame
    (two packets) would reach the receiver as two packets of one instant."""

    kind = "audio"

    def __init__(self, fps: int, rate_hz: int = AUDIO_RATE_HZ) -> None:
        super().__init__()
        self.rate_hz = rate_hz
        self._resampler = av.AudioResampler(format="s16", layout="mono", rate=OPUS_RATE_HZ)
        self._samples = np.zeros(0, np.int16)
        self._sent = 0
        self._ready = asyncio.Event()
        self._silence = np.zeros(rate_hz // fps, np.int16)

    def put(self, pcm: np.ndarray | None = None) -> None:
        """The next slot's speech (None: its silence)."""
        frame = av.AudioFrame.from_ndarray(
            np.ascontiguousarray(self._silence if pcm is None else pcm, np.int16).reshape(1, -1),
            format="s16", layout="mono")
        frame.sample_rate = self.rate_hz
        out = [f.to_ndarray().reshape(-1) for f in self._resampler.resample(frame)]
        self._samples = np.concatenate([self._samples, *out])[-AUDIO_DEPTH * OPUS_RATE_HZ // 25:]
        self._ready.set()

    async def recv(self) -> av.AudioFrame:
        while len(self._samples) < OPUS_PACKET:
            self._ready.clear()
            await self._ready.wait()
        chunk, self._samples = self._samples[:OPUS_PACKET], self._samples[OPUS_PACKET:]
        frame = av.AudioFrame.from_ndarray(chunk.reshape(1, -1), format="s16", layout="mono")
        frame.sample_rate, frame.time_base = OPUS_RATE_HZ, Fraction(1, OPUS_RATE_HZ)
        frame.pts, self._sent = self._sent, self._sent + OPUS_PACKET
        return frame


class RtcChannel:
    """What ``Connection`` needs of a WebSocket, over a peer connection and its data channel:
    text messages both ways, the peer's end as ``websocket.disconnect``."""

    def __init__(self, pc: RTCPeerConnection, max_message_bytes: int) -> None:
        self.pc, self.max_message_bytes = pc, max_message_bytes
        self.channel: Any = None
        self.connected = asyncio.Event()
        self.gone = asyncio.Event()
        self._inbox: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
        self._pending: deque[str] = deque(maxlen=PENDING_MESSAGES)
        pc.on("datachannel", self._attach)
        pc.on("connectionstatechange", self._state)

    def _state(self) -> None:
        state = self.pc.connectionState
        if state == "connected":
            self.connected.set()
        elif state in ("failed", "closed") and not self.gone.is_set():
            # a WHEP viewer ends by DELETE; closing its peer connection or vanishing is a
            # disconnect (aiortc shows the two alike)
            self.gone.set()
            self._inbox.put_nowait({"type": "websocket.disconnect", "code": 1006})

    def _attach(self, channel: Any) -> None:
        if self.channel is not None:  # one control channel a peer
            channel.close()
            return
        self.channel = channel
        channel.on("message", self._message)
        channel.on("open", self._flush)
        self._flush()

    def _message(self, message: str | bytes) -> None:
        if len(message) > self.max_message_bytes:
            self.send_now(f'{{"type": "error", "code": "message_too_large", "message": "a '
                          f'message is over {self.max_message_bytes} bytes"}}')
            return
        key = "text" if isinstance(message, str) else "bytes"
        self._inbox.put_nowait({"type": "websocket.receive", key: message})

    def _flush(self) -> None:
        while self._pending and self._open():
            self.channel.send(self._pending.popleft())

    def _open(self) -> bool:
        return self.channel is not None and self.channel.readyState == "open"

    def send_now(self, text: str) -> None:
        if self._open():
            if self.channel.bufferedAmount > MAX_BUFFERED:
                raise TimeoutError("the data channel is not being read")
            self.channel.send(text)
        else:
            self._pending.append(text)

    async def accept(self, subprotocol: str | None = None) -> None:
        """The peer connected before ``Connection.run`` starts (``RtcConnection.serve``)."""

    async def receive(self) -> dict[str, Any]:
        return await self._inbox.get()

    async def send_text(self, text: str) -> None:
        self.send_now(text)

    async def send_bytes(self, data: bytes) -> None:
        raise RuntimeError("a WebRTC peer gets its media over RTP, not the data channel")

    async def close(self, code: int = 1000, reason: str = "") -> None:
        """Let the last control messages leave (briefly), then close the peer connection."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(0.5):
                while self._open() and self.channel.bufferedAmount:  # noqa: ASYNC110
                    await asyncio.sleep(0.02)
        await self.pc.close()


class RtcConnection(Connection):
    """A session streamed to a WebRTC peer (module docstring)."""

    encodes = False

    def __init__(self, pc: RTCPeerConnection, session: ServerSession, state: ServerState) -> None:
        self.channel = RtcChannel(pc, state.settings.ws_max_message_bytes)
        super().__init__(self.channel, session, state)  # type: ignore[arg-type]
        fps = session.avatar.engine.fps
        self.video = PackedVideo(fps, state.settings.send_queue_frames, self._sent,
                                 self._dropped)
        self.audio = SpeechAudio(fps)
        self._spoken_pts = -1
        self.codec: str | None = None
        self.resource = secrets.token_urlsafe(16)
        """The WHEP resource's id: knowing it is what lets a DELETE end the session."""

    def _sent(self) -> None:
        self.frames_sent += 1
        self.state.metrics.frames_sent.inc()

    def _dropped(self) -> None:  # a frame the encoder had no time for (never queued as bytes)
        self.queue.dropped += 1
        self.state.metrics.frames_dropped.labels("connection").inc()

    async def answer(self, offer: str) -> str:
        """Set the offer, attach the tracks, and return the answer (every host candidate in
        it: WHEP without trickle ICE)."""
        pc = self.channel.pc
        try:
            await pc.setRemoteDescription(RTCSessionDescription(offer, "offer"))
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            raise ApiError(f"the offer was refused: {exc}", code="invalid_sdp") from None
        tracks: dict[str, MediaStreamTrack] = {"video": self.video, "audio": self.audio}
        for t in pc.getTransceivers():  # the first section of each kind plays; more are idle
            track = tracks.pop(t.kind, None)
            if track is None:
                t.direction = "inactive"
            else:
                pc.addTrack(track)
        await pc.setLocalDescription(await pc.createAnswer())
        answer = pc.localDescription.sdp
        video = next(m for m in SessionDescription.parse(answer).media if m.kind == "video")
        self.codec = video.rtp.codecs[0].name if video.rtp.codecs else None
        return answer

    async def serve(self, connect_timeout_s: float) -> None:
        """Wait for the peer to connect (or a close, or the timeout), then stream; the session
        is freed on every path."""
        waits = [asyncio.ensure_future(e.wait()) for e in (self.channel.connected,
                                                           self.channel.gone,
                                                           self._close_requested)]
        try:
            await asyncio.wait(waits, timeout=connect_timeout_s,
                               return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waits:
                w.cancel()
        if not self.channel.connected.is_set() or self._close is not None:
            outcome = "connect_timeout" if not self.channel.gone.is_set() else "disconnected"
            await self.channel.pc.close()
            await self.state.manager.free(self.session, self._close[1] if self._close
                                          else outcome)
            self.done.set()
            return
        try:
            await self.run(subprotocol=None)
        finally:
            await self.channel.pc.close()

    async def _video_out(self, item: VideoFrame) -> None:
        if item.pts != self._spoken_pts:  # no speech in this slot
            self.audio.put()
        self.video.put(item)

    def _audio_out(self, item: AudioChunk) -> None:
        self._spoken_pts = item.pts
        self.audio.put(item.pcm)

    def _ready_message(self) -> dict:
        return {**super()._ready_message(), "transport": "webrtc",
                "video_format": f"rtp-{(self.codec or 'vp8').lower()}-packed",
                "audio_format": "opus"}


def configure(settings: Settings) -> None:
    """Process-wide: aioice's consent interval (it has no per-connection setting), and its
    per-candidate-pair INFO lines kept out of the server's log. Run with each offer, not once:
    a process holding several apps (the tests) gives each peer its own app's interval."""
    aioice.ice.CONSENT_INTERVAL = settings.webrtc_consent_interval_s
    for name in ("aioice", "aiortc"):
        logging.getLogger(name).setLevel(logging.WARNING)


async def open_peer(state: ServerState, session: ServerSession,
                    offer: str) -> tuple[RtcConnection, str]:
    """A peer for ``session`` from a checked offer: it holds the session's stream slot from
    here, and plays once connected. Returns it and the answer SDP."""
    settings = state.settings
    configure(settings)
    pc = RTCPeerConnection(RTCConfiguration(iceServers=ice_servers(settings)))
    peer = RtcConnection(pc, session, state)
    session.connection = peer
    try:
        answer = await peer.answer(offer)
    except BaseException:
        session.connection = None
        await pc.close()
        raise
    session.touch()
    state.manager.spawn(peer.serve(settings.webrtc_connect_timeout_s))
    return peer, answer
