"""The WebSocket protocol against a real uvicorn (production flags) and the websockets client.

RELIABILITY.md C1/C5 in tier T1: the happy path's frame count, disconnects freeing the session
within 1 s, a slow consumer, admission at the cap, tickets, Origin, oversized and malformed
messages, faults, drain and shutdown. Every module server's log must end with no traceback and
no ticket in it.
"""

from __future__ import annotations

import asyncio
import json
import time

import httpx
import pytest
import websockets
from websockets.exceptions import ConnectionClosed, InvalidStatus

from tests.server.conftest import (
    connect,
    live_server,
    new_session,
    read_until,
    run,
    wait_free,
)

SENTENCE = "Hello, I am your assistant. How can I help?"
ISSUED: list[str] = []


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=2, faults=True, sessions_per_minute_per_key=10_000,
                     allowed_origins=["https://app.example"]) as s:
        tasks, fds = s.metric("asyncio_tasks"), s.metric("process_open_fds_count")
        assert tasks > 0 and fds > 0
        yield s
        time.sleep(2)  # the common oracle (RELIABILITY.md): back to the baseline
        assert s.metric("active_sessions") == 0 and not s.state.manager.sessions
        assert abs(s.metric("asyncio_tasks") - tasks) <= 2
        assert s.metric("process_open_fds_count") - fds <= 3
        assert s.metric("send_queue_depth") == 0
        assert s.logs.tracebacks() == []
        log = s.logs.text()
        assert ISSUED and not [t for t in ISSUED if t in log], "a ticket reached the log"


def session(server) -> httpx.AsyncClient:
    return httpx.AsyncClient(base_url=server.url, timeout=30)


async def open_session(client: httpx.AsyncClient, **body) -> dict:
    info = await new_session(client, **body)
    ISSUED.append(info["ticket"])
    return info


async def say_once(server, text: str, **options) -> tuple[dict, dict, list[dict], list]:  # noqa: ANN001
    """A session with ``options`` says ``text``: (ready, say reply, text and binary messages
    until the utterance ended); the session is freed afterwards."""
    async with session(server) as c:
        info = await open_session(c, **options)
        async with connect(info) as ws:
            ready = json.loads(await ws.recv())
            said = (await c.post(f"/v1/sessions/{info['session_id']}/say",
                                 json={"text": text})).json()
            texts, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
        await wait_free(server)
    return ready, said, texts, frames


async def close_code(ws) -> tuple[int, list[dict]]:  # noqa: ANN001
    """Read until the server closes; (close code, the text messages on the way)."""
    texts = []
    try:
        async with asyncio.timeout(20):
            while True:
                m = await ws.recv()
                if isinstance(m, str):
                    texts.append(json.loads(m))
    except ConnectionClosed as exc:
        if exc.rcvd is None:
            return 1006, texts
        assert len(exc.rcvd.reason.encode()) <= 123
        return exc.rcvd.code, texts


