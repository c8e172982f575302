"""Every debug fault hook (``server.faults``, C-05 to C-07 of RELIABILITY.md) against a real
server: what the faulted session sees, and that every other session is untouched."""

from __future__ import annotations

import base64
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import (
    connect,
    free_port,
    live_server,
    new_session,
    read_until,
    run,
    wait_free,
)
from tests.server.test_stream import close_code
from tests.speech.conftest import encode

ROOT = Path(__file__).resolve().parents[2]
SENTENCE = "Hello, I am your assistant. How can I help?"


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=4, max_sessions_per_key=4, faults=True,
                     sessions_per_minute_per_key=10_000) as s:
        yield s
        assert s.logs.tracebacks() == []


def client(server) -> httpx.AsyncClient:
    return httpx.AsyncClient(base_url=server.url, timeout=30)


async def say(c: httpx.AsyncClient, info: dict, text: str = SENTENCE) -> dict:
    r = await c.post(f"/v1/sessions/{info['session_id']}/say", json={"text": text})
    assert r.status_code == 200, r.text
    return r.json()


def mine(frames: list, uid: str) -> list[dict]:
    return [h for h, _ in frames if h["kind"] == 1 and h["utterance_id"] == uid]


def test_an_inference_fault_closes_its_session_1011_and_leaves_the_other_whole(server):
    async def go():
        async with client(server) as c:
            victim, bystander = await new_session(c), await new_session(c)
            async with connect(victim) as a, connect(bystander) as b:
                await read_until(a, "ready")
                await read_until(b, "ready")
                r = await c.post("/debug/faults", json={"fault": "inference_error",
                                                        "session": victim["session_id"]})
                assert r.json() == {"armed": "inference_error",
                                    "session": victim["session_id"]}
                said_b = await say(c, bystander)
                await say(c, victim, "Hello.")  # one sentence: resolved before it renders
                code, texts = await close_code(a)
                assert code == 1011 and texts[-1]["code"] == "internal"
                _, frames = await read_until(b, "ended", utterance_id=said_b["utterance_id"])
                got = mine(frames, said_b["utterance_id"])
                assert abs(len(got) - said_b["frames"]) <= 1  # every frame of it
                # the bystander goes on speaking after the fault
                again = await say(c, bystander, "And again.")
                _, frames = await read_until(b, "ended", utterance_id=again["utterance_id"])
                assert abs(len(mine(frames, again["utterance_id"])) - again["frames"]) <= 1
            await wait_free(server)
            assert (await c.get("/readyz")).status_code == 200
        assert server.metric("sessions_total", outcome="error") >= 1

    run(go())


def test_a_blocked_render_repeats_slots_on_the_clock_and_the_stream_goes_on(server):
    async def go():
        async with client(server) as c:
            info = await new_session(c)
            async with connect(info) as ws:
                await read_until(ws, "ready")
                said = await say(c, info)
                await read_until(ws, "started", utterance_id=said["utterance_id"])
                await c.post("/debug/faults", json={"fault": "block_render", "seconds": 1.0})
                t0 = time.perf_counter()
                _, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
                got = mine(frames, said["utterance_id"])
                took = time.perf_counter() - t0
            await wait_free(server)
        pts = [h["pts"] for h in got]
        assert pts == list(range(pts[0], pts[0] + len(pts)))  # no slot lost
        assert sum(h["flags"] & 1 for h in got) >= 10  # a 1 s hang: its slots repeat
        # on the clock: the rest of the utterance did not wait out the hang on top
        assert took < said["duration_s"] + 0.9

    run(go())


def test_a_slow_encoder_skips_frames_before_encoding_and_says_so(server):
    async def go():
        async with client(server) as c:
            info = await new_session(c, format="webm-vp8")
            async with connect(info) as ws:
                await read_until(ws, "ready")
                await c.post("/debug/faults", json={"fault": "slow_encoder", "seconds": 0.12,
                                                    "count": 20, "session": info["session_id"]})
                said = await say(c, info)
                texts, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
                texts += (await read_until(ws, "stats"))[0]
            await wait_free(server)
        stats = [t for t in texts if t["type"] == "stats"][-1]
        assert stats["dropped"]["server"] > 0 and stats["dropped"]["connection"] == 0
        assert stats["frames_dropped"] == stats["dropped"]["server"]
        pts = [h["pts"] for h, _ in frames if h["kind"] == 1]
        gaps = sum(b - a - 1 for a, b in zip(pts, pts[1:], strict=False))
        assert 0 < gaps <= stats["dropped"]["server"]  # the skips are the counted drops
        assert server.metric("frames_dropped_total", where="server") > 0

    run(go())


def test_a_tts_fault_fails_that_say_only(server):
    async def go():
        async with client(server) as c:
            info = await new_session(c)
            await c.post("/debug/faults", json={"fault": "tts_error"})
            r = await c.post(f"/v1/sessions/{info['session_id']}/say", json={"text": "Hi."})
            assert r.status_code == 422 and r.json()["error"]["code"] == "tts_failed"
            assert "injected fault" in r.json()["error"]["message"]
            await say(c, info, "Hi.")  # the next one speaks
            await c.delete(f"/v1/sessions/{info['session_id']}")
            await wait_free(server)

    run(go())


def test_an_aligner_fault_fails_that_recording_only(server, speech):
    audio = base64.b64encode(encode(speech.pcm, speech.sample_rate_hz, "wav")).decode()

    async def go():
        async with client(server) as c:
            info = await new_session(c)
            url = f"/v1/sessions/{info['session_id']}/say"
            await c.post("/debug/faults", json={"fault": "aligner_error"})
            r = await c.post(url, json={"audio": audio})
            assert r.status_code == 503, r.text
            assert r.json()["error"]["code"] == "recognizer_unavailable"
            r = await c.post(url, json={"audio": audio})
            assert r.status_code == 200, r.text
            await c.delete(f"/v1/sessions/{info['session_id']}")
            await wait_free(server)

    run(go())


def test_a_fault_for_an_unknown_session_is_404(server):
    r = httpx.post(f"{server.url}/debug/faults", json={"fault": "inference_error",
                                                       "session": "nope"})
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"


@pytest.mark.slow
def test_the_crash_fault_kills_the_process(bundles):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "avatar_runtime.cli", "serve", "--bundles",
                             str(bundles), "--port", str(port)], cwd=ROOT,
                            env=os.environ | {"AVATAR_FAULTS": "1"}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None and time.monotonic() < deadline
            try:
                if httpx.get(f"{url}/livez").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        r = httpx.post(f"{url}/debug/faults", json={"fault": "crash", "seconds": 0.2})
        assert r.json() == {"armed": "crash"}  # the reply goes out first
        assert proc.wait(10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
