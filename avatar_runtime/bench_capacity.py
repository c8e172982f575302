"""``avatar bench``'s capacity figures: what one engine holds in real time, speaking and mostly
listening, beside today's path measured in the same run.

* ``realtime_streams``: the most paced sessions, all speaking all the time (100 % duty), whose
  speaking frames are at least ``HELD`` fresh (not repeated because rendering ran late), after
  each session's first second; N = 1, 2, ... until one fails;
* ``sessions_at_30pct``: the most paced sessions held at 30 % duty: each says a sentence of
  about ``DUTY_SPEECH_S`` seconds, then listens for the rest of its ``DUTY_CYCLE_S`` cycle, the
  sessions' cycles staggered evenly; held means ``HELD`` fresh speaking frames; N = 2, 3, ...;
* ``cpu_ms_per_frame``: process CPU time per shown frame of one paced session speaking
  (``speaking``) and listening on its rendered idle loop (``idle``);
* ``ttff_ms_p50`` / ``ttff_ms_p95`` of the utterances of the 30 % duty run at its largest held N;
* ``tier`` and ``capacity``: the calibration's choice and its measured costs.

The *baseline* is today's path as it was before the capacity work: the ``full`` tier, idle
rendered live per session (``IdleLoops.enabled = False``). Benchmarks time; tests never do.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from avatar_runtime.session import AvatarSession, Engine, Event, VideoFrame

HELD = 0.99
"""Fresh share of speaking frames at which a load counts as held in real time."""
SETTLE_FRAMES = 25
DUTY = 0.3
DUTY_CYCLE_S = 10.0
DUTY_SPEECH_S = DUTY * DUTY_CYCLE_S
SPEECH = ("Hello, I am your assistant. How can I help you today? The weather in Lisbon is "
          "sunny, with a light breeze from the west, and your meeting starts at half past three.")
DUTY_TEXT = "Sure. Your meeting with the design team starts at half past three."


async def _speak(engine: Engine, seconds: float, seed: int) -> tuple[int, int]:
    """(repeated, shown) speaking frames of one paced session talking for ``seconds``."""
    repeated = shown = n = 0
    async with AvatarSession(engine, realtime=True, seed=seed) as s:
        for _ in range(1 + int(seconds // 6)):  # queued back to back: no idle between
            await s.say(SPEECH)
        frames = s.frames()
        end = time.perf_counter() + seconds
        async for item in frames:
            if isinstance(item, VideoFrame) and item.utterance_id is not None:
                n += 1
                if n > SETTLE_FRAMES:
                    repeated, shown = repeated + item.repeated, shown + 1
            if time.perf_counter() >= end:
                break
        await frames.aclose()
    return repeated, shown


async def _duty(engine: Engine, sessions: int, cycles: float, seed: int
                ) -> tuple[int, int, list[float]]:
    """(repeated, shown) speaking frames and the TTFFs of ``sessions`` at ``DUTY``."""
    async def one(k: int) -> tuple[int, int, list[float]]:
        repeated = shown = 0
        async with AvatarSession(engine, realtime=True, seed=seed + k) as s:
            frames = s.frames()
            end = time.perf_counter() + cycles * DUTY_CYCLE_S
            wait_until = time.perf_counter() + k * DUTY_CYCLE_S / sessions
            async for _ in frames:  # listen until this session's turn
                if time.perf_counter() >= wait_until:
                    break
            while time.perf_counter() < end:
                t0 = time.perf_counter()
                uid = await s.say(DUTY_TEXT)
                n = 0
                async for item in frames:
                    if isinstance(item, Event) and item.utterance_id == uid \
                            and item.kind != "started":
                        break
                    if isinstance(item, VideoFrame) and item.utterance_id == uid:
                        n += 1
                        if n > 2:  # the first frames start from idle
                            repeated, shown = repeated + item.repeated, shown + 1
                listen_until = t0 + DUTY_CYCLE_S
                async for _ in frames:
                    if time.perf_counter() >= listen_until:
                        break
            await frames.aclose()
            return repeated, shown, list(s.ttff_ms)

    results = await asyncio.gather(*(one(k) for k in range(sessions)))
    return (sum(r[0] for r in results), sum(r[1] for r in results),
            [t for r in results for t in r[2]])


async def _cpu_per_frame(engine: Engine, seconds: float, *, speaking: bool) -> float:
    async with AvatarSession(engine, realtime=True, seed=11) as s:
        if speaking:
            await s.say(SPEECH)
        frames, shown, c0 = s.frames(), 0, None
        end = None
        async for item in frames:
            if not isinstance(item, VideoFrame):
                continue
            if c0 is None and item.pts >= SETTLE_FRAMES:
                c0, shown, end = time.process_time(), 0, time.perf_counter() + seconds
            elif c0 is not None:
                shown += 1
                if time.perf_counter() >= end:
                    break
        await frames.aclose()
        return (time.process_time() - c0) * 1e3 / max(shown, 1)


def measure_capacity(engine: Engine, *, seconds: float = 6.0, max_streams: int = 6,
                     max_sessions: int = 16, cycles: float = 1.2,
                     cpu_s: float = 4.0) -> dict[str, Any]:
    """The module docstring's figures for ``engine`` as it is configured now."""
    z = engine.z_style(None)
    if engine.idle.enabled:
        engine.idle.wait(z, timeout=300)
    streams, fresh = 0, {}
    for n in range(1, max_streams + 1):
        runs = asyncio.run(_gather_speak(engine, n, seconds))
        share = 1 - sum(r for r, _ in runs) / max(1, sum(s for _, s in runs))
        fresh[n] = round(share, 4)
        if share < HELD:
            break
        streams = n
    held, duty_fresh, ttff = 0, {}, [0.0]
    for n in range(2, max_sessions + 1):
        repeated, shown, times = asyncio.run(_duty(engine, n, cycles, seed=100))
        share = 1 - repeated / max(1, shown)
        duty_fresh[n] = round(share, 4)
        if share < HELD:
            break
        held, ttff = n, times or [0.0]
    speak_ms = asyncio.run(_cpu_per_frame(engine, cpu_s, speaking=True))
    idle_ms = asyncio.run(_cpu_per_frame(engine, cpu_s, speaking=False))
    return {"tier": engine.tier, "realtime_streams": streams, "fresh_at_n_streams": fresh,
            "sessions_at_30pct": held, "fresh_at_n_sessions_30pct": duty_fresh,
            "ttff_ms_p50_30pct": round(float(np.percentile(ttff, 50)), 1),
            "ttff_ms_p95_30pct": round(float(np.percentile(ttff, 95)), 1),
            "cpu_ms_per_frame": {"speaking": round(speak_ms, 2), "idle": round(idle_ms, 2)}}


