"""``FrameScheduler``: one earliest-deadline-first render pipeline for every session of a process.

Every frame a session wants rendered is a job with a *deadline*: the event-loop time at which its
slot is shown (``clock_start + pts / fps``). Two worker threads run the two stages of a frame,
each taking the job with the earliest deadline first (ties in submission order):

* *prepare*: face decoders + rasterizer (``Engine.prepare``);
* *refine*: the neural renderer (``Engine.refine``).

So frame k+1 of one session is prepared while frame k of another is refined, and when the
machine is short of time every session's frames slip together: a session that fell behind has
the earliest deadlines and is served first; none starves. A session's own frames have rising
deadlines, so they also come out in order. Background work (the idle loops,
``avatar_runtime.session.idle``) is submitted with ``BACKGROUND`` deadlines: it only runs when no
frame with a real deadline waits.

Micro-batching across sessions: a worker takes up to ``max_batch`` frames of the same engine
that wait at once (the profile's ``batch``; the cpu profile's 1, because batching does not pay on
a CPU: docs/performance.md). The scheduler also knows its *headroom*: the busy fraction of each
worker over the last ``window_s`` seconds (``load``).
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BACKGROUND = float("inf")
"""The deadline of work that must never delay a frame with a real deadline."""
STAGES = ("prepare", "refine")


@dataclass(order=True)
class _Job:
    deadline: float
    seq: int
    stages: tuple[Callable[[np.ndarray], np.ndarray], ...] = field(compare=False)
    value: Any = field(compare=False)
    future: Future = field(compare=False)
    key: object = field(compare=False)
    """Jobs with the same key (one engine's stage) may share a batch."""


class FrameScheduler:
    """The process's render workers (module docstring).

    Args:
        max_batch: frames one stage call may take from several waiting jobs of one engine.
        window_s: the window of the busy-fraction figures.
        clock: the time source of the busy figures (``time.monotonic``; tests pass a fake).
    """

    def __init__(self, *, max_batch: int = 1, window_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.max_batch = max(1, max_batch)
        self.window_s = window_s
        self.clock = clock
        self._cv = threading.Condition()
        self._queues: list[list[_Job]] = [[] for _ in STAGES]
        self._seq = itertools.count()
        self._closed = False
        self._busy: list[deque[tuple[float, float]]] = [deque() for _ in STAGES]
        self._active: list[list[_Job]] = [[] for _ in STAGES]
        """The jobs each worker is running now (``cancel`` waits for them)."""
        self._threads = [threading.Thread(target=self._work, args=(i,), name=f"render-{name}",
                                          daemon=True) for i, name in enumerate(STAGES)]
        for t in self._threads:
            t.start()

    def submit(self, value: np.ndarray, stages: tuple[Callable[[np.ndarray], np.ndarray], ...],
               deadline: float, *, key: object = None) -> Future:
        """Run ``value`` through ``stages`` (one per worker: prepare, then refine) by
        ``deadline``; returns the future of the last stage's result. Arrays are batched along
        their first axis (N frames).

        Raises:
            RuntimeError: the scheduler is closed.
        """
        if len(stages) != len(STAGES):
            raise ValueError(f"a frame job has {len(STAGES)} stages, got {len(stages)}")
        future: Future = Future()
        job = _Job(float(deadline), next(self._seq), stages, value, future, key)
        self._push(0, job)
        return future

    def _push(self, stage: int, job: _Job) -> None:
        with self._cv:
            if self._closed:
                raise RuntimeError("the frame scheduler is closed")
            heapq.heappush(self._queues[stage], job)
            self._cv.notify_all()

    def waiting(self) -> int:
        """Jobs queued at either stage."""
        with self._cv:
            return sum(len(q) for q in self._queues)

    def _take(self, stage: int) -> list[_Job] | None:
        with self._cv:
            q = self._queues[stage]
            while not q and not self._closed:
                self._cv.wait()
            if self._closed:
                return None
            jobs = [heapq.heappop(q)]
            frames = len(jobs[0].value)
            key = (jobs[0].key, jobs[0].stages[stage])
            while q and frames < self.max_batch and jobs[0].deadline != BACKGROUND:
                nxt = q[0]
                if (nxt.key, nxt.stages[stage]) != key or frames + len(nxt.value) > self.max_batch:
                    break
                jobs.append(heapq.heappop(q))
                frames += len(nxt.value)
            self._active[stage] = jobs
            return jobs

    def _work(self, stage: int) -> None:
        while (jobs := self._take(stage)) is not None:
            try:
                self._run(stage, jobs)
            finally:
                with self._cv:
                    self._active[stage] = []
                    self._cv.notify_all()

    def _run(self, stage: int, jobs: list[_Job]) -> None:
        """One stage call on ``jobs`` (the worker marked them active in ``_take``)."""
        last = stage == len(STAGES) - 1
        live = [j for j in jobs if j.future.set_running_or_notify_cancel()] if stage == 0 \
            else [j for j in jobs if not j.future.done()]
        if not live:
            return
        t0 = self.clock()
        try:
            value = live[0].value if len(live) == 1 else \
                np.concatenate([j.value for j in live])
            out = live[0].stages[stage](value)
        except BaseException as exc:  # the frame's session sees it; the worker goes on
            for j in live:
                if not j.future.done():
                    j.future.set_exception(exc)
            return
        finally:
            self._note_busy(stage, t0, self.clock())
        start = 0
        for j in live:
            part = out if len(live) == 1 else out[start:start + len(j.value)]
            start += len(j.value)
            if last:
                if not j.future.done():
                    j.future.set_result(part)
            else:
                j.value = part
                try:
                    self._push(stage + 1, j)
                except RuntimeError as exc:
                    j.future.set_exception(exc)

    def _note_busy(self, stage: int, t0: float, t1: float) -> None:
        with self._cv:
            spans = self._busy[stage]
            spans.append((t0, t1))
            while spans and spans[0][1] < t1 - self.window_s:
                spans.popleft()

    def load(self) -> dict[str, float]:
        """Busy fraction of each worker over the last ``window_s`` seconds (0..1)."""
        now = self.clock()
        start = now - self.window_s
        with self._cv:
            return {name: min(1.0, sum(max(0.0, b - max(a, start)) for a, b in spans)
                              / self.window_s)
                    for name, spans in zip(STAGES, self._busy, strict=True)}

    @property
    def headroom(self) -> float:
        """1 - the busiest worker's busy fraction: the share of the pipeline still free."""
        return max(0.0, 1.0 - max(self.load().values()))

    def cancel(self, key: object, timeout: float = 30.0) -> int:
        """Drop the queued jobs of ``key`` (an engine that closes; their futures are
        cancelled) and wait until none of its jobs runs, so its models can be freed. Returns
        how many were dropped."""
        end = time.monotonic() + timeout
        dropped: list[_Job] = []
        with self._cv:
            while True:
                dropped += [j for q in self._queues for j in q if j.key is key]
                for q in self._queues:  # in place: a waiting worker holds the list
                    q[:] = [j for j in q if j.key is not key]
                    heapq.heapify(q)
                running = any(j.key is key for jobs in self._active for j in jobs)
                if not running or self._closed or time.monotonic() > end \
                        or threading.current_thread() in self._threads:
                    break
                self._cv.wait(0.1)  # the job may move on to the next stage's queue meanwhile
        for j in dropped:
            if not j.future.cancel() and not j.future.done():
                j.future.set_exception(RuntimeError("the engine closed"))
        return len(dropped)

    def close(self) -> None:
        """Stop the workers; queued jobs fail with ``RuntimeError``."""
        with self._cv:
            self._closed = True
            pending = [j for q in self._queues for j in q]
            for q in self._queues:
                q.clear()
            self._cv.notify_all()
        for j in pending:
            if not j.future.done():
                j.future.set_exception(RuntimeError("the frame scheduler closed"))
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=10)


_shared: FrameScheduler | None = None
_shared_users = 0
_shared_lock = threading.Lock()


def acquire_shared(max_batch: int = 1) -> FrameScheduler:
    """The process's scheduler (made on first use); pair with ``release_shared``."""
    global _shared, _shared_users
    with _shared_lock:
        if _shared is None:
            _shared = FrameScheduler(max_batch=max_batch)
        _shared.max_batch = max(_shared.max_batch, max_batch)
        _shared_users += 1
        return _shared


def release_shared(scheduler: FrameScheduler) -> None:
    """Drop one use of the shared scheduler; the last one closes it."""
    global _shared, _shared_users
    with _shared_lock:
        if scheduler is not _shared:
            return
        _shared_users -= 1
        if _shared_users <= 0:
            _shared.close()
            _shared, _shared_users = None, 0
