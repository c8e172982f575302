"""``avatar-client``: talk to an avatar server from a terminal.

    avatar-client avatars                                   # the avatars and their presets
    avatar-client say "Hello there" --style happy --out hello.webm   # or --frames dir/
    avatar-client say --audio answer.mp3 --out answer.webm  # your own voice drives the face
    avatar-client stream "Hello" "How are you?"             # live fps, TTFF and drops

The server is ``--url`` (default ``$AVATAR_URL`` or http://127.0.0.1:8000) with ``--key``
(default ``$AVATAR_API_KEY``). When the server restarts mid-stream (close 1012), ``say`` and
``stream`` reconnect with backoff and go on.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from pathlib import Path

import httpx

from clients.python.avatar_client.client import (
    AvatarClient,
    ClientError,
    Session,
    StreamClosed,
    style,
)
from clients.python.avatar_client.recorder import Recorder
from clients.python.avatar_client.wire import Packet


def style_arg(value: str) -> str | list[float]:
    """``happy`` (a preset) or ``x,y`` (a point of the style map)."""
    parts = value.split(",")
    if len(parts) == 2:
        try:
            return [float(parts[0]), float(parts[1])]
        except ValueError:
            pass
    return value


def _options(args: argparse.Namespace) -> dict:
    chosen = None if args.style is None else style(args.style, args.intensity)
    if args.style is None and args.intensity is not None:
        raise ClientError(0, "usage", "--intensity scales a --style: give one")
    return {"avatar": args.avatar, "style": chosen, "tts": args.tts}


async def _avatars(client: AvatarClient, args: argparse.Namespace) -> int:
    listing = await client.avatars()
    for a in listing["avatars"]:
        mark = " (default)" if a["id"] == listing["default"] else ""
        print(f"{a['id']}{mark}: {a['width']}x{a['height']} at {a['fps']} fps")
        for s in a["styles"]:
            point = "" if s["point"] is None else f" at ({s['point'][0]:.3f}, {s['point'][1]:.3f})"
            default = " *" if s["name"] == a["default_style"] else ""
            print(f"    {s['name']}{default}{point}")
    return 0


async def _say(client: AvatarClient, args: argparse.Namespace) -> int:
    target = args.out or args.frames
    if (args.text is None) == (args.audio is None):
        raise ClientError(0, "usage", "say takes the text or --audio FILE (one of them)")
    audio = None
    if args.audio is not None:
        try:
            audio = args.audio.read_bytes()
        except OSError as err:
            raise ClientError(0, "usage", f"cannot read {args.audio}: {err}") from None
    session = await client.session(**_options(args))
    stats: dict = {}
    try:
        while True:
            recorder = Recorder(target, session.ready["fps"], audio=args.tts or audio is not None)
            try:
                if audio is not None:
                    said = await session.say_audio(audio, transcript=args.transcript,
                                                   style=session.options.get("style"))
                else:
                    said = await session.say(args.text)
                uid = said["utterance_id"]
                async for item in session.utterance(uid):
                    if isinstance(item, Packet) and item.utterance_id == uid:
                        recorder.add(item)
                    elif isinstance(item, dict) and item.get("type") == "stats":
                        stats = item
                recorder.close()
                break
            except StreamClosed as exc:
                if not exc.restart:
                    raise
                print("the server is restarting; reconnecting", file=sys.stderr)
                await session.reconnect()
    finally:
        await session.close()
    print(f"wrote {target}: {_account(recorder, said['frames'], session.ready['fps'], stats)}")
    return 0


def _account(recorder: Recorder, expected: int, fps: int, stats: dict) -> str:
    """Where every slot of the utterance went: fresh, repeated (rendering ran late), missing
    (dropped: by the server's pipeline or for this connection, as its last ``stats`` said)."""
    slots = recorder.frames + recorder.missing
    line = (f"{slots} of {expected} slots ({slots / fps:.2f} s): "
            f"{recorder.frames - recorder.repeated} fresh, {recorder.repeated} repeated "
            f"(rendering ran late), {recorder.missing} missing")
    where = stats.get("dropped")
    if recorder.missing and where:
        line += (f" (session so far: {where.get('server', 0)} dropped by the server, "
                 f"{where.get('connection', 0)} for this connection)")
    return line


class Meter:
    """Frames per second over the last second, TTFF per utterance, drops from the server."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.dropped = 0
        self.said_at: dict[str, float] = {}
        self.ttff_ms: dict[str, float] = {}
        self.last_print = time.perf_counter()

    def packet(self, p: Packet) -> None:
        if not p.is_video:
            return
        now = time.perf_counter()
        self.times = [t for t in self.times if now - t < 1.0] + [now]
        uid = p.utterance_id
        if uid in self.said_at and uid not in self.ttff_ms:
            self.ttff_ms[uid] = (now - self.said_at[uid]) * 1e3

    def line(self, uid: str | None) -> str | None:
        now = time.perf_counter()
        if now - self.last_print < 1.0:
            return None
        self.last_print = now
        ttff = self.ttff_ms.get(uid or "")
        return (f"fps {len(self.times):5.1f} | dropped {self.dropped:4d} | "
                f"ttff {'-' if ttff is None else f'{ttff:.0f} ms'} | utterance {uid or 'idle'}")


async def _stream(client: AvatarClient, args: argparse.Namespace) -> int:
    texts, meter = list(args.texts) or [None], Meter()
    session = await client.session(**_options(args))
    deadline = time.perf_counter() + args.seconds
    try:
        while texts:
            try:
                await _play(session, texts[0], meter, deadline)
                texts.pop(0)
            except StreamClosed as exc:
                if not exc.restart:
                    raise
                print("the server is restarting; reconnecting", file=sys.stderr)
                await session.reconnect()
                print(f"reconnected: session {session.id[:8]}", file=sys.stderr)
    finally:
        await session.close()
    ttffs = list(meter.ttff_ms.values())
    if ttffs:
        print(f"{len(ttffs)} utterances, TTFF mean {sum(ttffs) / len(ttffs):.0f} ms, "
              f"{meter.dropped} frames dropped by the server")
    return 0


async def _play(session: Session, text: str | None, meter: Meter, deadline: float) -> None:
    """Say ``text`` (None: only watch until the deadline) and print a line each second."""
    uid = None
    if text is not None:
        meter.said_at[(said := await session.say(text))["utterance_id"]] = time.perf_counter()
        uid = said["utterance_id"]
    async for item in session.messages():
        if isinstance(item, Packet):
            meter.packet(item)
        elif item.get("type") == "stats":
            meter.dropped = item["frames_dropped"]
        elif item.get("type") in ("ended", "interrupted") and item.get("utterance_id") == uid:
            return
        if (line := meter.line(uid)) is not None:
            print(line, flush=True)
        if uid is None and time.perf_counter() > deadline:
            return


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="avatar-client", description=__doc__.splitlines()[0])
    p.add_argument("--url", default=os.environ.get("AVATAR_URL", "http://127.0.0.1:8000"))
    p.add_argument("--key", default=os.environ.get("AVATAR_API_KEY"), help="API key")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("avatars", help="list the avatars and their style presets")
    for name, helptext in (("say", "say one thing and record it"),
                           ("stream", "say things and print live fps, TTFF and drops")):
        c = sub.add_parser(name, help=helptext)
        if name == "say":
            c.add_argument("text", nargs="?", help="what to say (or --audio)")
            c.add_argument("--audio", type=Path, help="a recording to speak with instead")
            c.add_argument("--transcript", help="what --audio says, if known")
            out = c.add_mutually_exclusive_group(required=True)
            out.add_argument("--out", type=Path, help="a .webm file (VP8 with alpha)")
            out.add_argument("--frames", type=Path, help="a directory for PNG frames")
        else:
            c.add_argument("texts", nargs="*", help="utterances, one after another")
            c.add_argument("--seconds", type=float, default=5.0,
                           help="with no text: how long to watch the idle stream")
        c.add_argument("--style", type=style_arg, help="a preset name, or x,y on the style map")
        c.add_argument("--intensity", type=float,
                       help="how much of --style: 0 neutral, 1 the style (default), up to 1.5")
        c.add_argument("--tts", action=argparse.BooleanOptionalAction, default=True,
                       help="speak text with the server's TTS (default: on)")
        c.add_argument("--avatar", help="avatar id (default: the server's default)")
    return p


COMMANDS = {"avatars": _avatars, "say": _say, "stream": _stream}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "out", None) is not None and args.out.suffix != ".webm":
        print("error: --out takes a .webm file (or use --frames DIR)", file=sys.stderr)
        return 2

    async def run() -> int:
        async with AvatarClient(args.url, args.key) as client:
            return await COMMANDS[args.command](client, args)

    try:
        return asyncio.run(run())
    except (ClientError, StreamClosed) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (OSError, httpx.HTTPError) as exc:
        print(f"error: cannot reach {args.url}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
