"""The server's binary messages, read on the client side (docs/protocol.md, section 2).

Written from the protocol page, not shared with the server: a client never imports it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

_LAYOUT = struct.Struct("<4sBBBBI12sHHII")
VIDEO, AUDIO = 1, 2
RGBA, PCM_S16LE = 1, 1


@dataclass(frozen=True, slots=True)
class Packet:
    """One binary message: a video frame (RGBA bytes) or an audio chunk (PCM s16le bytes)."""

    kind: int
    format: int
    repeated: bool
    pts: int
    utterance_id: str | None
    width: int
    height: int
    sample_rate_hz: int
    payload: bytes

    @property
    def is_video(self) -> bool:
        return self.kind == VIDEO


def read_packet(message: bytes) -> Packet:
    """Parse one binary message.

    Raises:
        ValueError: not a version-1 ``AVTR`` message or a payload of the wrong length.
    """
    if len(message) < _LAYOUT.size:
        raise ValueError("short binary message")
    magic, version, kind, fmt, flags, pts, uid, width, height, rate, size = \
        _LAYOUT.unpack_from(message)
    if (magic, version) != (b"AVTR", 1) or len(message) - _LAYOUT.size != size:
        raise ValueError("not a protocol-1 message")
    utterance = uid.rstrip(b"\0").decode("ascii") or None
    return Packet(kind, fmt, bool(flags & 1), pts, utterance, width, height, rate,
                  message[_LAYOUT.size:])
