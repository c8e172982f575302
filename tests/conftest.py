"""Shared fixtures: the procedural head is built once per test session (about 2 s)."""

from __future__ import annotations

import logging

import pytest

from avatar_runtime.audio.tts import EspeakTTS, Speech
from avatar_runtime.render.head import HeadModel


@pytest.fixture(scope="session")
def head_build() -> tuple[HeadModel, object, object]:
    """``(head, atlas, pca_report)`` from the procedural head generator."""
    from training.head.build import build_head

    return build_head()


@pytest.fixture(scope="session")
def head(head_build) -> HeadModel:
    return head_build[0]


@pytest.fixture(scope="session")
def atlas(head_build):
    return head_build[1]


@pytest.fixture(scope="session")
def synth_tiny(tmp_path_factory):
    """The ``tiny`` synthetic capture dataset (1 take of 75 frames, 2 cameras, 96 px; ~6 s),
    built once per session. Tests must not modify it."""
    from training.data.build import build_dataset, get_config

    root = tmp_path_factory.mktemp("synth") / "tiny"
    build_dataset(get_config("tiny"), root, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    """The tiny test bundle (``exporters/tiny_bundle.py``; 128 px, 4 MB, about 20 s to build),
    once per session: untrained tiny-preset models through the real exporter, for tests of
    mechanics. Tests must not modify it."""
    from exporters.tiny_bundle import build_tiny_bundle

    root = tmp_path_factory.mktemp("bundles") / "tiny"
    build_tiny_bundle(root)
    return root


SPEECH_SENTENCE = "Please bring the blue map to the meeting tomorrow."
"""What the ``speech`` fixture says (``tests/speech``)."""


@pytest.fixture(scope="session")
def tts() -> EspeakTTS:
    return EspeakTTS()


@pytest.fixture(scope="session")
def speech(tts) -> Speech:
    """A sentence in espeak-ng's en-us+f3 variant (not the aligner's own voice)."""
    return tts.synthesize(SPEECH_SENTENCE, voice="en-us+f3", rate=0.9, pitch=65)


class _AllLogs(logging.Handler):
    """Every log record of the test session, formatted as a log file would have it."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s %(message)s"))
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append(self.format(record))
        except Exception:  # noqa: BLE001 (a record that cannot format holds no secret)
            pass


@pytest.fixture(scope="session", autouse=True)
def no_secret_in_any_log():
    """S-03 of RELIABILITY.md over the whole suite: every ticket the servers issue and every API
    key they are configured with is collected, and no log record of any test may hold one
    (checked when the session ends; subprocess servers' own logs are checked by their tests)."""
    from server.auth import ApiKeys, Tickets

    secrets: set[str] = set()
    issue, keys_init = Tickets.issue, ApiKeys.__init__

    def issued(self, session_id: str) -> str:  # noqa: ANN001
        ticket = issue(self, session_id)
        secrets.add(ticket)
        return ticket

    def keys(self, configured: list[str]) -> None:  # noqa: ANN001
        secrets.update(k for k in configured if len(k) >= 8)  # short test keys match by chance
        keys_init(self, configured)

    handler = _AllLogs()
    loggers = [logging.getLogger(n) for n in ("", "uvicorn", "uvicorn.access")]  # uvicorn's
    for lg in loggers:  # do not propagate to the root
        lg.addHandler(handler)
    Tickets.issue, ApiKeys.__init__ = issued, keys
    try:
        yield secrets
    finally:
        Tickets.issue, ApiKeys.__init__ = issue, keys_init
        for lg in loggers:
            lg.removeHandler(handler)
    text = "\n".join(handler.lines)
    leaked = sorted({s[:6] + "..." for s in secrets if s in text})
    assert not leaked, f"{len(leaked)} issued tickets or API keys reached a log: {leaked}"
