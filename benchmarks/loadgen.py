"""A fleet of virtual users against a real server process, for the soak and the capacity ramp.

Each virtual user loops: create a session (a 429/503 is *refused*, waited out per
``Retry-After``, not a failure) -> connect its stream -> a few utterances -> delete. An
utterance is text said over the socket, or, for a live user, speech streamed as PCM at real
time (``audio_start``, 20 ms chunks, ``end``). Between utterances it thinks, so that it speaks
``duty`` of the time. Injected: ``disconnect_p`` of utterances end in an abrupt TCP abort
mid-stream, ``interrupt_p`` in an interrupt. Per utterance the client counts the video frames
of its id by pts (fresh, repeated, missing) and their arrival gaps.

A session *fails* (L-01 of RELIABILITY.md) on a handshake error, a close it did not ask for, an
``error`` message, an utterance that never ends, or a completed utterance whose frame count is
off its ``frames`` by more than one. ``MetricsSampler`` reads ``/metrics`` every few seconds:
RSS, fds, asyncio tasks, threads and sessions over time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import websockets

ROOT = Path(__file__).resolve().parents[1]
SENTENCES = (
    "Hello, I am your assistant. How can I help you today?",
    "The weather in Lisbon is sunny, with a light breeze from the west.",
    "Your meeting with the design team starts at half past three.",
    "I found three restaurants nearby that are open until midnight.",
    "Sure.",
    "Of course, one moment please. I am looking that up for you right now.",
)
SAMPLES = ("process_resident_bytes", "process_open_fds_count", "asyncio_tasks",
           "process_threads", "active_sessions", "event_loop_lag_seconds")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(bundles: Path, port: int, max_sessions: int | None = None,
                 extra: dict[str, str] | None = None, log: Path | None = None
                 ) -> subprocess.Popen:
    """``python -m server`` (production flags) on ``port``, once ``/readyz`` says 200; its
    output goes to ``log`` (for the traceback and secret greps) or is discarded."""
    env = os.environ | {"AVATAR_BUNDLES": str(bundles), "AVATAR_PORT": str(port),
                        "AVATAR_SESSIONS_PER_MINUTE_PER_KEY": "100000"} | (extra or {})
    if max_sessions is not None:
        env |= {"AVATAR_MAX_SESSIONS": str(max_sessions),
                "AVATAR_MAX_SESSIONS_PER_KEY": str(max_sessions)}
    out = open(log, "w") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, "-m", "server"], cwd=ROOT, env=env, stdout=out,
                            stderr=subprocess.STDOUT)
    if log is not None:
        out.close()  # the child holds its own copy
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"http://127.0.0.1:{port}/readyz").status_code == 200:
                return proc
        if proc.poll() is not None:
            tail = log.read_text()[-2000:] if log is not None else ""
            raise SystemExit(f"the server exited with {proc.returncode}: {tail}")
        time.sleep(0.2)
    proc.kill()
    raise SystemExit("the server did not get ready in 120 s")


def speech_pcm(text: str = SENTENCES[1]) -> tuple[bytes, int]:
    """A live user's voice: espeak-ng speaking ``text`` (PCM s16le bytes, rate)."""
    from avatar_runtime.audio.tts import EspeakTTS

    speech = EspeakTTS().synthesize(text)
    return speech.pcm.astype("<i2").tobytes(), speech.sample_rate_hz


@dataclass
class Record:
    """One session of one virtual user."""

    user: int
    live: bool
    utterances: int = 0
    frames: int = 0
    repeated: int = 0
    missing: int = 0
    gaps_ms: list[float] = field(default_factory=list)
    gap_at_s: list[float] = field(default_factory=list)
    """When each gap ended (``time.monotonic``)."""
    slots: list[tuple[float, int]] = field(default_factory=list)
    """(when, 1 if fresh) of every frame of an utterance, with ``Fleet.trace`` (the ramp)."""
    failures: list[str] = field(default_factory=list)
    injected: str | None = None
    close_code: int | None = None
    started_s: float = 0.0

    def line(self) -> str:
        """The per-session line (LiveKit's load tester style)."""
        gap = f"{np.percentile(self.gaps_ms, 99):.0f}" if self.gaps_ms else "-"
        return (f"user {self.user:2d} {'live' if self.live else 'text'}: {self.utterances} "
                f"utterances, {self.frames} frames ({self.repeated} repeated, {self.missing} "
                f"missing), gap p99 {gap} ms, close {self.close_code}, "
                f"injected {self.injected or '-'}, "
                f"{'; '.join(self.failures) if self.failures else 'ok'}")


