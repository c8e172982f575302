"""WHEP against a real uvicorn and an aiortc peer on loopback (docs/protocol.md §6).

The refusals (malformed SDP, no acceptable codec, not SDP, a wrong ticket) in the one error
shape, each leaving the ticket usable; a peer that plays: frames with the right matte, Opus
speech, and the control messages over its data channel; DELETE on the Location; a peer that
vanishes without a word (killed) and one that never connects, both freed within their bounds.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import sys
import time

import httpx
import numpy as np
import pytest
from aiortc import RTCConfiguration, RTCPeerConnection

from clients.python.avatar_client.whep import WhepViewer
from server.protocol import unpack
from tests.server.conftest import connect, live_server, new_session, run, wait_free

CONSENT_S = 0.3
"""The test server's consent interval: a vanished peer is gone within 6 x (1.2 x 0.3 + 0.5)."""
SDP = {"Content-Type": "application/sdp"}


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=2, sessions_per_minute_per_key=10_000,
                     webrtc_consent_interval_s=CONSENT_S, webrtc_connect_timeout_s=2.0) as s:
        yield s
        time.sleep(1)
        assert s.metric("active_sessions") == 0 and not s.state.manager.sessions
        assert s.logs.tracebacks() == []


async def offer_sdp(**edits: str) -> str:
    """A viewer's offer (recvonly video and audio, a data channel), with text replaced."""
    pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
    pc.addTransceiver("video", direction="recvonly")
    pc.addTransceiver("audio", direction="recvonly")
    pc.createDataChannel("control")
    await pc.setLocalDescription(await pc.createOffer())
    sdp = pc.localDescription.sdp
    await pc.close()
    for old, new in edits.items():
        sdp = sdp.replace(old, new)
    return sdp


def _error(r: httpx.Response, status: int, code: str) -> None:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and body["error"]["code"] == code and body["error"]["message"]


def test_refusals_come_in_the_error_shape_and_keep_the_ticket(server) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            url, bearer = info["whep_url"], {"Authorization": f"Bearer {info['ticket']}"}
            good = await offer_sdp()
            _error(await c.post(url, content="hello", headers=SDP | bearer), 400, "invalid_sdp")
            _error(await c.post(url, content=good.replace("a=fingerprint", "a=x-fingerprint"),
                                headers=SDP | bearer), 400, "invalid_sdp")
            _error(await c.post(url, content=good, headers={"Content-Type": "text/plain"}
                                | bearer), 415, "unsupported_media_type")
            no_video = await offer_sdp(**{"VP8/90000": "VP9/90000", "H264/90000": "AV1/90000"})
            r = await c.post(url, content=no_video, headers=SDP | bearer)
            _error(r, 422, "no_acceptable_codec")
            assert "VP9" in r.json()["error"]["message"]
            no_opus = await offer_sdp(**{"opus/48000": "G722/48000"})
            _error(await c.post(url, content=no_opus, headers=SDP | bearer), 422,
                   "no_acceptable_codec")
            _error(await c.post(url, content=good, headers=SDP | {"Authorization": "Bearer x"}),
                   401, "unauthorized")
            assert server.state.manager.get(info["session_id"]).connection is None
            async with WhepViewer(url, info["ticket"]) as viewer:  # the ticket still works
                assert (await viewer.frames.get()).rgba.shape[-1] == 4
                _error(await c.post(url, content=good, headers=SDP | bearer), 401,
                       "unauthorized")  # used
            await wait_free(server)

    run(go())


async def _ws_frame(c: httpx.AsyncClient) -> np.ndarray:
    """The first RGBA frame of a WebSocket session: the matte's reference."""
    info = await new_session(c)
    async with connect(info) as ws:
        while True:
            message = await ws.recv()
            if isinstance(message, bytes):
                header, payload = unpack(message)
                if header["kind"] == 1:
                    return np.frombuffer(payload, np.uint8).reshape(header["height"],
                                                                     header["width"], 4)


def test_a_peer_plays_frames_speech_and_control(server) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            reference = await _ws_frame(c)
            await wait_free(server)
            info = await new_session(c)
            async with WhepViewer(info["whep_url"], info["ticket"]) as viewer:
                ready = await viewer.messages.get()
                assert ready["type"] == "ready" and ready["transport"] == "webrtc"
                assert ready["audio_format"] == "opus" and ready["video_format"].startswith("rtp")
                frame = await viewer.frames.get()
                assert frame.rgba.shape == reference.shape
                mine, theirs = frame.rgba[..., 3] > 127, reference[..., 3] > 127
                assert (mine & theirs).sum() / (mine | theirs).sum() > 0.9  # the matte survives
                error = np.abs(frame.rgba[..., 3].astype(int) - reference[..., 3]).mean()
                assert error < 2 and 0.05 < mine.mean() < 0.95  # 0.19 of 255 when written
                await viewer.send({"type": "say", "text": "Hello there, how are you?",
                                   "request_id": "r1"})
                kinds = await _messages_until(viewer, "ended")
                assert {"queued", "started", "ended"} <= set(kinds)
                heard = _drain(viewer.audio)
                assert max(int(np.abs(a.pcm).max()) for a in heard) > 1000, "no speech heard"
                times = np.array([a.time_s for a in heard])  # one 20 ms packet each, in order
                assert np.allclose(np.diff(times), 0.02, atol=1e-3)
                assert sum(len(a.pcm) for a in heard) == round((times[-1] - times[0]) * 48_000) \
                    + len(heard[-1].pcm)
                await viewer.send({"type": "ping", "request_id": "p"})
                assert "pong" in await _messages_until(viewer, "pong")
                await viewer.send({"type": "nonsense"})
                assert "error" in await _messages_until(viewer, "error")
            await wait_free(server)

    run(go())


