"""The WebSocket protocol, version 1 (``docs/protocol.md`` is the reader's copy of this module).

Binary messages (server -> client) are one 36-byte little-endian header and a payload::

    offset size  field
    0      4     magic b"AVTR"
    4      1     version (1)
    5      1     kind: 1 video, 2 audio
    6      1     format: video 1 rgba, 2 webm-vp8, 3 webm-vp9, 4 mp4-h264-packed; audio 1 pcm
    7      1     flags: bit 0 repeated (the slot repeats the previous image, rendering ran late)
    8      4     pts: uint32 frame slot at the stream's fps, counted from the first frame
    12     12    utterance id, ASCII; 12 zero bytes while idle
    24     2     width  (video; 0 for audio)
    26     2     height (video; 0 for audio)
    28     4     sample rate in Hz (audio; 0 for video)
    32     4     payload length in bytes

Text messages are JSON objects with a ``type`` in both directions; close codes are ``CloseCode``.
"""

from __future__ import annotations

import json
import struct
from enum import IntEnum
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from avatar_runtime.session import Utterance
from avatar_runtime.session.utterance import Style, parse_model
from avatar_runtime.text.visemes import VISEMES, to_azure, to_polly

MAGIC = b"AVTR"
VERSION = 1
HEADER = struct.Struct("<4sBBBBI12sHHII")
assert HEADER.size == 36
NO_UTTERANCE = b"\0" * 12


class Kind(IntEnum):
    VIDEO = 1
    AUDIO = 2


class VideoFormat(IntEnum):
    RGBA = 1
    """``height`` rows of ``width`` pixels of 4 bytes R, G, B, A; straight (not premultiplied)
    alpha, which is the avatar's matte."""
    WEBM_VP8 = 2
    """The bytes a live WebM stream (VP8 with alpha) grew by when frame ``pts`` was encoded:
    appended in order from the first message on, they are one valid WebM stream."""
    WEBM_VP9 = 3
    """The same with VP9."""
    MP4_H264_PACKED = 4
    """The same as fragmented MP4 (a fragment per frame) with H.264, which has no alpha: each
    picture is twice ``width``, the colour on the left and the matte as grey on the right."""


VIDEO_FORMATS = {"rgba": VideoFormat.RGBA, "webm-vp8": VideoFormat.WEBM_VP8,
                 "webm-vp9": VideoFormat.WEBM_VP9, "mp4-h264-packed": VideoFormat.MP4_H264_PACKED}


class AudioFormat(IntEnum):
    PCM_S16LE = 1
    """Mono signed 16-bit little-endian samples; this chunk plays during video frame ``pts``."""


FLAG_REPEATED = 1


class CloseCode(IntEnum):
    """Every close code the server sends, and when (docs/protocol.md has the table)."""

    NORMAL = 1000
    """DELETE of the session, the idle timeout, or the client's own normal close."""
    POLICY = 1008
    """Malformed or unknown messages, binary from the client, a message flood, limits."""
    TOO_BIG = 1009
    """A client message over the size limit (sent by uvicorn's WebSocket layer)."""
    INTERNAL = 1011
    """The pipeline failed for this session (a model or render error)."""
    RESTART = 1012
    """The server is draining or shutting down: reconnect later, elsewhere."""
    TRY_AGAIN = 1013
    """The connection could not keep up (a send timed out or the lag limit passed)."""


class StreamClose(Exception):  # noqa: N818 (a control-flow signal, not an error to report)
    """Close the connection with ``code``, after a final message (``error`` unless 1000)."""

    def __init__(self, code: CloseCode, error_code: str, message: str,
                 **extra: Any) -> None:
        super().__init__(message)
        self.code, self.error_code, self.message, self.extra = code, error_code, message, extra

    def final_message(self) -> dict:
        if self.code == CloseCode.NORMAL:
            return {"type": "closed", "reason": self.error_code, "message": self.message}
        return {"type": "error", "code": self.error_code, "message": self.message,
                "close_code": int(self.code), **self.extra}

    @property
    def reason(self) -> str:
        """The close reason: the error code, which is far below the 123-byte limit."""
        return self.error_code[:123]