def test_happy_path_frames_equal_duration_then_ended(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c, style="happy")
            async with connect(info) as ws:
                assert ws.subprotocol == "avatar.v1"
                assert ws.response.headers.get("Sec-WebSocket-Extensions") is None
                ready = json.loads(await ws.recv())
                assert ready["type"] == "ready" and ready["width"] == 128
                said = (await c.post(f"/v1/sessions/{info['session_id']}/say",
                                     json={"text": SENTENCE})).json()
                texts, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
                mine = [h for h, _ in frames if h["kind"] == 1
                        and h["utterance_id"] == said["utterance_id"]]
                assert abs(len(mine) - round(said["duration_s"] * 25)) <= 1
                pts = [h["pts"] for h, _ in frames if h["kind"] == 1]
                assert pts == sorted(pts) and len(set(pts)) == len(pts)
                kinds = [t["type"] for t in texts]
                assert kinds.index("started") < kinds.index("ended")
                started = next(t for t in texts if t["type"] == "started")
                assert started["ttff_ms"] > 0
                import numpy as np

                _, payload = frames[-1]
                rgba = np.frombuffer(payload, np.uint8).reshape(128, 128, 4)
                assert rgba[0, 0, 3] < 32 and rgba[64, 64, 3] > 200  # the matte
                # the same over the socket, with a request id
                await ws.send(json.dumps({"type": "say", "request_id": "r9",
                                          "visemes": [{"viseme": "aa", "start_s": 0,
                                                       "end_s": 0.4}]}))
                texts, frames = await read_until(ws, "queued")
                queued = texts[-1]
                assert queued["request_id"] == "r9" and queued["frames"] == 20
                _, frames = await read_until(ws, "ended", utterance_id=queued["utterance_id"])
                assert abs(sum(h["utterance_id"] == queued["utterance_id"]
                               for h, _ in frames if h["kind"] == 1) - 20) <= 1
                await ws.send('{"type": "ping", "request_id": "p"}')
                texts, _ = await read_until(ws, "pong")
                assert texts[-1]["request_id"] == "p"
            await wait_free(server)
        assert server.metric("frames_sent_total") > 0
        assert server.metric("sessions_total", outcome="closed") >= 1

    run(go())


