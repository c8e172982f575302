"""Prometheus metrics of one app (its own registry, so tests can run several apps side by side).

``/metrics`` serves them in the text exposition format. The names are the contract that
dashboards, the HPA (ops) and the reliability tests read::

    active_sessions                 gauge     sessions that hold a slot (connected or not)
    sessions_total{outcome}         counter   ended sessions by how they ended (``OUTCOMES``)
    frames_sent_total               counter   video frames written to WebSockets
    frames_dropped_total{where}     counter   video frames dropped: ``server`` (its pipeline fell
                                              behind the clock), ``connection`` (a slow client)
    send_queue_depth                gauge     messages waiting in all outbound queues
    ttff_seconds                    histogram say -> first frame of the utterance
    stage_seconds{stage}            histogram compute per frame, by stage (decode/raster/refine)
    ws_close_total{code}            counter   WebSocket closes by code (server's or client's)
    session_free_seconds            histogram disconnect -> the session's resources freed
    event_loop_lag_seconds          gauge     worst lateness of the loop's 0.25 s ticker, last 10 s
    bundle_load_failures_total      counter
    capacity_sessions               gauge     the session limit in force (calibrated or set)
    session_utilization             gauge     active_sessions / capacity_sessions (the HPA's)
    capacity_realtime_streams{avatar}  gauge  speaking streams the chosen tier holds in real time
    quality_tier{avatar,tier}       gauge     1 for the tier each avatar renders in, 0 for others
    tier_fps{avatar,tier}           gauge     frames per second each tier measured at start-up
    render_headroom                 gauge     1 - the busiest render worker's busy share, last 2 s
    http_requests_total{status}     counter
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily

OUTCOMES = ("closed", "deleted", "disconnected", "idle_timeout", "expired", "slow_consumer",
            "policy", "error", "drained", "shutdown")
"""How a session ends: ``closed`` the client closed normally, ``deleted`` DELETE, ``disconnected``
the connection dropped, ``idle_timeout``, ``expired`` (no stream connected in time),
``slow_consumer`` (1013), ``policy`` (1008), ``error`` (1011), ``drained`` (1012 after a drain),
``shutdown`` (1012 at exit)."""

STAGES = ("decode", "raster", "refine")


class Metrics:
    """Every metric of the server, registered in ``registry``."""

    def __init__(self) -> None:
        self.registry = r = CollectorRegistry()
        self.active_sessions = Gauge("active_sessions", "Sessions holding a slot", registry=r)
        self.sessions_total = Counter("sessions_total", "Ended sessions by outcome",
                                      ["outcome"], registry=r)
        for outcome in OUTCOMES:
            self.sessions_total.labels(outcome)
        self.frames_sent = Counter("frames_sent_total", "Video frames sent", registry=r)
        self.frames_dropped = Counter("frames_dropped_total", "Video frames dropped, by where: "
                                      "the server's pipeline behind the clock, or a slow "
                                      "connection", ["where"], registry=r)
        for where in ("server", "connection"):
            self.frames_dropped.labels(where)
        self.send_queue_depth = Gauge("send_queue_depth", "Messages in outbound queues",
                                      registry=r)
        self.ttff = Histogram("ttff_seconds", "say -> first frame", registry=r,
                              buckets=(0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1, 2, 5, 10))
        self.stage = Histogram("stage_seconds", "Compute per frame by stage", ["stage"],
                               registry=r, buckets=(0.001, 0.0025, 0.005, 0.01, 0.02, 0.03,
                                                    0.05, 0.1, 0.25, 1))
        self.ws_close = Counter("ws_close_total", "WebSocket closes by code", ["code"],
                                registry=r)
        self.session_free = Histogram("session_free_seconds", "Disconnect -> session freed",
                                      registry=r, buckets=(0.01, 0.05, 0.1, 0.25, 0.5, 1, 2, 5))
        self.loop_lag = Gauge("event_loop_lag_seconds", "Lateness of the loop ticker",
                              registry=r)
        self.bundle_failures = Counter("bundle_load_failures_total", "Bundles that failed to load",
                                       registry=r)
        self.http_requests = Counter("http_requests_total", "HTTP responses by status",
                                     ["status"], registry=r)
        self.capacity_sessions = Gauge("capacity_sessions", "Session limit in force",
                                       registry=r)
        self.utilization = Gauge("session_utilization",
                                 "Sessions held over the session limit", registry=r)
        self.realtime_streams = Gauge("capacity_realtime_streams",
                                      "Speaking streams held in real time", ["avatar"],
                                      registry=r)
        self.tier = Gauge("quality_tier", "The quality tier rendered (1) per avatar",
                          ["avatar", "tier"], registry=r)
        self.tier_fps = Gauge("tier_fps", "Frames per second measured per tier at start-up",
                              ["avatar", "tier"], registry=r)
        self._process = _ProcessCollector()
        r.register(self._process)

    def watch_loop(self, loop) -> None:  # noqa: ANN001
        """Count ``loop``'s tasks in ``asyncio_tasks`` (set by the app's lifespan)."""
        self._process.loop = loop

    def set_active(self, active: int, max_sessions: int) -> None:
        self.active_sessions.set(active)
        self.utilization.set(active / max(1, max_sessions))

    def observe_capacity(self, avatars, max_sessions: int) -> None:  # noqa: ANN001
        """Export each avatar's calibration and the session limit."""
        self.capacity_sessions.set(max_sessions)
        for a in avatars:
            self.realtime_streams.labels(a.id).set(a.capacity.realtime_streams)
            for cost in a.capacity.costs:
                self.tier.labels(a.id, cost.tier).set(1 if cost.tier == a.capacity.tier else 0)
                self.tier_fps.labels(a.id, cost.tier).set(round(cost.fps, 2))
            if self._process.scheduler is None:
                self._process.scheduler = a.engine.scheduler

    def observe_stage(self, stage: str, ms: float, frames: int) -> None:
        """``StageTimes`` listener: one batch of ``frames`` took ``ms`` in ``stage``."""
        if frames > 0:
            self.stage.labels(stage).observe(ms / 1e3 / frames)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class _ProcessCollector:
    """RSS, open fds, asyncio tasks and threads of this process, read at scrape time."""

    loop = None
    scheduler = None

    def collect(self):  # noqa: ANN201 (prometheus collector protocol)
        import asyncio
        import os
        import threading

        rss = 0
        try:
            with open("/proc/self/statm") as f:
                rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except OSError:
            pass
        try:
            fds = len(os.listdir("/proc/self/fd"))
        except OSError:
            fds = 0
        try:
            tasks = len(asyncio.all_tasks(self.loop)) if self.loop is not None else 0
        except RuntimeError:  # the loop's task set changed while it was read
            tasks = 0
        for name, doc, value in (("process_resident_bytes", "Resident memory", rss),
                                 ("process_open_fds_count", "Open file descriptors", fds),
                                 ("asyncio_tasks", "Tasks of the event loop", tasks),
                                 ("process_threads", "Threads", threading.active_count())):
            yield GaugeMetricFamily(name, doc, value=value)
        if self.scheduler is not None:
            yield GaugeMetricFamily("render_headroom", "1 - the busiest render worker's busy "
                                    "share over the last 2 s", value=self.scheduler.headroom)
