"""Calibration: what this machine can hold, measured at start-up, and the quality tier it picks.

The same bundle runs at 26 fps on one 2-core x86 and at 8 on another (docs/performance.md), so
nothing about capacity is configured by hand. ``calibrate(engine)`` renders frames through the
real pipeline (the process's ``FrameScheduler``, both stages busy, as sessions use it) for
``seconds`` in all, split over the engine's tiers, best first, and measures each tier's
throughput in frames per second and its CPU milliseconds per frame. ``choose`` then picks the
best tier that holds one real-time stream with ``MARGIN`` to spare, and derives:

* ``realtime_streams``: speaking streams the tier holds in real time, ``floor(fps / (25 *
  MARGIN))``;
* ``max_sessions``: sessions held at ``duty`` (the share of time they speak; an idle session
  costs ``idle_ratio`` of a speaking one, measured by ``idle_ratio``): ``floor(realtime_streams
  / (duty + (1 - duty) idle_ratio))``, at least 1. It counts whole streams, not the fraction of
  one left over: speech that overlaps needs a whole stream at once (``avatar bench``'s 30 % duty
  run fails as soon as two sessions' speech overlaps on a one-stream machine).

If no tier holds one stream, the lightest is chosen and ``realtime`` is False: the server still
admits one session (each frame late slots repeat, on time), and says so loudly. The choice is
never silent: the caller logs ``Capacity.describe()`` and exports it (``/readyz``, metrics).
Tests drive ``choose`` with fake costs and ``calibrate`` with a fake clock.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from avatar_runtime.session.engine import Engine

MARGIN = 1.15
"""Throughput a tier needs beyond the frame rate per stream (jitter, the event loop, encode)."""
IN_FLIGHT = 3
"""Frames kept in the pipeline while measuring (both workers busy)."""


@dataclass(frozen=True)
class TierCost:
    """One tier measured: pipelined throughput and process CPU per frame."""

    tier: str
    fps: float
    cpu_ms: float
    frames: int


@dataclass(frozen=True)
class Capacity:
    """The calibration's result (module docstring)."""

    tier: str
    realtime: bool
    realtime_streams: int
    max_sessions: int
    duty: float
    idle_ratio: float
    costs: tuple[TierCost, ...]
    cpu: str = field(default_factory=lambda: cpu_model())

    def cost(self, tier: str | None = None) -> TierCost:
        name = tier or self.tier
        return next(c for c in self.costs if c.tier == name)

    def describe(self) -> str:
        c = self.cost()
        others = ", ".join(f"{o.tier} {o.fps:.1f} fps" for o in self.costs if o.tier != self.tier)
        head = (f"quality tier {self.tier!r}: {c.fps:.1f} frames/s, {c.cpu_ms:.1f} ms CPU per "
                f"frame on {self.cpu}; {self.realtime_streams} real-time speaking stream(s), "
                f"max_sessions {self.max_sessions} at {self.duty:.0%} speaking duty")
        if not self.realtime:
            head += "; NOT REAL TIME: even the lightest tier is short of 25 fps on this machine"
        return head + (f" (also measured: {others})" if others else "")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["costs"] = {c.tier: {"fps": round(c.fps, 2), "cpu_ms_per_frame": round(c.cpu_ms, 2)}
                      for c in self.costs}
        return d


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def choose(costs: list[TierCost], *, fps: int = 25, duty: float = 0.3,
           idle_ratio: float = 0.0, margin: float = MARGIN) -> Capacity:
    """The best tier (``costs`` best first) that holds one stream, and what it holds.

    Raises:
        ValueError: no costs, or a duty outside (0, 1].
    """
    if not costs:
        raise ValueError("calibration measured no tier")
    if not 0.0 < duty <= 1.0:
        raise ValueError(f"the speaking duty must be in (0, 1], got {duty}")
    streams = [math.floor(c.fps / (fps * margin)) for c in costs]
    pick = next((i for i, s in enumerate(streams) if s >= 1), len(costs) - 1)
    c, realtime = costs[pick], streams[pick] >= 1
    share = duty + (1.0 - duty) * min(max(idle_ratio, 0.0), 1.0)  # of a stream, per session
    sessions = max(1, math.floor(streams[pick] / share + 1e-9)) if realtime else 1
    return Capacity(c.tier, realtime, streams[pick], sessions, duty, idle_ratio, tuple(costs))