@dataclass
class Fleet:
    """The virtual users (module docstring)."""

    url: str
    users: int
    seconds: float
    duty: float = 0.3
    live_users: int = 0
    disconnect_p: float = 0.05
    interrupt_p: float = 0.05
    seed: int = 0
    records: list[Record] = field(default_factory=list)
    refused: int = 0
    pcm: tuple[bytes, int] | None = None
    tickets: list[str] = field(default_factory=list)
    """Every stream ticket the server issued (the soak greps its log for them)."""
    join_every_s: float = 0.2
    """Users join this far apart (5 a second, LiveKit's default; the ramp: 10 s)."""
    trace: bool = False

    async def run(self) -> list[Record]:
        if self.live_users and self.pcm is None:
            self.pcm = await asyncio.to_thread(speech_pcm)
        deadline = time.monotonic() + self.seconds
        async with httpx.AsyncClient(base_url=self.url, timeout=30) as http:
            users = []
            for i in range(self.users):
                users.append(asyncio.create_task(self._user(http, i, deadline)))
                await asyncio.sleep(self.join_every_s)
            await asyncio.gather(*users)
        return self.records

    async def _user(self, http: httpx.AsyncClient, i: int, deadline: float) -> None:
        rng = np.random.default_rng(self.seed * 1000 + i)
        live = i < self.live_users
        while time.monotonic() < deadline:
            r = await http.post("/v1/sessions", json={})
            if r.status_code in (429, 503):
                self.refused += 1
                await asyncio.sleep(float(r.headers.get("Retry-After", "1")))
                continue
            rec = Record(i, live, started_s=time.monotonic())
            self.records.append(rec)
            if r.status_code != 201:
                rec.failures.append(f"create: {r.status_code} {r.text[:120]}")
                await asyncio.sleep(1)
                continue
            info = r.json()
            self.tickets.append(info["ticket"])
            try:
                await self._session(info, rec, rng, deadline)
            except Exception as exc:  # noqa: BLE001 (every error is a failure on record)
                rec.failures.append(f"{type(exc).__name__}: {exc}"[:200])
            finally:
                await http.delete(f"/v1/sessions/{info['session_id']}")

    async def _session(self, info: dict, rec: Record, rng: np.random.Generator,
                       deadline: float) -> None:
        async with websockets.connect(info["stream_url"], max_size=2**22, compression=None,
                                      open_timeout=10, subprotocols=[
                                          "avatar.v1", f"avatar.ticket.{info['ticket']}"]) as ws:
            ready = json.loads(await ws.recv())
            fps = ready["fps"]
            for _ in range(int(rng.integers(2, 6))):
                if time.monotonic() > deadline:
                    break
                inject = rng.random()
                action = "disconnect" if inject < self.disconnect_p else \
                    "interrupt" if inject < self.disconnect_p + self.interrupt_p else None
                seconds = await self._utterance(ws, rec, rng, action, fps)
                if action == "disconnect":
                    rec.injected = "disconnect"
                    return
                if action == "interrupt":
                    rec.injected = "interrupt"
                think = seconds * (1 / self.duty - 1) * float(rng.uniform(0.5, 1.5))
                await self._idle(ws, min(think, max(0.0, deadline - time.monotonic())))
            await ws.close()
            rec.close_code = ws.close_code

    async def _idle(self, ws, seconds: float) -> None:  # noqa: ANN001
        """Read the idle stream for ``seconds``; an error or close is a failure."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                async with asyncio.timeout(left):
                    m = await ws.recv()
            except TimeoutError:
                return
            if isinstance(m, str) and _unexpected_error(json.loads(m)):
                raise RuntimeError(f"error while idle: {m[:200]}")

    async def _utterance(self, ws, rec: Record, rng: np.random.Generator,  # noqa: ANN001
                         action: str | None, fps: int) -> float:
        """Say one thing and read it to its end; returns its duration in seconds."""
        sender = None
        if rec.live:
            assert self.pcm is not None
            pcm, rate = self.pcm
            await ws.send(json.dumps({"type": "audio_start", "sample_rate_hz": rate}))
        else:
            n = int(rng.integers(1, 3))
            text = " ".join(SENTENCES[int(k)] for k in rng.integers(0, len(SENTENCES), n))
            await ws.send(json.dumps({"type": "say", "text": text, "request_id": "s"}))
        uid = expected = next_pts = last = None
        count, ended = 0, False
        cut_at = None if action is None else int(rng.integers(5, 30))
        try:
            async with asyncio.timeout(60):
                while True:
                    m = await ws.recv()
                    if isinstance(m, str):
                        d = json.loads(m)
                        kind = d["type"]
                        if _unexpected_error(d):
                            raise RuntimeError(f"server error {d.get('code')}: "
                                               f"{d.get('message')}")
                        if kind == "queued" and (uid is None or d["utterance_id"] == uid):
                            # a long text's queued comes once all of it is resolved: its
                            # frames may start first (uid from its started)
                            uid, expected = d["utterance_id"], d.get("frames")
                            if rec.live:
                                sender = asyncio.create_task(_send_live(ws, uid, pcm, rate))
                        elif kind == "started" and uid is None and not rec.live:
                            uid = d["utterance_id"]
                        elif kind == "complete" and d["utterance_id"] == uid:
                            expected = d["frames"]
                        elif kind in ("ended", "interrupted") and d["utterance_id"] == uid:
                            ended = True
                            break
                        continue
                    if m[5] != 1 or uid is None or m[12:24].rstrip(b"\0").decode() != uid:
                        continue
                    pts, now = int.from_bytes(m[8:12], "little"), time.perf_counter()
                    if self.trace:
                        rec.slots.append((time.monotonic(), 1 - (m[7] & 1)))
                    if next_pts is not None:
                        rec.missing += max(0, pts - next_pts)
                        rec.gaps_ms.append((now - last) * 1e3)
                        rec.gap_at_s.append(time.monotonic())
                    next_pts, last = pts + 1, now
                    count += 1
                    rec.frames += 1
                    rec.repeated += m[7] & 1
                    if cut_at is not None and count >= cut_at:
                        if action == "disconnect":
                            ws.transport.abort()  # no close frame: a TCP abort
                            return 0.0
                        if sender is not None:  # no more audio, and no end, after it
                            sender.cancel()
                            sender = None
                        await ws.send(json.dumps({"type": "interrupt", "utterance_id": uid,
                                                  "request_id": INTERRUPT_ID}))
                        cut_at = None
        except TimeoutError:
            raise RuntimeError(f"utterance {uid} did not end within 60 s") from None
        finally:  # an abort or an error: the audio stops with it
            if sender is not None and not ended:
                sender.cancel()
        if sender is not None:
            await sender
        rec.utterances += 1
        if action is None and expected is not None and abs(count - expected) > 1:
            rec.failures.append(f"utterance {uid}: {count} frames, expected {expected}")
        return (expected or count) / fps


INTERRUPT_ID = "interrupt"
"""The request id of the fleet's interrupts: one that races its utterance's end is answered
``not_found``, as the protocol says, which is not a failure."""


def _unexpected_error(message: dict) -> bool:
    return message.get("type") == "error" and not (
        message.get("code") == "not_found" and message.get("request_id") == INTERRUPT_ID)


async def _send_live(ws, uid: str, pcm: bytes, rate: int) -> None:  # noqa: ANN001
    """Stream ``pcm`` in 20 ms chunks at real time, then ``end``."""
    step = rate // 50 * 2
    t0 = time.perf_counter()
    for k, i in enumerate(range(0, len(pcm), step)):
        await ws.send(pcm[i:i + step])
        await asyncio.sleep(max(0.0, t0 + (k + 1) * 0.02 - time.perf_counter()))
    await ws.send(json.dumps({"type": "end", "utterance_id": uid}))


class MetricsSampler:
    """``/metrics`` every ``every_s``: (seconds since start, {SAMPLES name: value})."""

    def __init__(self, url: str, every_s: float = 5.0) -> None:
        self.url, self.every_s = url, every_s
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._task: asyncio.Task | None = None
        self.t0 = time.monotonic()

    async def sample(self) -> dict[str, float]:
        from prometheus_client.parser import text_string_to_metric_families

        async with httpx.AsyncClient(timeout=10) as http:
            text = (await http.get(f"{self.url}/metrics")).text
        values = {}
        for family in text_string_to_metric_families(text):
            for s in family.samples:
                if s.name in SAMPLES and not s.labels:
                    values[s.name] = s.value
        self.samples.append((time.monotonic() - self.t0, values))
        return values

    async def _loop(self) -> None:
        while True:
            with contextlib.suppress(httpx.HTTPError):
                await self.sample()
            await asyncio.sleep(self.every_s)

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task


def rss_growth(samples: list[tuple[float, dict[str, float]]], after_s: float
               ) -> tuple[float, float]:
    """(RSS growth in MB from the first sample at or after ``after_s`` to the last, the linear
    fit's slope in MB per minute over the same span)."""
    span = [(t, v["process_resident_bytes"] / 2**20) for t, v in samples
            if t >= after_s and "process_resident_bytes" in v]
    if len(span) < 2:
        return 0.0, 0.0
    t, mb = np.array(span).T
    slope = float(np.polyfit(t / 60, mb, 1)[0])
    return float(mb[-1] - mb[0]), slope
