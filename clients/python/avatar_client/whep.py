"""A WHEP viewer of a session (aiortc): the offer, the packed matte unpacked, the data channel.

    info = (await client.post("/v1/sessions", json={})).json()
    async with WhepViewer(info["whep_url"], info["ticket"]) as viewer:
        await viewer.send({"type": "say", "text": "Hello there."})
        frame = await viewer.frames.get()     # ViewedFrame: RGBA, its RTP time, arrival
        message = await viewer.messages.get() # the server's control messages, as dicts

This is what the tests and ``benchmarks/bench_webrtc.py`` watch the server through; a browser
does the same with ``RTCPeerConnection`` (``clients/web/app.js``). Needs aiortc (the server's
own dependency) besides httpx. ICE: host candidates, unless ``ice_servers`` says otherwise; never
aiortc's default public STUN server.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from dataclasses import dataclass
from typing import Any
from urllib.parse import urljoin

import httpx
import numpy as np
from aiortc import RTCConfiguration, RTCIceServer, RTCPeerConnection, RTCSessionDescription
from aiortc.mediastreams import MediaStreamError

QUEUE = 256
"""Frames, audio and messages a viewer keeps unread (the oldest go)."""


@dataclass(frozen=True)
class ViewedFrame:
    rgba: np.ndarray
    """(H, W, 4) uint8: the colour, and the matte unpacked from the right half."""
    time_s: float
    """Its RTP presentation time (the frame slot's ``pts / fps`` plus the stream's offset)."""
    arrived: float
    """``time.perf_counter()`` when it was decoded."""


@dataclass(frozen=True)
class HeardAudio:
    pcm: np.ndarray
    """(samples,) int16, the first channel of the decoded Opus (48 kHz)."""
    time_s: float
    arrived: float


def _put(queue: asyncio.Queue, item: Any) -> None:
    if queue.full():
        queue.get_nowait()
    queue.put_nowait(item)


def unpack(rgb: np.ndarray) -> np.ndarray:
    """(H, 2W, 3) decoded packed picture -> (H, W, 4) RGBA (the matte's grey, averaged)."""
    w = rgb.shape[1] // 2
    alpha = rgb[:, w:2 * w].mean(axis=-1, keepdims=True).round().astype(np.uint8)
    return np.concatenate([rgb[:, :w], alpha], axis=-1)


class WhepViewer:
    """One WebRTC viewer of a session (module docstring)."""

    def __init__(self, whep_url: str, ticket: str, *, ice_servers: list[str] = (),
                 control: bool = True, timeout_s: float = 10.0) -> None:
        self.whep_url, self.ticket, self.timeout_s = whep_url, ticket, timeout_s
        self.pc = RTCPeerConnection(RTCConfiguration(
            iceServers=[RTCIceServer(urls=u) for u in ice_servers]))
        self.frames: asyncio.Queue[ViewedFrame] = asyncio.Queue(QUEUE)
        self.audio: asyncio.Queue[HeardAudio] = asyncio.Queue(QUEUE)
        self.messages: asyncio.Queue[dict] = asyncio.Queue(QUEUE)
        self.resource: str | None = None
        self.channel = self.pc.createDataChannel("control") if control else None
        self._open = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        if self.channel is not None:
            self.channel.on("open", self._open.set)
            self.channel.on("message", lambda m: _put(self.messages, json.loads(m)))
        self.pc.on("track", self._track)

    async def __aenter__(self) -> WhepViewer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self, offer: str | None = None) -> str:
        """Post the offer (ours, or ``offer`` as given) and apply the answer; returns it.

        Raises:
            httpx.HTTPStatusError: the server refused the offer (its JSON error in the body).
        """
        self.pc.addTransceiver("video", direction="recvonly")
        self.pc.addTransceiver("audio", direction="recvonly")
        await self.pc.setLocalDescription(await self.pc.createOffer())
        async with httpx.AsyncClient(timeout=self.timeout_s) as http:
            r = await http.post(self.whep_url, content=offer or self.pc.localDescription.sdp,
                                headers={"Content-Type": "application/sdp",
                                         "Authorization": f"Bearer {self.ticket}"})
        r.raise_for_status()
        self.resource = urljoin(self.whep_url, r.headers["location"])
        await self.pc.setRemoteDescription(RTCSessionDescription(r.text, "answer"))
        if self.channel is not None:
            async with asyncio.timeout(self.timeout_s):
                await self._open.wait()
        return r.text

    def _track(self, track: Any) -> None:
        self._tasks.append(asyncio.ensure_future(self._read(track)))

    async def _read(self, track: Any) -> None:
        with contextlib.suppress(MediaStreamError):
            while True:
                frame = await track.recv()
                now = time.perf_counter()
                t = float(frame.pts * frame.time_base)
                if track.kind == "video":
                    _put(self.frames, ViewedFrame(unpack(frame.to_ndarray(format="rgb24")), t,
                                                  now))
                else:
                    pcm = frame.to_ndarray().reshape(-1, len(frame.layout.channels))[:, 0]
                    _put(self.audio, HeardAudio(pcm.astype(np.int16), t, now))

    async def send(self, message: dict) -> None:
        """A control message over the data channel (the WebSocket's text messages)."""
        if self.channel is None:
            raise RuntimeError("this viewer has no data channel (control=False)")
        self.channel.send(json.dumps(message))

    async def close(self, *, delete: bool = True) -> None:
        """DELETE the WHEP resource (ends the session), then close the peer."""
        if delete and self.resource is not None:
            with contextlib.suppress(httpx.HTTPError):
                async with httpx.AsyncClient(timeout=self.timeout_s) as http:
                    await http.delete(self.resource)
        for task in self._tasks:
            task.cancel()
        await self.pc.close()
