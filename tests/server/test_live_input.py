"""Streamed text and live audio over the WebSocket: open, feed, end; bad chunks; disconnects."""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import numpy as np
import pytest

from avatar_runtime.speech.decode import resample
from tests.server.conftest import (
    connect,
    live_server,
    new_session,
    read_until,
    run,
    wait_free,
)


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=2, sessions_per_minute_per_key=10_000) as s:
        tasks = s.metric("asyncio_tasks")
        yield s
        time.sleep(2)
        assert s.metric("active_sessions") == 0 and not s.state.manager.sessions
        assert abs(s.metric("asyncio_tasks") - tasks) <= 2
        assert s.logs.tracebacks() == []


def test_streamed_text_plays_as_it_comes(server):
    async def go():
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            async with connect(info) as ws:
                await ws.send(json.dumps({"type": "say", "text": "Hello there", "more": True,
                                          "request_id": "r1"}))
                texts, _ = await read_until(ws, "queued")
                queued = texts[-1]
                assert queued["open"] is True and queued["request_id"] == "r1"
                uid = queued["utterance_id"]
                await ws.send(json.dumps({"type": "append", "utterance_id": uid,
                                          "text": ". How are you"}))
                await read_until(ws, "started", utterance_id=uid)  # the first sentence
                await ws.send(json.dumps({"type": "append", "utterance_id": uid,
                                          "text": " today?"}))
                await ws.send(json.dumps({"type": "end", "utterance_id": uid}))
                texts, binaries = await read_until(ws, "ended", utterance_id=uid)
                done = next(t for t in texts if t["type"] == "complete")
                assert done["text"] == "Hello there. How are you today?"
                video = [h for h, _ in binaries if h["kind"] == 1 and h["utterance_id"] == uid]
                audio = [h for h, _ in binaries if h["kind"] == 2 and h["utterance_id"] == uid]
                assert len(video) == len(audio) > 0  # spoken, a chunk per frame
                await ws.send(json.dumps({"type": "append", "utterance_id": uid,
                                          "text": "more"}))
                texts, _ = await read_until(ws, "error")
                assert "no open text utterance" in texts[-1]["message"]
            await wait_free(server)

    run(go())


def test_live_audio_follows_the_speech_and_reports_its_latency(server, speech):
    pcm = resample(speech.pcm, speech.sample_rate_hz, 16000)

    async def go():
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            async with connect(info) as ws:
                await ws.send(json.dumps({"type": "audio_start", "format": "pcm_s16le",
                                          "sample_rate_hz": 16000}))
                texts, _ = await read_until(ws, "queued")
                uid = texts[-1]["utterance_id"]
                first_video: list[float] = []
                errors: list[dict] = []

                async def reader():
                    while True:
                        m = await ws.recv()
                        if isinstance(m, bytes):
                            from server.protocol import unpack

                            h, _ = unpack(m)
                            if h["kind"] == 1 and h["utterance_id"] == uid and not first_video:
                                first_video.append(time.perf_counter())
                        elif (msg := json.loads(m))["type"] == "ended":
                            return
                        elif msg["type"] == "error":
                            errors.append(msg)

                task = asyncio.ensure_future(reader())
                t0 = time.perf_counter()
                for i in range(0, len(pcm), 320):  # 20 ms chunks, paced as a microphone
                    await ws.send(pcm[i:i + 320].tobytes())
                    await asyncio.sleep(max(0.0, t0 + (i + 320) / 16000 - time.perf_counter()))
                await ws.send(b"\x01")  # an odd byte count: an error, the stream goes on
                await ws.send(json.dumps({"type": "end", "utterance_id": uid}))
                await asyncio.wait_for(task, 30)
                assert [e["code"] for e in errors] == ["invalid_audio"]
                assert "whole 2-byte samples" in errors[0]["message"]
                latency = (first_video[0] - t0) * 1e3
                print(f"live audio: first video frame {latency:.0f} ms after the first chunk")
            await wait_free(server)

    run(go())


def test_a_live_audio_session_is_freed_on_disconnect(server):
    async def go():
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            ws = await connect(info)
            await ws.send(json.dumps({"type": "audio_start", "sample_rate_hz": 48000}))
            await read_until(ws, "queued")
            rng = np.random.default_rng(0)
            for _ in range(10):
                await ws.send((rng.normal(0, 3000, 960)).astype("<i2").tobytes())
            ws.transport.abort()
            assert await wait_free(server) <= 1.0

    run(go())


@pytest.mark.parametrize("message, words", [
    ({"type": "audio_start", "format": "mp3"}, "format"),
    ({"type": "audio_start", "sample_rate_hz": 4000}, "sample_rate_hz"),
    ({"type": "end", "utterance_id": "nope"}, "no open utterance"),
    ({"type": "append", "utterance_id": "nope", "text": "x"}, "no open text utterance"),
])
def test_bad_live_messages_are_errors_and_the_stream_goes_on(server, message, words):
    async def go():
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            async with connect(info) as ws:
                await ws.send(json.dumps(message))
                texts, _ = await read_until(ws, "error")
                assert words in texts[-1]["message"]
                await ws.send(json.dumps({"type": "ping"}))
                await read_until(ws, "pong")
            await wait_free(server)

    run(go())


@pytest.mark.parametrize("path, size", [("/v1/sessions", 3_000_000),
                                        ("/v1/sessions/none/say", 20_000_000)])
def test_an_oversized_upload_gets_its_413_while_still_sending(server, path, size):
    """urllib sends the whole body before it reads: the server drains it, then answers 413
    (it used to close first, and the client saw a connection reset)."""
    import urllib.error
    import urllib.request

    req = urllib.request.Request(server.url + path, data=b"x" * size, method="POST",
                                 headers={"Content-Type": "application/json"})
    with pytest.raises(urllib.error.HTTPError) as caught:
        urllib.request.urlopen(req, timeout=30)
    assert caught.value.code == 413
    assert json.loads(caught.value.read())["error"]["code"] == "payload_too_large"
