"""The soak (L-01 / L-02 of RELIABILITY.md): a fleet of sessions against a server process for a
long time, with abrupt disconnects, interrupts and live-audio sessions among them.

    .venv/bin/python benchmarks/soak.py --minutes 30 --users 8 --live 2 \\
        --json runs/soak.json --plot docs/reliability/soak.png

It starts ``python -m server`` (production flags) on the bundles given, admitting ``--users``
sessions, samples ``/metrics`` every 5 s, runs the fleet (``loadgen.Fleet``: 30 % duty, 5 %
disconnects, 5 % interrupts), lets it settle, then sends SIGTERM. It prints the machine, one line
per session, and the figures: failed sessions (injected ones excluded), frames, repeated and
missing shares, frame gap p50/p99, RSS growth after the warm-up and its slope, fds, asyncio
tasks and threads against the baseline before the fleet, tracebacks and ERROR lines in the
server's log, tickets found in it, and the server's exit code. The plot shows RSS, fds and the
frame gap p99 (per 30 s) over time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from loadgen import ROOT, Fleet, MetricsSampler, free_port, rss_growth, start_server  # noqa: E402

SETTLE_S = 5.0


def soak(bundles: Path, *, users: int, seconds: float, live: int, warmup_s: float,
         duty: float = 0.3, disconnect_p: float = 0.05, interrupt_p: float = 0.05,
         log: Path | None = None, env: dict[str, str] | None = None, seed: int = 0) -> dict:
    """Run one soak; returns its figures (module docstring) and the raw series."""
    log = log or Path(tempfile.mkstemp(prefix="soak-", suffix=".log")[1])
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(bundles, port, max_sessions=users, extra=env, log=log)
    try:
        fleet = Fleet(url, users, seconds, duty=duty, live_users=live,
                      disconnect_p=disconnect_p, interrupt_p=interrupt_p, seed=seed)

        async def go() -> tuple[dict, dict, MetricsSampler]:
            sampler = MetricsSampler(url)
            await asyncio.sleep(2.0)
            base = await sampler.sample()
            sampler.start()
            await fleet.run()
            await sampler.stop()
            await asyncio.sleep(SETTLE_S)
            return base, await sampler.sample(), sampler

        base, end, sampler = asyncio.run(go())
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(60)
        except Exception:  # noqa: BLE001
            proc.kill()
            code = proc.wait(10)
    text = log.read_text()
    records = fleet.records
    gaps = [g for r in records for g in r.gaps_ms]
    frames = sum(r.frames for r in records)
    growth, slope = rss_growth(sampler.samples, warmup_s)
    failed = [r for r in records if r.failures]
    warm = next((v for t, v in sampler.samples if t >= warmup_s), end)
    return {
        "users": users, "live_users": live, "seconds": seconds, "duty": duty,
        "sessions": len(records), "failed": len(failed),
        "failures": [f"user {r.user}: {r.failures[0]}" for r in failed][:20],
        "injected_disconnects": sum(r.injected == "disconnect" for r in records),
        "injected_interrupts": sum(r.injected == "interrupt" for r in records),
        "refused": fleet.refused, "utterances": sum(r.utterances for r in records),
        "frames": frames, "repeated_share": sum(r.repeated for r in records) / max(1, frames),
        "missing": sum(r.missing for r in records),
        "gap_ms_p50": float(np.percentile(gaps, 50)) if gaps else None,
        "gap_ms_p99": float(np.percentile(gaps, 99)) if gaps else None,
        "rss_mb_start": base.get("process_resident_bytes", 0) / 2**20,
        "rss_growth_mb_after_warmup": growth, "rss_slope_mb_per_min": slope,
        "baseline": base, "end": end,
        "fds_delta": end.get("process_open_fds_count", 0) - base.get("process_open_fds_count", 0),
        "tasks_delta": end.get("asyncio_tasks", 0) - base.get("asyncio_tasks", 0),
        # thread pools (asyncio's default executor) grow to their bound on first use: threads
        # are compared with the first sample after the warm-up
        "threads_warm": warm.get("process_threads", 0),
        "threads_delta": end.get("process_threads", 0) - warm.get("process_threads", 0),
        "active_sessions_end": end.get("active_sessions"),
        "tracebacks": text.count("Traceback"),
        "error_lines": sum(" ERROR" in ln or ln.startswith("ERROR") for ln in text.splitlines()),
        "tickets_in_log": sum(t in text for t in fleet.tickets),
        "server_exit": code, "log": str(log),
        "series": {"metrics": sampler.samples,
                   "gaps": [(t - sampler.t0, g) for r in records
                            for t, g in zip(r.gap_at_s, r.gaps_ms, strict=True)]},
        "lines": [r.line() for r in records],
    }


def plot(result: dict, path: Path) -> None:
    """RSS, fds and the frame gap p99 per 30 s, over the soak."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    samples = result["series"]["metrics"]
    t = [s / 60 for s, _ in samples]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, [v.get("process_resident_bytes", np.nan) / 2**20 for _, v in samples])
    axes[0].set_ylabel("RSS (MB)")
    axes[1].plot(t, [v.get("process_open_fds_count", np.nan) for _, v in samples])
    axes[1].set_ylabel("open fds")
    gaps = np.array(result["series"]["gaps"]) if result["series"]["gaps"] else np.zeros((0, 2))
    edges = np.arange(0, max(t[-1] * 60 if t else 0, 30) + 30, 30)
    mids, p99 = [], []
    for a, b in zip(edges, edges[1:], strict=False):
        window = gaps[(gaps[:, 0] >= a) & (gaps[:, 0] < b), 1]
        if len(window):
            mids.append((a + b) / 120)
            p99.append(np.percentile(window, 99))
    axes[2].plot(mids, p99, marker=".")
    axes[2].axhline(80, color="grey", linestyle="--", linewidth=0.8)
    axes[2].set_ylabel("frame gap p99 (ms)")
    axes[2].set_xlabel("minutes")
    fig.suptitle(f"soak: {result['users']} sessions ({result['live_users']} live audio), "
                 f"{result['duty']:.0%} duty; {result['machine']}", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)


def main() -> int:
    from avatar_runtime.session.capacity import cpu_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundles", type=Path, default=ROOT / "avatars")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--users", type=int, default=8)
    ap.add_argument("--live", type=int, default=2, help="of the users, live-audio ones")
    ap.add_argument("--warmup-minutes", type=float, default=5.0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plot", type=Path)
    args = ap.parse_args()
    machine = f"{cpu_model()}, {__import__('os').cpu_count()} cores"
    print(f"machine: {machine}", flush=True)
    t0 = time.perf_counter()
    result = soak(args.bundles, users=args.users, seconds=args.minutes * 60, live=args.live,
                  warmup_s=args.warmup_minutes * 60) | {"machine": machine}
    result["wall_s"] = time.perf_counter() - t0
    for line in result["lines"]:
        print(line)
    print(json.dumps({k: v for k, v in result.items() if k not in ("series", "lines")},
                     indent=1))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result))
    if args.plot is not None:
        plot(result, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
