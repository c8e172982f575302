"""Fixtures of the capture-stage tests: one synthetic shoot of the development actor (tiny), and
one tiny build of it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SPEECH_FRAMES = 100
BUILT_TIMEOUT_S = 600
"""The timeout of a test that uses ``built``: the first to run also makes it, a tiny build of
every stage that took 193 to 248 s on the AMD EPYC (2026-12-25), near the suite's 300."""


def pytest_collection_modifyitems(items) -> None:
    for item in items:
        if "built" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.timeout(BUILT_TIMEOUT_S))


@pytest.fixture(scope="session")
def shoot(tmp_path_factory) -> tuple[Path, Path, dict]:
    """``(capture folder, truth folder, summary)`` of actor 1 shot with the tiny preset."""
    from training.capture.synth import synth_capture
    from training.data.build import get_config
    from training.head.identity import DEV_ACTOR

    root = tmp_path_factory.mktemp("shoot")
    summary = synth_capture(get_config("tiny"), DEV_ACTOR, root / "actor1", progress=False)
    return root / "actor1", Path(summary["truth"]), summary


@pytest.fixture(scope="session")
def built(shoot, tmp_path_factory):
    """``(root, bundle, truth)``: the tiny shoot of actor 1, copied (the build caches landmarks
    in it) with two speech takes of the front camera added, built to a bundle
    (``avatar build --config tiny``; its work folder is ``actor1.build`` beside the bundle).
    Tests that change the work folder put it back."""
    from avatar_runtime.cli import main as avatar
    from training.capture.synth import synth_speech
    from training.data.build import get_config
    from training.head.identity import DEV_ACTOR

    capture, truth, _ = shoot
    root = tmp_path_factory.mktemp("build")
    shutil.copytree(capture, root / "capture")
    synth_speech(get_config("tiny"), DEV_ACTOR, root / "capture", (SPEECH_FRAMES,) * 2,
                 truth=root / "speech.truth", progress=False)  # fmt: skip
    out = root / "avatars" / "actor1"
    assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                   "--no-progress"]) == 0
    return root, out, truth
