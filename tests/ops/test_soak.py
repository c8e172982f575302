"""The CI soak (L-01 of RELIABILITY.md, T1): 8 sessions for 2 minutes on the tiny bundle against a
server process, with disconnects, interrupts and live-audio sessions among them
(``benchmarks/soak.py``; the 30-minute run is docs/reliability.md's). Behaviour only: no session
fails, memory stays bounded, and fds, tasks and sessions come back to the baseline."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from soak import soak  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.mark.timeout(420)
def test_mini_soak_8_sessions_2_minutes(bundles, tmp_path):
    r = soak(bundles, users=8, seconds=120, live=2, warmup_s=60, log=tmp_path / "server.log",
             disconnect_p=0.1, interrupt_p=0.1)  # more often than the soak's 5 %: a short run
    print("\n".join(r["lines"]))
    print({k: v for k, v in r.items() if k not in ("series", "lines", "baseline", "end")})
    assert r["failed"] == 0, r["failures"]
    assert r["sessions"] >= 8 and r["utterances"] >= 16
    assert r["injected_disconnects"] + r["injected_interrupts"] >= 1
    assert r["missing"] == 0  # no frame lost on the way
    assert r["rss_growth_mb_after_warmup"] < 50
    assert r["active_sessions_end"] == 0
    assert r["fds_delta"] <= 3 and abs(r["tasks_delta"]) <= 2
    assert r["tracebacks"] == 0 and r["error_lines"] == 0
    assert r["tickets_in_log"] == 0 and r["server_exit"] == 0
