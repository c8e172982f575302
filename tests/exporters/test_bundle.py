"""The bundle writer on the committed artifacts: a bundle that verifies, renders, and replaces the
old one only after its proof."""

from __future__ import annotations

import json

import pytest

from avatar_runtime.bundle import Role, load_bundle
from avatar_runtime.errors import RenderError

pytestmark = [pytest.mark.gl, pytest.mark.slow]


@pytest.fixture(scope="module")
def sources():
    from exporters.bundle import load_sources

    return load_sources()


def test_write_bundle_proves_and_replaces_atomically(sources, tmp_path, monkeypatch) -> None:
    from exporters import bundle as writer

    out = tmp_path / "avatar"
    report = writer.write_bundle(sources, out, name="test-avatar")
    assert report["proof"]["frames"] == report["proof"]["expected"] > 20
    assert max(report["parity"].values()) < 1e-4 and len(report["parity"]) == len(Role)
    with load_bundle(out) as b:
        m = b.manifest
        assert m.name == "test-avatar" and set(m.components) == set(Role)
        assert m.default_style == "neutral" and "sad" in m.styles
        assert m.motion_bank is not None and m.style_map is not None
        assert m.provenance.git_commit and "renderer" in m.provenance.metrics
    before = (out / "manifest.json").read_text()

    def broken(root, text=writer.PROVE_TEXT):
        raise RenderError("proof failed on purpose")

    monkeypatch.setattr(writer, "prove_bundle", broken)
    with pytest.raises(RenderError, match="on purpose"):
        writer.write_bundle(sources, out, name="test-avatar")
    assert (out / "manifest.json").read_text() == before  # the old bundle is untouched
    assert (tmp_path / "avatar.partial" / "manifest.json").is_file()  # left for a look
    assert json.loads(before)["style_map"]["box"][2] > 0


def test_a_proof_whose_matte_never_clears_is_refused_with_its_figures(monkeypatch) -> None:
    """The matte of the default's first rebuild (issue 24) hazed the whole background (alpha 1
    at least, 12 at the median of the border): the proof says so in figures."""
    from pathlib import Path
    from types import SimpleNamespace

    import numpy as np

    import avatar_runtime.session as session
    from exporters.bundle import prove_bundle

    frames = np.zeros((10, 64, 64, 4), np.uint8)
    frames[..., 3] = 9  # haze
    frames[:, 16:48, 16:48, 3] = 255  # the head
    fake = SimpleNamespace(frames=frames, expected_frames=10)
    monkeypatch.setattr(session, "render_offline", lambda root, text, size: fake)
    default = Path(__file__).resolve().parents[2] / "avatars" / "default"
    with pytest.raises(RenderError, match=r"alpha runs 9 to 255 of 255, 9 at the median"):
        prove_bundle(default)
    frames[..., 3][frames[..., 3] == 9] = 0  # cleared: proven
    assert prove_bundle(default)["frames"] == 10
