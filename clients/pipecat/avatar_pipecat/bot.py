"""An example bot that runs offline: SmallWebRTCTransport, espeak-ng as its TTS, a scripted reply
where an LLM would be, and the avatar server's face as its video.

    .venv/bin/avatar serve &                                  # the avatar server, port 8000
    .venv/bin/python -m avatar_pipecat.bot --port 7860        # this bot
    # a WebRTC peer posts {"sdp", "type"} JSON to http://127.0.0.1:7860/offer (pipecat's
    # SmallWebRTC signalling) and gets the answer; it then sees and hears the bot

    transport.input() -> ScriptedReply -> EspeakTTSService -> AvatarVideoService
                      -> transport.output()

The bot greets each peer when it connects; a peer's app message ``{"say": "..."}`` (the data
channel pipecat's clients use) makes it say that, as an LLM's reply would. Nothing here reaches
the network beyond the avatar server and the peer: no STUN unless ``--stun`` is given.
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
from collections.abc import AsyncGenerator, AsyncIterator
from typing import Any

from pipecat.frames.frames import Frame, TTSSpeakFrame
from pipecat.pipeline.pipeline import Pipeline
from pipecat.pipeline.worker import PipelineParams, PipelineWorker
from pipecat.processors.frame_processor import FrameDirection, FrameProcessor
from pipecat.services.settings import TTSSettings
from pipecat.services.tts_service import TTSService
from pipecat.transports.base_transport import TransportParams
from pipecat.transports.smallwebrtc.connection import SmallWebRTCConnection
from pipecat.transports.smallwebrtc.transport import SmallWebRTCTransport

from avatar_pipecat.service import AvatarVideoService

GREETING = "Hello! I am the avatar of this bot. Send me a message and I will say it."


class EspeakTTSService(TTSService):
    """espeak-ng as a pipecat TTS: the whole text synthesized at once (``--stdout`` WAV)."""

    def __init__(self, *, voice: str = "en-us", **kwargs: Any) -> None:
        super().__init__(push_start_frame=True, push_stop_frames=True,
                         settings=TTSSettings(model=None, voice=voice, language=None), **kwargs)
        self._espeak = shutil.which("espeak-ng")
        if self._espeak is None:
            raise RuntimeError("espeak-ng is not installed: apt-get install espeak-ng")

    def can_generate_metrics(self) -> bool:
        return False

    async def run_tts(self, text: str, context_id: str) -> AsyncGenerator[Frame, None]:
        proc = await asyncio.create_subprocess_exec(
            self._espeak, "--stdout", "-v", self._settings.voice or "en-us", text,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL)
        wav, _ = await proc.communicate()
        if proc.returncode != 0 or not wav:
            raise RuntimeError(f"espeak-ng failed ({proc.returncode}) on {text[:60]!r}")

        async def once() -> AsyncIterator[bytes]:
            yield wav

        async for frame in self._stream_audio_frames_from_iterator(
                once(), strip_wav_header=True, context_id=context_id):
            yield frame


class ScriptedReply(FrameProcessor):
    """Where an LLM would be: it says what it is told (``say``), as TTS text downstream."""

    async def process_frame(self, frame: Frame, direction: FrameDirection) -> None:
        await super().process_frame(frame, direction)
        await self.push_frame(frame, direction)

    async def say(self, text: str) -> None:
        await self.push_frame(TTSSpeakFrame(text))


def build_bot(connection: SmallWebRTCConnection, avatar_url: str, *,
              api_key: str | None = None, size: tuple[int, int] = (256, 256),
              style: Any = None, greeting: str | None = GREETING) -> PipelineWorker:
    """The bot's pipeline on one peer connection (module docstring)."""
    transport = SmallWebRTCTransport(
        webrtc_connection=connection,
        params=TransportParams(audio_in_enabled=False, audio_out_enabled=True,
                               video_out_enabled=True, video_out_is_live=True,
                               video_out_width=size[0], video_out_height=size[1],
                               video_out_framerate=25))
    reply = ScriptedReply()
    avatar = AvatarVideoService(url=avatar_url, api_key=api_key, style=style)
    pipeline = Pipeline([transport.input(), reply, EspeakTTSService(), avatar,
                         transport.output()])
    worker = PipelineWorker(pipeline, params=PipelineParams(audio_out_sample_rate=24000),
                            cancel_on_idle_timeout=False)

    @transport.event_handler("on_client_connected")
    async def _connected(transport: Any, client: Any) -> None:
        if greeting:
            await reply.say(greeting)

    @transport.event_handler("on_app_message")
    async def _message(transport: Any, message: Any, sender: Any = None) -> None:
        if isinstance(message, dict) and isinstance(message.get("say"), str):
            await reply.say(message["say"][:2000])

    @transport.event_handler("on_client_disconnected")
    async def _gone(transport: Any, client: Any) -> None:
        await worker.cancel()

    worker.avatar = avatar  # for tests and the curious
    return worker


async def serve(host: str, port: int, avatar_url: str, stun: list[str]) -> None:
    """``POST /offer``: a new peer and its bot; the answer back (pipecat's SmallWebRTC JSON)."""
    from aiohttp import web
    from pipecat.workers.runner import WorkerRunner

    runner = WorkerRunner(handle_sigint=False)
    tasks: set[asyncio.Task] = set()

    async def offer(request: web.Request) -> web.Response:
        body = await request.json()
        connection = SmallWebRTCConnection(ice_servers=stun or None)
        await connection.initialize(sdp=body["sdp"], type=body["type"])
        worker = build_bot(connection, avatar_url)
        task = asyncio.ensure_future(runner.add_workers(worker))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
        return web.json_response(connection.get_answer())

    app = web.Application()
    app.router.add_post("/offer", offer)
    site_runner = web.AppRunner(app)
    await site_runner.setup()
    await web.TCPSite(site_runner, host, port).start()
    print(f"bot: POST a WebRTC offer to http://{host}:{port}/offer "  # noqa: T201
          f"(the avatar: {avatar_url})", flush=True)
    await runner.run(auto_end=False)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--avatar-url", default="http://127.0.0.1:8000")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=7860)
    p.add_argument("--stun", action="append", default=[], help="a STUN server (repeatable)")
    args = p.parse_args()
    asyncio.run(serve(args.host, args.port, args.avatar_url, args.stun))


if __name__ == "__main__":
    main()