async def _messages_until(viewer: WhepViewer, kind: str, timeout_s: float = 30) -> list[str]:
    kinds: list[str] = []
    async with asyncio.timeout(timeout_s):
        while not kinds or kinds[-1] != kind:
            kinds.append((await viewer.messages.get())["type"])
    return kinds


def _drain(queue: asyncio.Queue) -> list:
    items = []
    while not queue.empty():
        items.append(queue.get_nowait())
    return items


async def playing_viewer(c: httpx.AsyncClient) -> tuple[dict, WhepViewer]:
    """A new session and a viewer that has its first frame."""
    info = await new_session(c)
    viewer = WhepViewer(info["whep_url"], info["ticket"])
    await viewer.start()
    await viewer.frames.get()
    return info, viewer


def test_a_peer_that_closes_without_delete_is_freed_at_once(server) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info, viewer = await playing_viewer(c)
            await viewer.close(delete=False)  # DTLS close_notify, no DELETE
            await wait_free(server, timeout_s=2)

    before = server.metric("sessions_total", outcome="disconnected")
    run(go())
    assert server.metric("sessions_total", outcome="disconnected") == before + 1


def test_delete_on_the_location_ends_the_session(server) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info, viewer = await playing_viewer(c)
            assert (await c.delete(viewer.resource + "x")).status_code == 404
            _error(await c.patch(viewer.resource, content="a=candidate:1", headers={
                "Content-Type": "application/trickle-ice-sdpfrag"}), 405, "method_not_allowed")
            assert (await c.delete(viewer.resource)).status_code == 204
            await wait_free(server)
            assert (await c.get(f"/v1/sessions/{info['session_id']}")).status_code == 404
            await viewer.close(delete=False)

    run(go())


PEER = """
import asyncio, sys
from clients.python.avatar_client.whep import WhepViewer
async def main():
    viewer = WhepViewer(sys.argv[1], sys.argv[2])
    await viewer.start()
    await viewer.frames.get()
    print("playing", flush=True)
    await asyncio.sleep(600)
asyncio.run(main())
"""


def test_a_peer_that_vanishes_is_freed_within_the_consent_bound(server) -> None:
    async def go() -> float:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            peer = await asyncio.create_subprocess_exec(
                sys.executable, "-c", PEER, info["whep_url"], info["ticket"],
                stdout=asyncio.subprocess.PIPE, cwd=os.getcwd())
            try:
                line = await asyncio.wait_for(peer.stdout.readline(), 60)
                assert line.strip() == b"playing"
                assert server.state.manager.sessions
                peer.send_signal(signal.SIGKILL)  # no DTLS close, no BYE: it just stops
                return await wait_free(server, timeout_s=6 * (1.2 * CONSENT_S + 0.5) + 3)
            finally:
                with contextlib.suppress(ProcessLookupError):
                    peer.kill()
                await peer.wait()

    run(go())
    assert server.metric("sessions_total", outcome="disconnected") >= 1


def test_an_answered_peer_that_never_connects_is_freed(server) -> None:
    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            info = await new_session(c)
            r = await c.post(info["whep_url"], content=await offer_sdp(),
                             headers=SDP | {"Authorization": f"Bearer {info['ticket']}"})
            assert r.status_code == 201 and r.text.startswith("v=0")
            assert r.headers["content-type"].startswith("application/sdp")
            await wait_free(server, timeout_s=5)  # webrtc_connect_timeout_s is 2

    run(go())
    assert server.metric("sessions_total", outcome="connect_timeout") >= 1


def test_a_drain_refuses_new_offers_and_closes_a_peer_with_its_reason(bundles):
    with live_server(bundles, max_sessions=2, drain_timeout_s=0) as s:
        async def go() -> list[dict]:
            async with httpx.AsyncClient(base_url=s.url, timeout=30) as c:
                info, late = await new_session(c), await new_session(c)
                viewer = WhepViewer(info["whep_url"], info["ticket"])
                await viewer.start()
                await viewer.frames.get()
                s.server.handle_exit(15, None)  # SIGTERM: drain, then every stream ends 1012
                messages: list[dict] = []
                async with asyncio.timeout(15):
                    while not messages or messages[-1]["type"] != "error":
                        messages.append(await viewer.messages.get())
                with contextlib.suppress(httpx.HTTPError):  # refused, or already gone
                    r = await c.post(late["whep_url"], content=await offer_sdp(),
                                     headers=SDP | {"Authorization": f"Bearer {late['ticket']}"})
                    assert r.status_code in (401, 404, 503), r.text
                await viewer.close(delete=False)
                return messages

        messages = run(go())
        assert messages[-1]["code"] == "server_draining" and messages[-1]["retry_after_s"]
        s._thread.join(30)
        assert not s._thread.is_alive()
        assert s.logs.tracebacks() == []