def pack(kind: Kind, fmt: int, pts: int, utterance_id: str | None, payload: bytes | memoryview,
         *, width: int = 0, height: int = 0, sample_rate_hz: int = 0, flags: int = 0) -> bytes:
    """One binary message: the header, then ``payload``."""
    uid = NO_UTTERANCE if utterance_id is None else utterance_id.encode("ascii")[:12].ljust(12,
                                                                                           b"\0")
    head = HEADER.pack(MAGIC, VERSION, kind, fmt, flags, pts & 0xFFFFFFFF, uid, width, height,
                       sample_rate_hz, len(payload))
    return b"".join((head, payload))  # one copy of the frame


def pack_video(pts: int, utterance_id: str | None, rgba: np.ndarray, *, repeated: bool) -> bytes:
    h, w = rgba.shape[:2]
    return pack(Kind.VIDEO, VideoFormat.RGBA, pts, utterance_id,
                memoryview(np.ascontiguousarray(rgba, np.uint8)).cast("B"), width=w, height=h,
                flags=FLAG_REPEATED if repeated else 0)


def pack_chunk(fmt: VideoFormat, pts: int, utterance_id: str | None, data: bytes,
               size: tuple[int, int], *, repeated: bool) -> bytes:
    """A video message of an encoded stream (``data`` may be empty)."""
    return pack(Kind.VIDEO, fmt, pts, utterance_id, data, width=size[0], height=size[1],
                flags=FLAG_REPEATED if repeated else 0)


def pack_audio(pts: int, utterance_id: str, pcm: np.ndarray, sample_rate_hz: int) -> bytes:
    data = np.ascontiguousarray(pcm, "<i2")
    return pack(Kind.AUDIO, AudioFormat.PCM_S16LE, pts, utterance_id,
                memoryview(data).cast("B"), sample_rate_hz=sample_rate_hz)


def sidecar_message(pts: int, utterance_id: str | None, viseme: int, params: np.ndarray,
                    *, repeated: bool) -> dict[str, Any]:
    """The ``frame`` message of a session with the sidecar: what video frame ``pts`` was made
    from, for a client that drives its own avatar (params to 6 decimals)."""
    return {"type": "frame", "pts": pts, "utterance_id": utterance_id, "repeated": repeated,
            "viseme": {"id": viseme, "ovr": VISEMES[viseme], "azure": to_azure(viseme),
                       "polly": to_polly(viseme)},
            "params": np.round(np.asarray(params, np.float64), 6).tolist()}


def unpack(message: bytes) -> tuple[dict[str, Any], bytes]:
    """(header fields, payload) of a binary message; for clients and tests.

    Raises:
        ValueError: not a version-1 message, or the length does not match.
    """
    if len(message) < HEADER.size:
        raise ValueError(f"a binary message has at least {HEADER.size} bytes")
    magic, version, kind, fmt, flags, pts, uid, w, h, rate, length = HEADER.unpack_from(message)
    if magic != MAGIC or version != VERSION:
        raise ValueError("not an AVTR version-1 message")
    payload = message[HEADER.size:]
    if len(payload) != length:
        raise ValueError(f"payload is {len(payload)} bytes, header says {length}")
    utterance = None if uid == NO_UTTERANCE else uid.rstrip(b"\0").decode("ascii")
    return ({"kind": kind, "format": fmt, "flags": flags, "pts": pts, "utterance_id": utterance,
             "width": w, "height": h, "sample_rate_hz": rate}, payload)


# --- client -> server text messages ---------------------------------------------------------

_CONFIG = ConfigDict(extra="forbid", frozen=True)
RequestId = Annotated[str, Field(max_length=64)]


