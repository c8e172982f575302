"""Sessions under contention on one engine (the tiny bundle, its refiner slowed so the machine
holds about one stream): every session's frames stay in pts order, and the late slots spread
over the sessions instead of one starving."""

from __future__ import annotations

import asyncio
import time

import pytest

from avatar_runtime.session import AvatarSession, Engine, VideoFrame

pytestmark = pytest.mark.gl

TEXT = "Hello, I am your assistant. How can I help you today? The weather is fine."


def test_sessions_degrade_together_and_stay_in_order(tiny_bundle) -> None:
    with Engine(tiny_bundle, "cpu", size=128) as engine:
        refine = engine.refine

        def slow(raster):  # noqa: ANN001, ANN202 (25 fps for one stream, no more)
            time.sleep(0.03 * len(raster))
            return refine(raster)

        engine.refine = slow

        async def one(seed: int) -> list[VideoFrame]:
            async with AvatarSession(engine, realtime=True, seed=seed) as s:
                await s.say(TEXT)
                frames, reader = [], s.frames()
                async for item in reader:
                    if isinstance(item, VideoFrame):
                        frames.append(item)
                        if len(frames) == 75:
                            break
                await reader.aclose()
                return frames

        async def run() -> list[list[VideoFrame]]:
            return await asyncio.gather(*(one(k) for k in range(3)))

        sessions = asyncio.run(run())
    fresh = []
    for frames in sessions:
        pts = [f.pts for f in frames]
        assert pts == list(range(pts[0], pts[0] + len(pts)))  # in order, none lost
        fresh.append(sum(not f.repeated for f in frames[10:]))
    # three streams on a one-stream machine: each gets a share, none is starved
    assert sum(fresh) < 0.8 * 3 * 65  # it really was short of time
    assert min(fresh) >= 0.4 * max(fresh), fresh
