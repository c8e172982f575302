"""Fixtures of the capture-stage tests: one synthetic shoot of the development actor (tiny)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def shoot(tmp_path_factory) -> tuple[Path, Path, dict]:
    """``(capture folder, truth folder, summary)`` of actor 1 shot with the tiny preset."""
    from training.capture.synth import synth_capture
    from training.data.build import get_config
    from training.head.identity import DEV_ACTOR

    root = tmp_path_factory.mktemp("shoot")
    summary = synth_capture(get_config("tiny"), DEV_ACTOR, root / "actor1", progress=False)
    return root / "actor1", Path(summary["truth"]), summary
