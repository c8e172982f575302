"""Calibration: the tier choice and the capacity from measured costs (fake costs and a fake
clock), and a real calibration of the tiny bundle's two tiers."""

from __future__ import annotations

import itertools

import pytest

from avatar_runtime.errors import ParameterError
from avatar_runtime.session import Engine
from avatar_runtime.session.capacity import MARGIN, TierCost, calibrate, choose, measure

pytestmark = pytest.mark.gl


def costs(full: float, light: float) -> list[TierCost]:
    return [TierCost("full", full, 60.0, 50), TierCost("light", light, 25.0, 50)]


def test_the_best_tier_that_holds_one_stream_is_chosen() -> None:
    cap = choose(costs(full=30.0, light=80.0), duty=1.0)
    assert cap.tier == "full" and cap.realtime and cap.realtime_streams == 1
    assert cap.max_sessions == 1  # at 100 % duty the sessions are the streams
    cap = choose(costs(full=25.0 * MARGIN - 0.1, light=80.0), duty=1.0)
    assert cap.tier == "light" and cap.realtime_streams == 2 and cap.max_sessions == 2


def test_sessions_follow_the_duty_and_the_idle_cost() -> None:
    c = costs(full=10.0, light=95.0)  # light: 3 whole streams of 25 fps with the margin
    assert choose(c, duty=1.0).max_sessions == 3
    # 30 % duty, idle free: 3 streams / 0.3 = 10 (not 95 / (28.75 * 0.3) = 11: the fraction
    # of a stream left over cannot hold one more speaker)
    assert choose(c, duty=0.3, idle_ratio=0.0).max_sessions == 10
    # idle costs as much as speech: no gain from the duty
    assert choose(c, duty=0.3, idle_ratio=1.0).max_sessions == 3
    assert choose(c, duty=0.3, idle_ratio=0.1).max_sessions == 8  # 3 / 0.37


def test_a_machine_too_slow_for_any_tier_admits_one_and_says_so() -> None:
    cap = choose(costs(full=5.0, light=12.0), duty=0.3)
    assert cap.tier == "light" and not cap.realtime and cap.max_sessions == 1
    assert "NOT REAL TIME" in cap.describe() and "light" in cap.describe()
    with pytest.raises(ValueError):
        choose([], duty=0.3)
    with pytest.raises(ValueError):
        choose(costs(30, 80), duty=0.0)


def test_measure_counts_frames_over_a_fake_clock(tiny_bundle) -> None:
    ticks = itertools.count()
    clock = lambda: next(ticks) * 0.01  # noqa: E731 (10 ms per reading)
    cpu = itertools.count()
    cpu_clock = lambda: next(cpu) * 0.004  # noqa: E731
    with Engine(tiny_bundle, "cpu", size=128) as engine:
        cost = measure(engine, "light", 0.1, clock=clock, cpu_clock=cpu_clock)
        assert engine.tier == "light"
    # one clock reading per frame after t0: 10 frames reach 0.1 s, plus those still in flight
    assert cost.tier == "light" and cost.frames == 10 + 2
    assert cost.fps == pytest.approx(cost.frames / 0.11, rel=0.01)  # the last reading ends it
    assert cost.cpu_ms == pytest.approx(4.0 / cost.frames, rel=0.01)


def test_calibrate_sets_the_engine_tier(tiny_bundle) -> None:
    with Engine(tiny_bundle, "cpu", size=128) as engine:
        assert set(engine.refiners) == {"full", "light"} and engine.tier == "full"
        cap = calibrate(engine, seconds=0.3, duty=0.3)
        assert engine.tier == cap.tier and engine.capacity is cap
        assert [c.tier for c in cap.costs] == ["full", "light"]
        assert all(c.fps > 0 and c.cpu_ms > 0 for c in cap.costs)
        assert 0.0 <= cap.idle_ratio <= 1.0 and cap.max_sessions >= 1 and cap.cpu
        cap = calibrate(engine, seconds=0.2, tiers=["light"])
        assert engine.tier == "light" and [c.tier for c in cap.costs] == ["light"]
        with pytest.raises(ParameterError, match="no 'fast' quality tier"):
            engine.tier = "fast"


def test_bench_capacity_figures_on_the_tiny_bundle(tiny_bundle) -> None:
    """The benchmark's capacity figures have their keys and sane values (speed is not
    checked); the baseline path renders idle live, ours replays the loop."""
    from avatar_runtime.bench_capacity import capacity_markdown, measure_capacity

    kw = {"seconds": 1.5, "max_streams": 1, "max_sessions": 2, "cycles": 0.3, "cpu_s": 1.0}
    with Engine(tiny_bundle, "cpu", size=128) as engine:
        ours = measure_capacity(engine, **kw)
        engine.idle.enabled = False
        engine.idle.clear()
        base = measure_capacity(engine, **kw)
    for fig in (ours, base):
        assert fig["tier"] == "full" and set(fig["cpu_ms_per_frame"]) == {"speaking", "idle"}
        assert 0 <= fig["realtime_streams"] <= 1 and fig["sessions_at_30pct"] in (0, 2)
        assert set(fig["fresh_at_n_streams"]) == {1} and 0.0 <= fig["fresh_at_n_streams"][1] <= 1
        assert all(v > 0 for v in fig["cpu_ms_per_frame"].values())
    table = capacity_markdown({"ours": ours | {"capacity": {
        "costs": {"full": {"fps": 1.0, "cpu_ms_per_frame": 2.0}}, "tier": "full",
        "max_sessions": 1, "duty": 0.3, "idle_ratio": 0.1}}, "baseline": base})
    assert "| speaking streams held in real time (>= 99 % fresh) |" in table
    assert "baseline (full tier, idle rendered live)" in table
