"""The server under N concurrent sessions: TTFF, frame gaps, and how many stay real time.

    cd benchmarks && ../.venv/bin/python bench_server.py [--bundles ../avatars] [--sessions 1 2 4]

It starts the server as its own process (``python -m server``, production flags, the bundle
directory given), then for each N opens N sessions, connects N WebSocket clients and has every
session say the same sentences at the same moment, one after another (``--rounds``). Per N it
reports, over all sessions and rounds:

* TTFF p50 / p95: the POST of ``say`` to the utterance's first video frame at the client;
* frame gap p99: the time between consecutive video frames of an utterance at the client;
* late frames: the share of frames the server marked *repeated* (rendering ran late, the slot
  repeats the previous image; the clock never slips, so late shows here, not in the gaps);
* dropped: frames the server dropped for a slow client (should be 0 here);
* sessions held in real time: those whose every utterance arrived complete (expected frames
  +- 1), with p99 gap <= 2 frame intervals and at most 5 % late frames.

The baseline, measured in the same run before the server starts: one paced ``AvatarSession`` of
the runtime in this process, the same sentences, no HTTP and no WebSocket: what the server adds
to TTFF and gaps is the difference from that row. The server runs twice: as configured by
default (the calibrated tier, idle loops), then as before the capacity work (``AVATAR_TIER=full``,
``AVATAR_IDLE_LOOPS=false``; ``--no-before`` skips it); each run prints the tier and session limit
its calibration chose (``/readyz``). Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import websockets
from loadgen import free_port, start_server
from machine import machine_line

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SENTENCES = (
    "Hello, I am your assistant. How can I help you today?",
    "The weather in Lisbon is sunny, with a light breeze from the west.",
    "Your meeting with the design team starts at half past three.",
)
HEADER = 36


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def baseline(bundle: Path, rounds: int) -> dict:
    """The runtime alone: one paced session in this process."""
    from avatar_runtime.bundle.manifest import Manifest
    from avatar_runtime.session import AvatarSession, Engine, VideoFrame

    size = Manifest.load_json((bundle / "manifest.json").read_bytes()).output_size[0]
    with Engine(bundle, size=size) as engine:
        from avatar_runtime.session.capacity import calibrate

        await asyncio.to_thread(calibrate, engine)  # the tier the server picks here
        async with AvatarSession(engine, seed=0) as session:
            ttff, gaps, late, frames = [], [], 0, 0
            reader = session.frames()
            await reader.__anext__()  # the clock starts with the first frame
            for r in range(rounds):
                t0 = time.perf_counter()
                uid = await session.say(SENTENCES[r % len(SENTENCES)])
                last = None
                async for item in reader:
                    if isinstance(item, VideoFrame) and item.utterance_id == uid:
                        now = time.perf_counter()
                        if last is None:
                            ttff.append((now - t0) * 1e3)
                        else:
                            gaps.append((now - last) * 1e3)
                        last, frames, late = now, frames + 1, late + item.repeated
                    elif isinstance(item, VideoFrame) and last is not None:
                        break
            await reader.aclose()
    return {"n": "runtime", "ttff_p50": pct(ttff, 50), "ttff_p95": pct(ttff, 95),
            "gap_p99": pct(gaps, 99), "late_pct": 100 * late / max(frames, 1), "dropped": 0,
            "realtime": None}


async def one_session(client: httpx.AsyncClient, start: asyncio.Barrier, rounds: int) -> dict:
    info = (await client.post("/v1/sessions", json={})).json()
    ttff, gaps, late, complete, dropped = [], [], 0, True, 0
    frames_total = 0
    async with websockets.connect(info["stream_url"], max_size=2**22, compression=None,
                                  subprotocols=["avatar.v1", f"avatar.ticket.{info['ticket']}"]
                                  ) as ws:
        json.loads(await ws.recv())  # ready
        for r in range(rounds):
            await start.wait()
            t0 = time.perf_counter()
            said = (await client.post(f"/v1/sessions/{info['session_id']}/say",
                                      json={"text": SENTENCES[r % len(SENTENCES)]})).json()
            uid, got, last = said["utterance_id"].encode(), 0, None
            while True:
                m = await ws.recv()
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["type"] == "stats":
                        dropped = d["frames_dropped"]
                    if d["type"] == "ended" and d["utterance_id"] == said["utterance_id"]:
                        break
                    continue
                if m[5] != 1 or m[12:24] != uid:  # video of this utterance only
                    continue
                now = time.perf_counter()
                if last is None:
                    ttff.append((now - t0) * 1e3)
                else:
                    gaps.append((now - last) * 1e3)
                last, got, late = now, got + 1, late + (m[7] & 1)
            frames_total += got
            complete &= abs(got - said["frames"]) <= 1
    await client.delete(f"/v1/sessions/{info['session_id']}")
    return {"ttff": ttff, "gaps": gaps, "late": late, "frames": frames_total,
            "complete": complete, "dropped": dropped}


async def run_n(url: str, n: int, rounds: int) -> dict:
    async with httpx.AsyncClient(base_url=url, timeout=60) as client:
        start = asyncio.Barrier(n)
        results = await asyncio.gather(*(one_session(client, start, rounds) for _ in range(n)))
    ttff = [t for r in results for t in r["ttff"]]
    gaps = [g for r in results for g in r["gaps"]]
    late = sum(r["late"] for r in results)
    frames = sum(r["frames"] for r in results)
    held = sum(r["complete"] and pct(r["gaps"], 99) <= 80 and r["late"] <= 0.05 * r["frames"]
               for r in results)
    return {"n": n, "ttff_p50": pct(ttff, 50), "ttff_p95": pct(ttff, 95),
            "gap_p99": pct(gaps, 99), "late_pct": 100 * late / max(frames, 1),
            "dropped": sum(r["dropped"] for r in results), "realtime": f"{held}/{n}"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundles", type=Path, default=ROOT / "avatars")
    ap.add_argument("--sessions", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--rounds", type=int, default=3, help="sentences per session per N")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    ap.add_argument("--no-before", action="store_true",
                    help="skip the server as before the capacity work (full tier, idle live)")
    args = ap.parse_args()
    from server.avatars import bundle_dirs

    dirs = bundle_dirs(args.bundles)
    if not dirs:
        raise SystemExit(f"no bundle in {args.bundles}")
    bundle = next((d for d in dirs if d.name == "default"), dirs[0])
    print(machine_line())
    rows = [asyncio.run(baseline(bundle, args.rounds)) | {"server": "runtime alone"}]
    configs = {"now": {}}
    if not args.no_before:
        configs["before"] = {"AVATAR_TIER": "full", "AVATAR_IDLE_LOOPS": "false"}
    for name, extra in configs.items():
        port = free_port()
        proc = start_server(args.bundles, port, max(args.sessions), extra)
        try:
            cap = httpx.get(f"http://127.0.0.1:{port}/readyz").json()["capacity"][bundle.name]
            print(f"server {name}: tier {cap['tier']}, calibrated max_sessions "
                  f"{cap['max_sessions']}, realtime streams {cap['realtime_streams']}, tiers "
                  f"{cap['tiers']}")
            for n in args.sessions:
                rows.append(asyncio.run(run_n(f"http://127.0.0.1:{port}", n, args.rounds))
                            | {"server": f"{name} ({cap['tier']})"})
        finally:
            proc.terminate()
            proc.wait(60)
    print(f"\n{args.rounds} sentences per session, {bundle.name} bundle\n")
    print("| server | sessions | TTFF p50 ms | TTFF p95 ms | frame gap p99 ms | late frames "
          "| dropped | held in real time |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['server']} | {r['n']} | {r['ttff_p50']:.0f} | {r['ttff_p95']:.0f} | "
              f"{r['gap_p99']:.1f} | {r['late_pct']:.1f} % | {r['dropped']} | "
              f"{r['realtime'] or '(baseline)'} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