def test_tts_audio_arrives_with_the_frames(server):
    _, said, _, frames = run(say_once(server, "Good morning.", tts=True))
    audio = [(h, p) for h, p in frames if h["kind"] == 2]
    assert audio and all(h["utterance_id"] == said["utterance_id"] for h, _ in audio)
    assert audio[0][0]["sample_rate_hz"] > 8000
    samples = sum(len(p) // 2 for _, p in audio)
    assert samples > 0.3 * audio[0][0]["sample_rate_hz"]


@pytest.mark.parametrize("how", ["close", "abort"])
def test_disconnect_frees_the_session_within_1s(server, how):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            ws = await connect(info)
            await c.post(f"/v1/sessions/{info['session_id']}/say", json={"text": SENTENCE})
            await read_until(ws, "started")
            sent = server.metric("frames_sent_total")
            if how == "close":
                await ws.close()
            else:
                ws.transport.abort()
            freed = await wait_free(server)
            assert freed <= 1.0
            await asyncio.sleep(0.2)
            assert server.metric("frames_sent_total") - sent < 40  # nothing after the free
            assert server.metric("active_sessions") == 0

    run(go())


def test_interrupt_stops_the_utterance(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            async with connect(info) as ws:
                said = (await c.post(f"/v1/sessions/{info['session_id']}/say",
                                     json={"text": SENTENCE * 2})).json()
                await read_until(ws, "started")
                await ws.send(json.dumps({"type": "interrupt"}))
                texts, frames = await read_until(ws, "interrupted")
                assert texts[-1]["utterance_id"] == said["utterance_id"]
                _, after = await read_until(ws, "stats")
                assert not [h for h, _ in after if h["utterance_id"] == said["utterance_id"]]
                await ws.send(json.dumps({"type": "interrupt", "utterance_id": "nope"}))
                texts, _ = await read_until(ws, "error")
                assert texts[-1]["code"] == "not_found"  # and the stream stays open
                await ws.send('{"type": "say", "text": ""}')
                texts, _ = await read_until(ws, "error")
                assert texts[-1]["code"] == "invalid_request"
                await ws.send('{"type": "ping"}')
                await read_until(ws, "pong")
            await wait_free(server)

    run(go())


def test_slow_consumer_is_dropped_or_closed_and_others_keep_going(server):
    async def go():
        async with session(server) as c:
            dropped = server.metric("frames_dropped_total", where="connection")
            slow_info, fast_info = await open_session(c), await open_session(c)
            slow = await connect(slow_info, max_queue=1)
            async with connect(fast_info) as fast:
                for info in (slow_info, fast_info):
                    await c.post(f"/v1/sessions/{info['session_id']}/say",
                                 json={"text": SENTENCE * 3})
                # the fast client reads everything for 5 s; the slow one reads nothing
                counts, t0 = 0, time.perf_counter()
                while time.perf_counter() - t0 < 5:
                    m = await fast.recv()
                    counts += isinstance(m, bytes)
                assert counts >= 100  # 25 fps for 5 s, minus start-up
                code, texts = await close_code(slow)
                assert code == 1013 or server.metric("frames_dropped_total",
                                                     where="connection") > dropped
                if code == 1013:
                    assert texts[-1]["type"] == "error" and texts[-1]["code"] == "slow_consumer"
                m = await fast.recv()  # still streaming
                assert m
            await wait_free(server)

    run(go())


def test_admission_at_the_cap(server):
    async def go():
        async with session(server) as c:
            responses = await asyncio.gather(*(c.post("/v1/sessions", json={})
                                               for _ in range(6)))
            ok = [r for r in responses if r.status_code == 201]
            refused = [r for r in responses if r.status_code != 201]
            assert len(ok) == 2
            assert all(r.status_code == 503 and r.json()["error"]["code"] == "at_capacity"
                       and r.headers["Retry-After"] for r in refused)
            ISSUED.extend(r.json()["ticket"] for r in ok)
            for r in ok:
                await c.delete(f"/v1/sessions/{r.json()['session_id']}")

    run(go())


def test_tickets_and_origin_are_checked_before_accept(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            other = await open_session(c)
            for ticket, status in (("", 401), ("forged", 401), (other["ticket"], 401)):
                with pytest.raises(InvalidStatus) as exc:
                    await connect(info, ticket=ticket)
                assert exc.value.response.status_code == status
                assert json.loads(exc.value.response.body)["error"]["code"] == "unauthorized"
            other_ws = f"{server.url.replace('http', 'ws')}/v1/sessions/{info['session_id']}" \
                       "/stream"
            for origin in ("https://evil.example", "null", "https://app.example.evil.net",
                           "http://app.example"):
                with pytest.raises(InvalidStatus) as exc:
                    await websockets.connect(other_ws, origin=origin,
                                             subprotocols=[f"avatar.ticket.{info['ticket']}"])
                assert exc.value.response.status_code == 403
            # the ticket still works: refusals before accept consumed nothing but the forged
            async with websockets.connect(other_ws + f"?ticket={info['ticket']}",
                                          origin="https://app.example", max_size=2**20) as ws:
                assert json.loads(await ws.recv())["type"] == "ready"
                with pytest.raises(InvalidStatus) as exc:  # single use
                    await connect(info)
                assert exc.value.response.status_code == 401
            await c.delete(f"/v1/sessions/{other['session_id']}")
            await wait_free(server)

    run(go())


@pytest.mark.parametrize(("message", "code", "error"), [
    ("x" * 65537, 1009, None),
    ("{not json", 1008, "malformed_json"),
    ('{"type": "dance"}', 1008, "unknown_type"),
    (b"\x00\x01", 1008, "binary_not_accepted"),
])
def test_bad_client_messages_close_the_stream(server, message, code, error):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            async with connect(info) as ws:
                await ws.send(message)
                got, texts = await close_code(ws)
            assert got == code
            if error is not None:
                assert texts[-1] == {**texts[-1], "type": "error", "code": error,
                                     "close_code": code}
            await wait_free(server)
            assert (await c.get("/livez")).status_code == 200

    run(go())


def test_message_flood_closes_1008(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            async with connect(info) as ws:
                for _ in range(200):
                    await ws.send('{"type": "ping"}')
                got, texts = await close_code(ws)
            assert got == 1008 and texts[-1]["code"] == "message_flood"
            await wait_free(server)

    run(go())


def test_delete_closes_1000_and_a_pipeline_fault_closes_1011(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            async with connect(info) as ws:
                await read_until(ws, "ready")
                assert (await c.delete(f"/v1/sessions/{info['session_id']}")).status_code == 204
                got, texts = await close_code(ws)
            assert got == 1000 and texts[-1]["type"] == "closed"
            victim, bystander = await open_session(c), await open_session(c)
            async with connect(victim) as a, connect(bystander) as b:
                await read_until(a, "stats")
                await c.post("/debug/faults", json={"fault": "inference_error"})
                # idle frames come from the style's idle loop, not the renderer: speech renders
                said = await c.post(f"/v1/sessions/{victim['session_id']}/say",
                                    json={"text": "Hello."})
                assert said.status_code == 200, said.text
                codes = []
                for ws in (a, b):
                    try:
                        async with asyncio.timeout(3):
                            got, texts = await close_code(ws)
                        codes.append(got)
                    except TimeoutError:
                        codes.append(None)  # still open: unaffected
                assert sorted(codes, key=str).count(1011) == 1 and None in codes
            await wait_free(server)
            assert (await c.get("/readyz")).status_code == 200

    run(go())


def test_drain_finishes_utterances_then_closes_1012(bundles):
    with live_server(bundles, drain_timeout_s=10) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                info = await new_session(c)
                async with connect(info) as ws:
                    said = (await c.post(f"/v1/sessions/{info['session_id']}/say",
                                         json={"text": SENTENCE})).json()
                    await read_until(ws, "started")
                    t0 = time.perf_counter()
                    server.server.handle_exit(15, None)  # SIGTERM: drain first
                    while (await c.get("/readyz")).status_code == 200:  # noqa: ASYNC110
                        await asyncio.sleep(0.02)
                    assert time.perf_counter() - t0 < 1.0
                    refused = await c.post("/v1/sessions", json={})
                    assert refused.status_code == 503
                    assert refused.json()["error"]["code"] == "draining"
                    texts, frames = await read_until(ws, "ended",
                                                     utterance_id=said["utterance_id"])
                    n = sum(h["utterance_id"] == said["utterance_id"] for h, _ in frames
                            if h["kind"] == 1)
                    assert abs(n - said["frames"]) <= 1  # it played to its end
                    got, texts = await close_code(ws)
                assert got == 1012
                assert texts[-1]["code"] == "server_draining" and texts[-1]["retry_after_s"]

        run(go())
        server._thread.join(15)
        assert not server._thread.is_alive(), "the server did not exit after the drain"
        assert server.logs.tracebacks() == []


def test_say_interrupt_100_times_leaks_nothing(bundles):
    with live_server(bundles, control_messages_per_s=5000) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                info = await new_session(c)
                async with connect(info) as ws:
                    await read_until(ws, "ready")
                    tasks = server.metric("asyncio_tasks")
                    say = json.dumps({"type": "say", "visemes": [
                        {"viseme": "aa", "start_s": 0, "end_s": 0.3}]})
                    for _ in range(100):
                        await ws.send(say)
                        await ws.send('{"type": "interrupt"}')
                    await ws.send('{"type": "ping", "request_id": "last"}')
                    texts, _ = await read_until(ws, "pong")
                    assert sum(t["type"] == "queued" for t in texts) == 100
                    assert not [t for t in texts if t["type"] == "error"]
                    await asyncio.sleep(0.5)
                    assert not server.state.manager.sessions[info["session_id"]].speaking
                    assert abs(server.metric("asyncio_tasks") - tasks) <= 2
                    said = (await c.post(f"/v1/sessions/{info['session_id']}/say",
                                         json={"text": "Still here."})).json()
                    _, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
                    assert abs(sum(h["utterance_id"] == said["utterance_id"] for h, _ in frames
                                   if h["kind"] == 1) - said["frames"]) <= 1
                await wait_free(server)

        run(go())


def test_the_sidecar_carries_what_each_frame_was_made_from(server):
    import numpy as np

    _, said, texts, frames = run(say_once(server, "Hello there.", sidecar=True))
    uid = said["utterance_id"]
    side = {t["pts"]: t for t in texts if t["type"] == "frame"}
    video = {h["pts"]: p for h, p in frames if h["kind"] == 1}
    mine = [t for t in side.values() if t["utterance_id"] == uid]
    assert abs(len(mine) - said["frames"]) <= 1
    assert [t["viseme"]["id"] for t in sorted(mine, key=lambda t: t["pts"])] == \
        said["visemes"][:len(mine)]
    v = mine[len(mine) // 2]["viseme"]
    assert set(v) == {"id", "ovr", "azure", "polly"} and isinstance(v["azure"], int)
    engine = server.state.avatars.loaded["tiny"].engine
    checked = 0
    for pts in sorted(side)[-40::8]:
        t = side[pts]
        if t["repeated"] or pts not in video:
            continue
        params = np.asarray(t["params"], np.float32)
        assert params.shape == (518,)
        again = engine.render(params[None])[0].astype(np.int16)
        sent = np.frombuffer(video[pts], np.uint8).reshape(again.shape).astype(np.int16)
        assert np.abs(again - sent).mean() < 1.0  # the sidecar's params made this frame
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("fmt", ["webm-vp8", "webm-vp9", "mp4-h264-packed"])
def test_an_encoded_stream_is_one_file_with_the_matte(server, fmt, tmp_path):
    import av
    import numpy as np

    from avatar_runtime.encode import unpack_packed
    from avatar_runtime.media import read_video

    sent = server.metric("frames_sent_total")
    ready, said, _, frames = run(say_once(server, "Hello there.", format=fmt))
    assert ready["video_format"] == fmt
    video = [(h, p) for h, p in frames if h["kind"] == 1]
    assert server.metric("frames_sent_total") >= sent + len(video)  # encoded frames count
    assert {h["format"] for h, _ in video} == {{"webm-vp8": 2, "webm-vp9": 3}.get(fmt, 4)}
    assert {(h["width"], h["height"]) for h, _ in video} == {(128, 128)}
    assert sum(h["utterance_id"] == said["utterance_id"] for h, _ in video) in \
        range(said["frames"] - 1, said["frames"] + 2)
    path = tmp_path / ("stream.mp4" if fmt.startswith("mp4") else "stream.webm")
    path.write_bytes(b"".join(p for _, p in video))  # from the stream's first message on
    if fmt.startswith("mp4"):
        with av.open(str(path)) as f:
            pictures = [x.to_ndarray(format="rgb24") for x in f.decode(video=0)]
        assert pictures[0].shape == (128, 256, 3)  # colour | matte
        frames = np.stack([unpack_packed(p) for p in pictures])
    else:
        frames = read_video(path).frames
    assert len(frames) >= len(video) - 2  # the muxer runs one frame behind
    alpha = frames[..., 3]
    assert alpha[:, 0, 0].max() < 40 and alpha[:, 64, 64].min() > 200


def test_an_error_reply_echoes_the_request_id_of_the_message_that_failed(server):
    async def go():
        async with session(server) as c:
            info = await open_session(c)
            async with connect(info) as ws:
                for rid, message in (
                        ("s1", {"type": "say", "text": "hi", "style": "no-such-preset"}),
                        ("s2", {"type": "say", "text": 5}),
                        ("t1", {"type": "set_style", "style": "no-such-preset"}),
                        ("t2", {"type": "set_style", "style": {"point": [1e9]}}),
                        ("e1", {"type": "end", "utterance_id": "nope"})):
                    await ws.send(json.dumps({**message, "request_id": rid}))
                    texts, _ = await read_until(ws, "error")
                    assert texts[-1]["request_id"] == rid, texts[-1]
                await ws.send(json.dumps({"type": "set_style", "style": "nope"}))
                texts, _ = await read_until(ws, "error")
                assert "request_id" not in texts[-1]  # none given, none made up
            await wait_free(server)

    run(go())
