"""The pipecat video service (clients/pipecat) against a real server, with pipecat's own test
utilities (``run_test``): TTS audio in, the avatar's frames and speech out; an interruption
stops it within a frame period; a style frame reaches the session; a server restart
mid-utterance is survived.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

import numpy as np
import pytest

pytest.importorskip("pipecat", reason="the pipecat service's tests need `make install` (dev)")

from avatar_pipecat import AvatarStyleFrame, AvatarVideoService  # noqa: E402
from pipecat.frames.frames import (  # noqa: E402
    Frame,
    InterruptionFrame,
    OutputImageRawFrame,
    TTSAudioRawFrame,
    TTSStartedFrame,
    TTSStoppedFrame,
)
from pipecat.pipeline.pipeline import Pipeline  # noqa: E402
from pipecat.processors.frame_processor import FrameDirection, FrameProcessor  # noqa: E402
from pipecat.tests.utils import SleepFrame, run_test  # noqa: E402

from tests.server.conftest import LiveServer, free_port, live_server, make_settings  # noqa: E402

CHUNK_S = 0.02


class Stamps(FrameProcessor):
    """Passes every frame on and notes when each arrived (``perf_counter``)."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: list[tuple[float, Frame]] = []

    async def process_frame(self, frame: Frame, direction: FrameDirection) -> None:
        await super().process_frame(frame, direction)
        self.seen.append((time.perf_counter(), frame))
        await self.push_frame(frame, direction)


def tts_frames(speech, seconds: float | None = None) -> list[Frame]:
    """A TTS turn as pipecat services push it: started, 20 ms chunks paced in real time (a
    ``SleepFrame`` between), stopped (``seconds``: only the first part, no stop)."""
    pcm, rate = speech.pcm, speech.sample_rate_hz
    step = int(rate * CHUNK_S)
    n = len(pcm) if seconds is None else int(seconds * rate)
    frames: list[Frame] = [TTSStartedFrame()]
    for i in range(0, n, step):
        frames += [TTSAudioRawFrame(pcm[i:i + step].tobytes(), rate, 1), SleepFrame(CHUNK_S)]
    return frames + ([TTSStoppedFrame()] if seconds is None else [])


def _is_speech(frame: Frame) -> bool:
    return isinstance(frame, TTSAudioRawFrame) and \
        np.abs(np.frombuffer(frame.audio, np.int16)).max(initial=0) > 500


def _speech_audio(frames: list[Frame]) -> list[TTSAudioRawFrame]:
    return [f for f in frames if _is_speech(f)]


@pytest.fixture(scope="module")
def server(bundles):
    with live_server(bundles, max_sessions=2, sessions_per_minute_per_key=10_000) as s:
        yield s


def test_tts_audio_becomes_the_avatars_frames_and_speech(server, speech):
    service = AvatarVideoService(url=server.url)
    down, _ = asyncio.run(run_test(service, frames_to_send=[SleepFrame(1.0), *tts_frames(speech),
                                                            SleepFrame(2.0)]))
    images = [f for f in down if isinstance(f, OutputImageRawFrame)]
    assert len(images) > 25 * (speech.duration_s + 2)  # speech and idle, 25 fps
    assert images[0].format == "RGB" and len(images[0].image) == 3 * np.prod(images[0].size)
    heard = _speech_audio(down)
    rate = heard[0].sample_rate
    assert all(f.sample_rate == rate and f.num_channels == 1 for f in heard)
    spoken = sum(f.num_frames for f in heard) / rate
    assert 0.5 * speech.duration_s < spoken <= speech.duration_s + 0.5  # the avatar's audio back
    assert not [f for f in down if isinstance(f, TTSAudioRawFrame) and f.sample_rate ==
                speech.sample_rate_hz != rate]  # the TTS audio itself is not forwarded
    assert any(isinstance(f, TTSStoppedFrame) for f in down)
    assert server.logs.tracebacks() == []


def test_an_interruption_stops_the_avatar_within_a_frame_period(server, speech):
    service, stamps = AvatarVideoService(url=server.url), Stamps()
    frames = [SleepFrame(1.0), *tts_frames(speech, seconds=1.6), SleepFrame(0.6),
              InterruptionFrame(), SleepFrame(1.5)]
    asyncio.run(run_test(Pipeline([service, stamps]), frames_to_send=frames))
    cut = next(t for t, f in stamps.seen if isinstance(f, InterruptionFrame))
    before = [t for t, f in stamps.seen if t < cut and _is_speech(f)]
    after = [t for t, f in stamps.seen if t > cut and _is_speech(f)]
    assert len(before) > 10, "the avatar never spoke"
    assert not after or max(after) - cut <= 0.04  # one frame period at 25 fps


def test_a_style_frame_reaches_the_session(server):
    service = AvatarVideoService(url=server.url, style="neutral")
    styles: list[np.ndarray] = []

    class Look(FrameProcessor):
        """Notes the session's style vector at each marker frame."""

        async def process_frame(self, frame: Frame, direction: FrameDirection) -> None:
            await super().process_frame(frame, direction)
            if isinstance(frame, TTSStoppedFrame):
                (session,) = server.state.manager.sessions.values()
                styles.append(session.runtime.track.style.copy())
            await self.push_frame(frame, direction)

    frames = [SleepFrame(1.0), TTSStoppedFrame(), SleepFrame(0.3), AvatarStyleFrame("happy"),
              SleepFrame(0.5),
              TTSStoppedFrame()]
    asyncio.run(run_test(Pipeline([service, Look()]), frames_to_send=frames))
    assert len(styles) == 2 and not np.allclose(styles[0], styles[1])  # neutral, then happy


