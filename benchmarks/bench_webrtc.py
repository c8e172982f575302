"""WebRTC (WHEP) beside the WebSocket, over loopback: TTFF, A/V offset, CPU per stream.

    cd benchmarks && ../.venv/bin/python bench_webrtc.py [--bundles ../avatars] [--rounds 3]

One server process (``python -m server``, production flags, the default bundle). One session at
a time, per path, says the same sentences (``--rounds``), each sent over the stream's own control
channel (the WebSocket's text messages, the data channel) after the one before has ended:

* ``ws-rgba``: the WebSocket, raw RGBA and PCM: the baseline, measured in the same run;
* ``ws-webm-vp8``: the WebSocket with the server's VP8 encode (WebM with alpha), the encoded
  WebSocket path;
* ``webrtc``: WHEP, VP8 with the matte packed beside the colour, Opus, DTLS/SRTP; aiortc here
  receives and decodes (``clients/python/avatar_client/whep.py``).

Figures per path:

* TTFF p50 / max: the ``say`` sent to the utterance's first frame at the client (WebSocket: its
  message arrived; WebRTC: its picture decoded). On WebRTC the utterance's first frame is the one
  whose RTP time is the ``started`` event's pts; the receiver's RTP clock starts at the stream's
  first frame, and the script checks that the first frame is at 0 and the RTP times step by one
  frame;
* A/V offset: how much later audio arrives than the video of the same slot (median, ms; WebRTC:
  arrival minus RTP time, audio minus video; WebSocket: the chunk of slot *k* against frame *k*);
* server CPU: the server process's CPU seconds per wall second while the path streams (1.0 is
  one core); client CPU: this process's, the receiving side (aiortc decodes VP8 and Opus here).

Both run on this machine's 2 cores, so the client's decode competes with the server. Run it on a
quiet machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import websockets
from bench_server import SENTENCES  # the same sentences as the server benchmark
from loadgen import free_port, start_server
from machine import machine_line, write_json

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TICK = 90_000 // 25
AUDIO_TICK = 48_000 // 25


def cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` in seconds (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Meter:
    """Server and client CPU over a window of wall time."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def __enter__(self) -> Meter:
        self.t0, self.s0, self.c0 = time.perf_counter(), cpu_s(self.pid), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        wall = time.perf_counter() - self.t0
        self.server = (cpu_s(self.pid) - self.s0) / wall
        self.client = (time.process_time() - self.c0) / wall


async def ws_path(http: httpx.AsyncClient, pid: int, fmt: str, rounds: int) -> dict:
    from server.protocol import unpack

    info = (await http.post("/v1/sessions", json={"format": fmt})).json()
    ttff, offsets = [], []
    async with websockets.connect(info["stream_url"], max_size=2**24,
                                  subprotocols=["avatar.v1", f"avatar.ticket.{info['ticket']}"]
                                  ) as ws:
        with Meter(pid) as meter:
            for r in range(rounds):
                t0 = time.perf_counter()
                await ws.send(json.dumps({"type": "say", "text": SENTENCES[r % len(SENTENCES)]}))
                first, audio_at, ended = None, {}, False
                while not ended:
                    m = await ws.recv()
                    now = time.perf_counter()
                    if isinstance(m, str):
                        ended = json.loads(m)["type"] == "ended"
                        continue
                    h, _ = unpack(m)
                    if h["utterance_id"] is None:
                        continue
                    if h["kind"] == 2:
                        audio_at[h["pts"]] = now
                    elif h["pts"] in audio_at:
                        offsets.append((audio_at[h["pts"]] - now) * 1e3)
                    if h["kind"] == 1 and first is None:
                        first = now
                        ttff.append((first - t0) * 1e3)
                await asyncio.sleep(1.0)
    await http.delete(f"/v1/sessions/{info['session_id']}")
    return {"ttff_ms": ttff, "av_offset_ms": float(np.median(offsets)) if offsets else None,
            "server_cpu": meter.server, "client_cpu": meter.client}


