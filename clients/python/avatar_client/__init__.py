"""A Python client of the avatar server: ``AvatarClient`` (REST + stream), ``Recorder`` (WebM
with alpha or PNGs) and the ``avatar-client`` command. Needs websockets, httpx and av only."""

from clients.python.avatar_client.client import (
    AvatarClient,
    ClientError,
    Session,
    StreamClosed,
    style,
)
from clients.python.avatar_client.recorder import Recorder
from clients.python.avatar_client.wire import Packet, read_packet

__all__ = ["AvatarClient", "ClientError", "Packet", "Recorder", "Session", "StreamClosed",
           "read_packet", "style"]