def measure(engine: Engine, tier: str, seconds: float, *,
            clock: Callable[[], float] = time.perf_counter,
            cpu_clock: Callable[[], float] = time.process_time) -> TierCost:
    """Throughput and CPU per frame of ``tier`` over about ``seconds``, the pipeline full."""
    engine.tier = tier
    rng = np.random.default_rng(0)
    params = (rng.standard_normal((8, 518)) * 0.3).astype(np.float32)
    params[:, 512:] = 0.0
    engine.render(params[:1])  # warm
    frames, inflight = 0, []
    t0, c0 = clock(), cpu_clock()
    while True:
        while len(inflight) < IN_FLIGHT:
            inflight.append(engine.submit(params[frames % 8:frames % 8 + 1]))
        inflight.pop(0).result()
        frames += 1
        if clock() - t0 >= seconds and frames >= 2:
            break
    for f in inflight:
        f.result()
    wall, cpu = clock() - t0, cpu_clock() - c0
    frames += len(inflight)
    return TierCost(tier, frames / max(wall, 1e-9), cpu * 1e3 / frames, frames)


def idle_ratio(engine: Engine, speaking_cpu_ms: float, *, frames: int = 100,
               cpu_clock: Callable[[], float] = time.process_time) -> float:
    """CPU of an idle frame over a speaking frame's: a real session (unpaced) shows ``frames``
    idle frames on its style's rendered loop, and the process CPU they took is measured. 1.0
    when the loop is missing (disabled or failed): idle then costs what speech costs."""
    import asyncio

    from avatar_runtime.session.session import AvatarSession

    if not engine.idle.wait(engine.z_style(None)):
        return 1.0

    async def run() -> tuple[float, int]:
        async with AvatarSession(engine, realtime=False, seed=0) as session:
            n, c0 = 0, 0.0
            async for _ in session.video():
                n += 1
                if n == 10:
                    c0, cached = cpu_clock(), session.cached
                if n == 10 + frames:
                    return (cpu_clock() - c0) * 1e3 / frames, session.cached - cached
        raise AssertionError("the session ended early")

    per_frame, cached = asyncio.run(run())
    if cached < frames // 2:
        return 1.0
    return min(1.0, per_frame / max(speaking_cpu_ms, 1e-6))


def calibrate(engine: Engine, *, seconds: float = 2.0, duty: float = 0.3,
              tiers: list[str] | None = None) -> Capacity:
    """Measure the engine's tiers (best first), set ``engine.tier`` to the chosen one and
    return the ``Capacity``. Blocking: about ``seconds`` plus one idle loop's rendering; it
    runs an event loop of its own (``idle_ratio``), so call it off any running loop
    (``asyncio.to_thread``, as the server does)."""
    names = [t for t in (tiers or list(engine.refiners)) if t in engine.refiners]
    if not names:
        from avatar_runtime.errors import ParameterError

        raise ParameterError(f"no tier of {tiers} is in this avatar; it has: "
                             f"{', '.join(engine.refiners)}")
    costs = [measure(engine, t, seconds / len(names)) for t in names]
    first = choose(costs, fps=engine.fps, duty=duty)
    engine.tier = first.tier
    ratio = idle_ratio(engine, first.cost().cpu_ms)
    cap = choose(costs, fps=engine.fps, duty=duty, idle_ratio=ratio)
    engine.capacity = cap
    return cap
