"""``FrameScheduler``: earliest deadline first at both stages, background work last, a failing
frame fails alone, batching of one engine's waiting frames, and the busy figures (fake clock)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from avatar_runtime.session.scheduler import BACKGROUND, FrameScheduler


class Stages:
    """Two stage callables that record the deadline tag of every frame they see; the prepare
    stage holds its first call until ``gate`` is set, so the queue fills behind it."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.entered = threading.Event()
        self.seen: list[list[int]] = [[], []]
        self.calls = [0, 0]
        self.first = True

    def prepare(self, x: np.ndarray) -> np.ndarray:
        if self.first:
            self.first = False
            self.entered.set()
            self.gate.wait(5)
        self.calls[0] += 1
        self.seen[0] += [int(v) for v in x[:, 0]]
        return x

    def refine(self, x: np.ndarray) -> np.ndarray:
        self.calls[1] += 1
        self.seen[1] += [int(v) for v in x[:, 0]]
        if (x[:, 0] < 0).any():
            raise ValueError("a bad frame")
        return x * 2


@pytest.fixture
def sched():
    s = FrameScheduler()
    yield s
    s.close()


def frame(tag: int) -> np.ndarray:
    return np.full((1, 2), tag, np.float32)


def test_earliest_deadline_first_and_background_last(sched) -> None:
    st = Stages()
    stages = (st.prepare, st.refine)
    futures = [sched.submit(frame(0), stages, 0.0)]  # holds the prepare worker
    assert st.entered.wait(5)
    order = [(BACKGROUND, 9), (5.0, 5), (1.0, 1), (BACKGROUND, 8), (3.0, 3), (2.0, 2)]
    futures += [sched.submit(frame(tag), stages, deadline) for deadline, tag in order]
    st.gate.set()
    results = [int(f.result(5)[0, 0]) for f in futures]
    assert results == [0] + [2 * tag for _, tag in order]
    # the deadlines, then the background frames in the order they came
    assert st.seen[0] == [0, 1, 2, 3, 5, 9, 8] and st.seen[1] == st.seen[0]


def test_a_failing_frame_fails_alone(sched) -> None:
    st = Stages()
    st.gate.set()
    stages = (st.prepare, st.refine)
    bad, good = sched.submit(frame(-1), stages, 1.0), sched.submit(frame(4), stages, 2.0)
    with pytest.raises(ValueError, match="a bad frame"):
        bad.result(5)
    assert int(good.result(5)[0, 0]) == 8
    assert int(sched.submit(frame(6), stages, 3.0).result(5)[0, 0]) == 12


def test_waiting_frames_of_one_engine_share_a_batch() -> None:
    sched = FrameScheduler(max_batch=3)
    try:
        st = Stages()
        stages = (st.prepare, st.refine)
        first = sched.submit(frame(0), stages, 0.0, key="a")
        assert st.entered.wait(5)
        rest = [sched.submit(frame(t), stages, float(t), key="a") for t in (1, 2, 3, 4)]
        st.gate.set()
        assert [int(f.result(5)[0, 0]) for f in [first, *rest]] == [0, 2, 4, 6, 8]
        # the first ran alone; the four behind it went as a batch of three and one
        assert st.calls[0] == 3 and st.seen[0] == [0, 1, 2, 3, 4]
    finally:
        sched.close()


def test_a_closed_scheduler_refuses_and_fails_what_waits() -> None:
    sched = FrameScheduler()
    st = Stages()
    stages = (st.prepare, st.refine)
    held = sched.submit(frame(0), stages, 0.0)
    waiting = sched.submit(frame(1), stages, 1.0)
    threading.Timer(0.2, st.gate.set).start()
    sched.close()
    with pytest.raises(RuntimeError):
        waiting.result(5)
    held.exception(5)
    with pytest.raises(RuntimeError, match="closed"):
        sched.submit(frame(2), stages, 2.0)


def test_headroom_is_one_minus_the_busiest_worker() -> None:
    now = [100.0]
    sched = FrameScheduler(window_s=2.0, clock=lambda: now[0])
    try:
        sched._note_busy(0, 99.0, 99.5)   # prepare busy 0.5 s of the last 2
        sched._note_busy(1, 98.5, 100.0)  # refine busy 1.5 s of them (0.5 s before the window)
        load = sched.load()
        assert load == {"prepare": pytest.approx(0.25), "refine": pytest.approx(0.75)}
        assert sched.headroom == pytest.approx(0.25)
        now[0] = 103.0
        assert sched.headroom == pytest.approx(1.0)
    finally:
        sched.close()


def test_cancel_drops_one_engines_frames_and_waits_for_the_running_one(sched) -> None:
    st = Stages()
    stages = (st.prepare, st.refine)
    held = sched.submit(frame(0), stages, 0.0, key="a")
    assert st.entered.wait(5)
    mine = [sched.submit(frame(t), stages, float(t), key="a") for t in (1, 2)]
    other = sched.submit(frame(3), stages, 3.0, key="b")
    threading.Timer(0.3, st.gate.set).start()
    assert sched.cancel("a") >= 2  # returns once "a"'s running frame is out of the workers
    assert st.gate.is_set() and all(f.cancelled() for f in mine)
    exc = held.exception(5)  # it finished, or was dropped between its stages
    assert exc is None or "closed" in str(exc)
    assert int(other.result(5)[0, 0]) == 6
