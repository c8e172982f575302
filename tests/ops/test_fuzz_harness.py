"""The long fuzz harness (``benchmarks/fuzz_long.py``, hypothesis at length) for a few seconds
per target, so that it keeps running: every target generates inputs, and none finds a crash."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import fuzz_long  # noqa: E402

TARGETS = fuzz_long.targets()


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: t.name)
def test_each_target_runs_without_a_finding(target):
    fuzz_long.fuzz(target, seconds=3.0)
    assert target.examples >= 20
    assert target.findings == []


def test_the_oracle_catches_an_undocumented_exception():
    from hypothesis import strategies as st

    def parser(value: object) -> None:
        if isinstance(value, int) and value > 10:
            raise KeyError(value)  # not what this parser documents

    target = fuzz_long.Target("broken", st.integers(), parser, (ValueError,))
    fuzz_long.fuzz(target, seconds=2.0)
    assert target.findings and target.findings[0].startswith("KeyError")
