"""Session and process lifecycle against a real server: timeouts, half-open clients, bad
bundles, the loop-lag metric, and ``avatar serve`` as a process (SIGTERM, refused settings)."""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import connect, free_port, live_server, new_session, read_until, run

ROOT = Path(__file__).resolve().parents[2]


def test_idle_timeout_and_unconnected_sessions_end(bundles):
    with live_server(bundles, idle_timeout_s=0.6, ticket_ttl_s=0.4, max_sessions=2) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                lonely = await new_session(c)
                info = await new_session(c)
                async with connect(info) as ws:
                    texts, _ = await read_until(ws, "closed", timeout_s=10)
                    assert texts[-1]["reason"] == "idle_timeout"
                    await asyncio.sleep(0.3)
                    assert ws.close_code == 1000
                await asyncio.sleep(0.3)
                assert (await c.get(f"/v1/sessions/{lonely['session_id']}")).status_code == 404
                assert not server.state.manager.sessions

        run(go())
        assert server.metric("sessions_total", outcome="expired") == 1
        assert server.metric("sessions_total", outcome="idle_timeout") == 1


def test_a_session_past_its_time_limit_closes_1008(bundles):
    with live_server(bundles, max_session_s=0.5) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                info = await new_session(c)
                async with connect(info) as ws:
                    texts, _ = await read_until(ws, "error", timeout_s=10)
                    assert texts[-1]["code"] == "session_time_limit"
                    assert texts[-1]["close_code"] == 1008
                await asyncio.sleep(0.3)
                assert not server.state.manager.sessions

        run(go())
        assert server.metric("sessions_total", outcome="policy") == 1


def test_half_open_client_is_closed_by_the_keepalive(bundles):
    interval, timeout = 0.3, 0.6
    with live_server(bundles, ws_ping_interval_s=interval, ws_ping_timeout_s=timeout) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                info = await new_session(c)
                ws = await connect(info)
                await read_until(ws, "ready")
                ws.transport.pause_reading()  # no pongs from here on, like a stalled peer
                t0 = time.perf_counter()
                while server.state.manager.sessions:
                    assert time.perf_counter() - t0 < interval + timeout + 3, "not freed"
                    await asyncio.sleep(0.05)
                ws.transport.abort()

        run(go())
        assert server.logs.tracebacks() == []


def test_missing_and_corrupt_bundles_keep_liveness_and_fail_readiness(bundles, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with live_server(empty) as server:
        assert httpx.get(f"{server.url}/livez").status_code == 200
        ready = httpx.get(f"{server.url}/readyz")
        assert ready.status_code == 503 and ready.json()["error"]["code"] == "bundle_invalid"
        refused = httpx.post(f"{server.url}/v1/sessions", json={})
        assert refused.status_code == 503 and refused.json()["error"]["code"] == "bundle_invalid"
    bad = tmp_path / "bad"
    shutil.copytree(bundles / "tiny", bad / "tiny")
    model = next((bad / "tiny" / "models").glob("*.onnx"))
    data = bytearray(model.read_bytes())
    data[len(data) // 2] ^= 0xFF
    model.write_bytes(bytes(data))
    with live_server(bad) as server:
        ready = httpx.get(f"{server.url}/readyz?verbose=true").json()
        assert ready["error"]["code"] == "bundle_invalid"
        assert model.name in ready["error"]["message"]  # names the file at fault
        assert server.metric("bundle_load_failures_total") == 1
        assert httpx.get(f"{server.url}/livez").status_code == 200


def test_a_blocked_loop_shows_in_the_lag_metric(bundles):
    with live_server(bundles, faults=True) as server:
        r = httpx.post(f"{server.url}/debug/faults", json={"fault": "block_loop",
                                                            "seconds": 0.8})
        assert r.status_code == 200
        time.sleep(0.5)  # the ticker's next sweeps see how late they woke
        assert server.metric("event_loop_lag_seconds") >= 0.4
        assert httpx.get(f"{server.url}/debug/sessions").json() == {"sessions": []}


def _serve(env: dict[str, str], *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "avatar_runtime.cli", "serve", *args],
                            cwd=ROOT, env=os.environ | env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
def test_avatar_serve_drains_on_sigterm_and_exits_0(bundles):
    port = free_port()
    proc = _serve({"AVATAR_DRAIN_TIMEOUT_S": "5"}, "--bundles", str(bundles), "--port",
                  str(port))
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stdout.read()
            try:
                if httpx.get(f"{url}/readyz").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)

        async def go():
            async with httpx.AsyncClient(base_url=url) as c:
                info = await new_session(c)
                async with connect(info) as ws:
                    await read_until(ws, "ready")
                    t0 = time.perf_counter()
                    proc.send_signal(signal.SIGTERM)
                    texts, _ = await read_until(ws, "error", timeout_s=10)
                    assert texts[-1]["code"] == "server_draining"
                    assert texts[-1]["close_code"] == 1012 and texts[-1]["retry_after_s"] > 0
                    await asyncio.sleep(0.2)
                    assert ws.close_code == 1012
                    return time.perf_counter() - t0

        took = run(go())
        assert took < 5 + 2  # nothing was speaking: the drain ends at once
        assert proc.wait(30) == 0
        out = proc.stdout.read()
        assert "Traceback" not in out and "draining" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()


@pytest.mark.parametrize(("env", "message"), [
    ({"AVATAR_FAULTS": "1", "AVATAR_ENV": "production"}, "refused with AVATAR_ENV=production"),
    ({"AVATAR_HOST": "0.0.0.0"}, "without API keys"),
])
def test_avatar_serve_refuses_unsafe_settings(env, message):
    proc = _serve(env)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1 and message in out and "Traceback" not in out


@pytest.mark.parametrize("path", ["/v1/sessions", "/v1/render"])
def test_a_huge_chunked_body_is_refused_without_buffering_it(bundles, path):
    """At most the route's limit is buffered (the routes that take audio have a larger one);
    the rest is drained, never kept."""
    with live_server(bundles) as server:
        settings = server.settings
        limit = settings.max_body_bytes if path == "/v1/sessions" \
            else settings.max_audio_bytes * 4 // 3 + settings.max_body_bytes
        rss0 = server.metric("process_resident_bytes")
        sent = 0

        def body():
            nonlocal sent
            chunk = b"x" * 2**20
            for _ in range(200):  # 200 MB if the server read it all
                sent += len(chunk)
                yield chunk

        try:
            r = httpx.post(f"{server.url}{path}", content=body(),
                           headers={"content-type": "application/json"}, timeout=30)
            assert r.status_code == 413 and r.json()["error"]["code"] == "payload_too_large"
        except httpx.HTTPError:
            pass  # the server answered and closed while the client was still sending
        assert server.metric("process_resident_bytes") - rss0 < limit + 10 * 2**20
        assert httpx.get(f"{server.url}/livez").status_code == 200


def test_avatar_drain_drains_and_waits(bundles):
    from avatar_runtime.cli import main

    with live_server(bundles, drain_timeout_s=0.5) as server:
        async def go():
            async with httpx.AsyncClient(base_url=server.url) as c:
                info = await new_session(c)
                async with connect(info) as ws:
                    await read_until(ws, "ready")
                    code = await asyncio.to_thread(main, ["drain", "--url", server.url])
                    texts, _ = await read_until(ws, "error")
                    return code, texts[-1]

        code, last = run(go())
        assert code == 0 and last["code"] == "server_draining"
        assert httpx.get(f"{server.url}/readyz").json()["error"]["code"] == "draining"
        assert not server.state.manager.sessions
