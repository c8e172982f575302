"""Idle loops on the default bundle: listening costs no rendering, the loop's seam and every
idle <-> speech switch change the picture no more than speech itself does, and a cached image
is exactly what the live path draws for the same parameters."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from avatar_runtime.session import AvatarSession, Event, VideoFrame
from avatar_runtime.session.idle import seamless

pytestmark = pytest.mark.gl

TEXT = "I really did not expect to see you here today."


def change(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute RGBA change between two frames (0-255)."""
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def test_seamless_runs_the_end_into_the_start() -> None:
    t = np.arange(140, dtype=np.float32)[:, None]
    params = np.sin(t / 7.0) + 0.01 * t  # a drifting signal: its end is far from its start
    loop = seamless(params, 120, 20)
    steps = np.abs(np.diff(loop[:, 0]))
    assert len(loop) == 120 and abs(loop[0, 0] - loop[-1, 0]) <= 1.5 * steps.max()
    assert np.allclose(loop[20:], params[20:120])


@pytest.fixture(scope="module")
def played(engine):
    """A session that listens, speaks ``TEXT`` and listens again, unpaced, on a rendered loop;
    with the renderer's calls counted."""
    z = engine.z_style(None)
    assert engine.idle.wait(z, timeout=300), "the idle loop was not rendered"
    calls = []
    submit = engine.submit

    def counting(params, deadline=None):  # noqa: ANN001, ANN202
        calls.append(len(params))
        return submit(params, deadline)

    async def run():
        async with AvatarSession(engine, realtime=False, seed=5) as s:
            frames, uid, ended, rendered_idle = [], None, None, None
            async for item in s.frames():
                if isinstance(item, Event):
                    if item.kind == "ended":
                        ended = len(frames)
                    continue
                if not isinstance(item, VideoFrame):  # the speech's audio chunks
                    continue
                frames.append(item)
                if len(frames) == 30:
                    uid = await s.say(TEXT)
                if ended is not None and len(frames) == ended + 20:
                    rendered_idle = len(calls)
                if ended is not None and len(frames) == ended + 60:
                    return frames, uid, len(calls) - rendered_idle, s.cached

    engine.submit = counting
    try:
        return asyncio.run(run())
    finally:
        engine.submit = submit


def test_listening_renders_nothing(played) -> None:
    frames, uid, calls_while_listening, cached = played
    tail = frames[-40:]
    assert all(f.utterance_id is None and f.cached for f in tail)
    assert calls_while_listening == 0 and cached >= 60
    assert not any(f.cached for f in frames if f.utterance_id == uid)


def test_no_pop_at_any_switch(played, engine) -> None:
    frames, uid, _, _ = played
    d = [change(a.rgba, b.rgba) for a, b in zip(frames, frames[1:], strict=False)]
    inside = [d[k] for k in range(len(d))
              if frames[k].utterance_id == uid and frames[k + 1].utterance_id == uid]
    switches = [k for k in range(len(d))
                if (frames[k].utterance_id is None) != (frames[k + 1].utterance_id is None)
                or frames[k].cached != frames[k + 1].cached]
    kinds = {(frames[k].utterance_id is None, frames[k + 1].utterance_id is None)
             for k in switches}
    assert (True, False) in kinds and (False, True) in kinds  # into speech and out of it
    assert any(frames[k].cached != frames[k + 1].cached for k in switches)
    worst = max(d[k] for k in switches)
    assert worst <= max(inside), (worst, sorted(inside)[-3:])
    # and the live render of a cached frame's parameters is the cached image
    for f in [f for f in frames if f.cached][:3]:
        live = engine.render(f.params[None])[0]
        assert np.abs(live.astype(int) - f.rgba).max() <= 1