def test_the_service_survives_a_server_restart_mid_utterance(bundles, speech):
    port = free_port()
    first = LiveServer(make_settings(bundles, port=port, drain_timeout_s=0))
    first.__enter__()
    servers = [first]
    service, stamps = AvatarVideoService(url=first.url, max_retry_delay_s=0.5), Stamps()

    class Restart(FrameProcessor):
        """Restarts the server when it sees the marker frame (mid-utterance)."""

        async def process_frame(self, frame: Frame, direction: FrameDirection) -> None:
            await super().process_frame(frame, direction)
            if isinstance(frame, AvatarStyleFrame) and frame.style == "restart":
                first.server.handle_exit(15, None)  # SIGTERM: drain (0 s), 1012, exit
                await asyncio.to_thread(first._thread.join, 30)
                servers.append(await asyncio.to_thread(
                    LiveServer(make_settings(bundles, port=port)).__enter__))
                self.restarted = time.perf_counter()
                return
            await self.push_frame(frame, direction)

    restart = Restart()
    half = tts_frames(speech, seconds=1.0)
    frames = [SleepFrame(1.0), *half, AvatarStyleFrame("restart"), *tts_frames(speech)[1:50],
              SleepFrame(3.0), *tts_frames(speech), SleepFrame(1.5)]
    try:
        asyncio.run(run_test(Pipeline([restart, service, stamps]), frames_to_send=frames))
    finally:
        for s in servers:
            s.__exit__()
    assert service.reconnects >= 1
    spoke_after = [t for t, f in stamps.seen if t > restart.restarted and _is_speech(f)]
    images_after = [t for t, f in stamps.seen if t > restart.restarted
                    and isinstance(f, OutputImageRawFrame)]
    assert len(images_after) > 50 and len(spoke_after) > 25  # the pipeline went on


def test_the_example_bot_plays_to_an_aiortc_peer_over_loopback(server):
    """The offline bot (SmallWebRTCTransport, espeak-ng, a scripted reply) answers a real
    aiortc peer: it greets it with the avatar's face and voice, says what an app message asks,
    and ends when the peer leaves."""
    from aiortc import RTCConfiguration, RTCPeerConnection, RTCSessionDescription
    from aiortc.mediastreams import MediaStreamError
    from avatar_pipecat.bot import build_bot
    from pipecat.transports.smallwebrtc.connection import SmallWebRTCConnection
    from pipecat.workers.runner import WorkerRunner

    async def go() -> dict:
        pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        pc.addTransceiver("audio", direction="recvonly")  # SmallWebRTC's order: audio, video
        pc.addTransceiver("video", direction="recvonly")
        channel = pc.createDataChannel("chat")
        opened = asyncio.Event()
        channel.on("open", opened.set)
        got: dict[str, list] = {"video": [], "audio": []}

        async def read(track) -> None:  # noqa: ANN001
            with contextlib.suppress(MediaStreamError):
                while True:
                    frame = await track.recv()
                    got[track.kind].append((time.perf_counter(), frame.to_ndarray()))

        readers = []
        pc.on("track", lambda track: readers.append(asyncio.ensure_future(read(track))))
        await pc.setLocalDescription(await pc.createOffer())
        connection = SmallWebRTCConnection()
        await connection.initialize(sdp=pc.localDescription.sdp, type="offer")
        answer = connection.get_answer()
        await pc.setRemoteDescription(RTCSessionDescription(answer["sdp"], answer["type"]))
        worker = build_bot(connection, server.url, size=(128, 128))
        runner = WorkerRunner(handle_sigint=False)
        await runner.add_workers(worker)
        running = asyncio.ensure_future(runner.run())

        async def spoken(after: float, timeout_s: float = 30) -> float:
            async with asyncio.timeout(timeout_s):
                while True:
                    loud = [t for t, a in got["audio"] if t > after and np.abs(a).max() > 500]
                    if len(loud) > 25:
                        return loud[0]
                    await asyncio.sleep(0.1)

        t0 = time.perf_counter()
        first = await spoken(t0)  # the greeting
        async with asyncio.timeout(10):
            await opened.wait()
        t1 = time.perf_counter()
        channel.send(json.dumps({"type": "message", "say": "Goodbye for now."}))
        second = await spoken(t1 + 0.1)
        video = list(got["video"])
        await pc.close()
        async with asyncio.timeout(30):
            await running  # the peer left: the bot ends
        for r in readers:
            r.cancel()
        return {"first": first - t0, "second": second - t1, "video": video}

    async def bounded() -> dict:
        async with asyncio.timeout(120):
            return await go()

    result = asyncio.run(bounded())
    assert len(result["video"]) > 25  # a second or more of the avatar, at 25 fps
    shape = result["video"][-1][1].shape
    assert shape[:2] == (128, 128) or shape[0] == 128 * 3 // 2  # yuv420p planes or RGB
    assert result["first"] < 20 and result["second"] < 10
    assert server.logs.tracebacks() == []
