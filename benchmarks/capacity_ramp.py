"""The capacity ramp (L-03 of RELIABILITY.md): add one continuously speaking stream every
``--step`` seconds and find the knee, the most streams the server holds in real time; then check
that its admission limit sits below it.

    .venv/bin/python benchmarks/capacity_ramp.py [--bundles avatars] [--max 6] [--step 15]

The server (``python -m server``, production flags) admits ``--max`` sessions for the ramp.
Each window, from 3 s after a stream joined to the next join, holds N streams; a window is held
when its slots are at least ``HELD`` fresh (not repeated because rendering ran late: the server
keeps every slot on its clock, so overload shows as repeats, not as gaps), its frame gap p99 is
at most two frame intervals and no session failed. The knee is the largest N of a held window
below the first window that is not. The server's own calibration (``/readyz``) is printed
beside it: ``realtime_streams`` (speaking streams it expects to hold) must not exceed the knee,
and its session limit ``max_sessions`` times the duty it assumes must not either.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from loadgen import ROOT, Fleet, free_port, start_server  # noqa: E402

HELD = 0.99
SETTLE_S = 3.0


def ramp(bundles: Path, *, most: int, step_s: float) -> dict:
    """Run the ramp; returns the windows, the knee and the server's calibration."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(bundles, port)  # as deployed: its own calibrated session limit
    try:
        ready = httpx.get(f"{url}/readyz").json()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    proc = start_server(bundles, port, max_sessions=most)  # the ramp goes past it
    try:
        fleet = Fleet(url, most, seconds=most * step_s + 2, duty=1.0, disconnect_p=0.0,
                      interrupt_p=0.0, join_every_s=step_s, trace=True)
        t0 = asyncio.run(_run(fleet))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    windows = []
    for n in range(1, most + 1):
        a, b = t0 + (n - 1) * step_s + SETTLE_S, t0 + n * step_s
        slots = [f for r in fleet.records for t, f in r.slots if a <= t < b]
        gaps = [g for r in fleet.records for t, g in zip(r.gap_at_s, r.gaps_ms, strict=True)
                if a <= t < b]
        failed = sum(bool(r.failures) for r in fleet.records if r.started_s < b)
        fresh = float(np.mean(slots)) if slots else 0.0
        p99 = float(np.percentile(gaps, 99)) if gaps else float("inf")
        windows.append({"streams": n, "fresh": round(fresh, 4), "gap_ms_p99": round(p99, 1),
                        "failed": failed, "held": fresh >= HELD and p99 <= 80 and not failed})
    knee = 0
    for w in windows:
        if not w["held"]:
            break
        knee = w["streams"]
    return {"windows": windows, "knee": knee, "max_sessions": ready.get("max_sessions"),
            "capacity": ready.get("capacity", {})}


async def _run(fleet: Fleet) -> float:
    t0 = time.monotonic()
    await fleet.run()
    return t0


def main() -> int:
    from avatar_runtime.session.capacity import cpu_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundles", type=Path, default=ROOT / "avatars")
    ap.add_argument("--max", type=int, default=6, help="streams at the end of the ramp")
    ap.add_argument("--step", type=float, default=15.0, help="seconds between joins")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores", flush=True)
    r = ramp(args.bundles, most=args.max, step_s=args.step)
    print("| streams | fresh slots | frame gap p99 ms | failed | held |")
    print("|---|---|---|---|---|")
    for w in r["windows"]:
        print(f"| {w['streams']} | {w['fresh']:.1%} | {w['gap_ms_p99']} | {w['failed']} | "
              f"{'yes' if w['held'] else 'no'} |")
    print(f"knee: {r['knee']} streams held in real time")
    for avatar, cap in r["capacity"].items():
        duty = cap.get("duty", 0.3)
        print(f"{avatar}: calibrated realtime_streams {cap.get('realtime_streams')}, "
              f"max_sessions {cap.get('max_sessions')} at {duty:.0%} duty = "
              f"{cap.get('max_sessions', 0) * duty:.1f} speaking; below the knee: "
              f"{cap.get('realtime_streams', 0) <= r['knee']} and "
              f"{cap.get('max_sessions', 0) * duty <= r['knee']}")
    if args.json is not None:
        args.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