class Interrupt(BaseModel):
    model_config = _CONFIG
    type: Literal["interrupt"]
    utterance_id: Annotated[str, Field(min_length=1, max_length=32)] | None = None
    """One utterance; omitted: the one playing and every queued one."""
    request_id: RequestId | None = None


class SetStyle(BaseModel):
    model_config = _CONFIG
    type: Literal["set_style"]
    style: Style
    request_id: RequestId | None = None


class Ping(BaseModel):
    model_config = _CONFIG
    type: Literal["ping"]
    request_id: RequestId | None = None


class Append(BaseModel):
    """More text for an utterance opened by ``say`` with ``"more": true``."""

    model_config = _CONFIG
    type: Literal["append"]
    utterance_id: Annotated[str, Field(min_length=1, max_length=32)]
    text: Annotated[str, Field(min_length=1, max_length=20_000)]
    request_id: RequestId | None = None


class End(BaseModel):
    """No more input for an open utterance (streamed text or live audio): it ends after what
    it has."""

    model_config = _CONFIG
    type: Literal["end"]
    utterance_id: Annotated[str, Field(min_length=1, max_length=32)]
    request_id: RequestId | None = None


class AudioStart(BaseModel):
    """Open a live-audio utterance: the binary messages that follow are its audio (PCM s16le
    mono at ``sample_rate_hz``, or one Opus packet each) until ``end``."""

    model_config = _CONFIG
    type: Literal["audio_start"]
    format: Literal["pcm_s16le", "opus"] = "pcm_s16le"
    sample_rate_hz: Annotated[int, Field(ge=8000, le=96000)] = 16000
    style: Style | None = None
    request_id: RequestId | None = None


class Say(BaseModel):
    """``say``: the utterance's fields (``text`` | ``phonemes`` | ..., ``style``, ``tts``) beside
    ``type`` and an optional ``request_id`` echoed in the reply."""

    type: Literal["say"]
    request_id: RequestId | None = None
    utterance: Utterance


ClientMessage = Say | Interrupt | SetStyle | Ping | Append | End | AudioStart
_MODELS: dict[str, type[BaseModel]] = {"interrupt": Interrupt, "set_style": SetStyle,
                                       "ping": Ping, "append": Append, "end": End,
                                       "audio_start": AudioStart}


def parse_client(text: str, *, tts: bool = True) -> ClientMessage:
    """One client text message; a ``say`` of text without its own ``tts`` takes ``tts`` (the
    session's: on unless the session was created with ``"tts": false``).

    Raises:
        StreamClose: 1008 for anything that is not a JSON object with a known ``type``.
        ValueError: a known message whose fields are wrong (the connection stays open).
    """
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise StreamClose(CloseCode.POLICY, "malformed_json",
                          "a text message must be a JSON object") from None
    if not isinstance(data, dict) or not isinstance(data.get("type"), str):
        raise StreamClose(CloseCode.POLICY, "malformed_message",
                          "a text message must be a JSON object with a string 'type'")
    kind = data["type"]
    if kind == "say":
        rest = {k: v for k, v in data.items() if k not in ("type", "request_id")}
        if not tts and "text" in rest and "tts" not in rest:
            rest["tts"] = False
        request_id = data.get("request_id")
        if request_id is not None and (not isinstance(request_id, str) or len(request_id) > 64):
            raise ValueError("request_id must be a string of at most 64 characters")
        return Say(type="say", request_id=request_id,
                   utterance=parse_model(Utterance, rest, "utterance"))
    model = _MODELS.get(kind)
    if model is None:
        raise StreamClose(CloseCode.POLICY, "unknown_type",
                          f"unknown message type {kind[:40]!r}; known: say, append, end, "
                          "audio_start, interrupt, set_style, ping")
    return parse_model(model, data, f"{kind} message")  # ParameterError is a ValueError