async def webrtc_path(http: httpx.AsyncClient, pid: int, rounds: int) -> dict:
    from clients.python.avatar_client.whep import WhepViewer

    info = (await http.post("/v1/sessions", json={})).json()
    ttff, video, audio = [], [], []
    seen = tap_rtp()
    async with WhepViewer(info["whep_url"], info["ticket"]) as viewer:
        with Meter(pid) as meter:
            for r in range(rounds):
                t0 = time.perf_counter()
                await viewer.send({"type": "say", "text": SENTENCES[r % len(SENTENCES)]})
                started, first = None, None
                while True:
                    m = await viewer.messages.get()
                    if m["type"] == "started":
                        started = m["pts"]
                    if m["type"] == "ended":
                        break
                await asyncio.sleep(1.0)  # the trail, and what the receiver still holds
                for f in _drain(viewer.frames):
                    video.append(f)
                    if first is None and started is not None and round(f.time_s * 25) >= started:
                        first = f
                audio.extend(_drain(viewer.audio))
                ttff.append((first.arrived - t0) * 1e3 if first is not None else float("nan"))
    await http.delete(f"/v1/sessions/{info['session_id']}")
    slots = [round(f.time_s * 25) for f in video]
    steps_ok = bool(slots) and slots[0] == 0 and all(
        b - a >= 1 for a, b in zip(slots, slots[1:], strict=False))
    lags_v = np.array([f.arrived - f.time_s for f in video])
    lags_a = np.array([a.arrived - a.time_s for a in audio])
    lag_v, lag_a = np.median(lags_v), np.median(lags_a)
    q = len(lags_a) // 4
    return {"ttff_ms": ttff, "av_offset_ms": float((lag_a - lag_v) * 1e3),
            "wire_offset_ms": wire_offset_ms(seen),
            "audio_drift_ms": float((np.median(lags_a[-q:]) - np.median(lags_a[:q])) * 1e3),
            "video_drift_ms": float((np.median(lags_v[-q:]) - np.median(lags_v[:q])) * 1e3),
            "server_cpu": meter.server, "client_cpu": meter.client,
            "rtp_anchor_ok": steps_ok, "frames": len(video), "audio_frames": len(audio)}


def tap_rtp() -> dict[str, list[tuple[int, float]]]:
    """Every RTP packet's (timestamp, arrival) by kind, as it reaches this process's receivers,
    before their jitter buffers (a wrapper on aiortc's packet handler)."""
    from aiortc.rtcrtpreceiver import RTCRtpReceiver

    seen: dict[str, list[tuple[int, float]]] = {"audio": [], "video": []}
    handle = RTCRtpReceiver._handle_rtp_packet

    async def tapped(self, packet, arrival_time_ms):  # noqa: ANN001, ANN202
        seen[self.track.kind].append((packet.timestamp, time.perf_counter()))
        return await handle(self, packet, arrival_time_ms)

    RTCRtpReceiver._handle_rtp_packet = tapped
    return seen


def wire_offset_ms(seen: dict[str, list[tuple[int, float]]]) -> float:
    """Audio against video on the wire: arrival minus RTP time (each from its first packet),
    medians, audio minus video."""
    lags = {}
    for kind, clock in (("audio", 48_000), ("video", 90_000)):
        ts = np.array([t for t, _ in seen[kind]], np.int64)
        at = np.array([a for _, a in seen[kind]])
        rtp = np.unwrap(ts.astype(float), period=2**32) if len(ts) else ts
        lags[kind] = np.median(at - (rtp - rtp[0]) / clock)
    return float((lags["audio"] - lags["video"]) * 1e3)


def _drain(queue: asyncio.Queue) -> list:
    items = []
    while not queue.empty():
        items.append(queue.get_nowait())
    return items



async def run(port: int, pid: int, rounds: int) -> dict[str, dict]:
    out = {}
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
        for name, go in (("ws-rgba", lambda: ws_path(http, pid, "rgba", rounds)),
                         ("ws-webm-vp8", lambda: ws_path(http, pid, "webm-vp8", rounds)),
                         ("webrtc", lambda: webrtc_path(http, pid, rounds))):
            out[name] = await go()
            await asyncio.sleep(1.0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundles", type=Path, default=ROOT / "avatars")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", type=Path, help="also write the figures here")
    args = p.parse_args()
    print(machine_line())
    port = free_port()
    proc = start_server(args.bundles, port)
    try:
        figures = asyncio.run(run(port, proc.pid, args.rounds))
    finally:
        proc.terminate()
        proc.wait(30)
    print(f"{'path':<12} {'TTFF p50':>9} {'TTFF max':>9} {'A/V offset':>11} {'server CPU':>11} "
          f"{'client CPU':>11}")
    for name, f in figures.items():
        t = np.array(f["ttff_ms"])
        print(f"{name:<12} {np.nanmedian(t):7.0f} ms {np.nanmax(t):6.0f} ms "
              f"{f['av_offset_ms']:8.1f} ms {f['server_cpu']:9.2f} c {f['client_cpu']:9.2f} c")
    rtc = figures["webrtc"]
    print(f"webrtc: {rtc['frames']} frames and {rtc['audio_frames']} audio frames decoded; RTP "
          f"times start at 0 and step by whole frames: {rtc['rtp_anchor_ok']}; arrival minus RTP "
          f"time, last quarter against first: audio {rtc['audio_drift_ms']:+.1f} ms, video "
          f"{rtc['video_drift_ms']:+.1f} ms")
    print(f"webrtc A/V offset on the wire (RTP packets before the receiver's jitter buffers): "
          f"{rtc['wire_offset_ms']:+.1f} ms; after aiortc's receiver (decoded, as above): "
          f"{rtc['av_offset_ms']:+.1f} ms")
    if args.json:
        write_json(args.json, {"machine": machine_line(), "figures": figures})


if __name__ == "__main__":
    main()