async def _gather_speak(engine: Engine, n: int, seconds: float) -> list[tuple[int, int]]:
    return await asyncio.gather(*(_speak(engine, seconds, 20 + k) for k in range(n)))


def capacity_figures(engine: Engine, bundle: str, *, baseline: bool = True,
                     **kw: Any) -> dict[str, Any]:
    """Ours on ``engine`` (calibrated by ``avatar_runtime.session.capacity.calibrate``, idle
    loops) and, with ``baseline``, today's path on an engine of ``bundle``, in the same run."""
    if engine.capacity is None:
        raise ValueError("calibrate the engine first")
    out = {"ours": measure_capacity(engine, **kw) | {"capacity": engine.capacity.as_dict()}}
    if baseline:
        with Engine(bundle, "cpu", tier="full") as engine:
            engine.idle.enabled = False
            out["baseline"] = measure_capacity(engine, **kw)
    return out


def capacity_markdown(fig: dict[str, Any]) -> str:
    """The capacity table of ``docs/performance.md``."""
    o, b = fig["ours"], fig.get("baseline")
    rows = [("tier", "tier"), ("speaking streams held in real time (>= 99 % fresh)",
                               "realtime_streams"),
            ("sessions held at 30 % duty", "sessions_at_30pct"),
            ("TTFF p50 at 30 % duty (ms)", "ttff_ms_p50_30pct"),
            ("TTFF p95 at 30 % duty (ms)", "ttff_ms_p95_30pct")]
    lines = ["| figure | ours |" + (" baseline (full tier, idle rendered live) |" if b else ""),
             "|---|---|" + ("---|" if b else "")]
    for label, key in rows:
        lines.append(f"| {label} | {o[key]} |" + (f" {b[key]} |" if b else ""))
    for kind in ("speaking", "idle"):
        lines.append(f"| CPU ms per {kind} frame | {o['cpu_ms_per_frame'][kind]} |"
                     + (f" {b['cpu_ms_per_frame'][kind]} |" if b else ""))
    for key, label in (("fresh_at_n_streams", "fresh share by speaking streams"),
                       ("fresh_at_n_sessions_30pct", "fresh share by sessions at 30 %")):
        fmt = lambda d: ", ".join(f"{n}: {v:.1%}" for n, v in d.items())  # noqa: E731
        lines.append(f"| {label} | {fmt(o[key])} |" + (f" {fmt(b[key])} |" if b else ""))
    costs = o["capacity"]["costs"]
    lines += ["", "Calibration: " + ", ".join(
        f"{t} {c['fps']} fps, {c['cpu_ms_per_frame']} ms CPU/frame" for t, c in costs.items())
        + f"; chose {o['capacity']['tier']}, max_sessions {o['capacity']['max_sessions']} at "
        f"{o['capacity']['duty']:.0%} duty (idle ratio {o['capacity']['idle_ratio']:.3f})."]
    return "\n".join(lines) + "\n"
