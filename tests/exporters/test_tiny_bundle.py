"""The tiny test bundle: built by the real exporter, verified, and cheap to render at 128 px."""

from __future__ import annotations

import json

import pytest

from avatar_runtime.bundle import Role, load_bundle
from avatar_runtime.session import Engine, render_offline

pytestmark = pytest.mark.gl


def test_tiny_bundle_verifies_and_renders_with_a_matte(tiny_bundle) -> None:
    with load_bundle(tiny_bundle) as b:
        assert set(b.manifest.components) == set(Role) and b.manifest.output_size == (128, 128)
        meta = b.manifest.provenance.metrics
        assert "mechanics only" in meta["tiny_test_bundle"]
        with Engine(b, "cpu", size=128) as engine:
            out = render_offline(engine, "Hello there.", seed=0)
    assert out.frames.shape[1:] == (128, 128, 4) and len(out.frames) == out.expected_frames
    alpha = out.frames[..., 3]
    assert alpha[:, 2, 2].max() < 16 and alpha[:, 64, 64].min() > 240  # clear corner, opaque face
    assert 0.15 < (alpha > 128).mean() < 0.6
    assert sum((tiny_bundle / f["path"]).stat().st_size
               for f in json.loads((tiny_bundle / "manifest.json").read_text())["files"]) < 8e6


def test_engine_size_must_fit_the_renderer(tiny_bundle) -> None:
    from avatar_runtime.errors import ParameterError

    with pytest.raises(ParameterError, match="multiples"):
        Engine(tiny_bundle, "cpu", size=130)
    with pytest.raises(ParameterError, match="too small"):
        Engine(tiny_bundle, "cpu", size=8)
