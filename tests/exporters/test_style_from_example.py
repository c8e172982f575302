"""Styles from an example on the default bundle: its exported style encoder gives a take's
z_style as the trained torch encoder does, through the engine's library and ``avatar
style-from``, and refuses what it cannot encode."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from avatar_runtime.bundle import Role, load_bundle
from avatar_runtime.errors import ParameterError
from avatar_runtime.session.named_styles import StyleLibrary, load_reference

ROOT = Path(__file__).resolve().parents[2]
BUNDLE, ARTIFACTS = ROOT / "avatars" / "default", ROOT / "artifacts"


@pytest.fixture(scope="module")
def library():
    with load_bundle(BUNDLE) as b:
        yield StyleLibrary(b.model(Role.STYLE_ENCODER), set(b.manifest.styles), b.manifest.fps)


@pytest.fixture(scope="module")
def take():
    from training.face_params import load_params

    params = load_params(ARTIFACTS / "face" / "params.npz")
    name = sorted(params.x)[0]
    return name, params.x[name]


def test_a_takes_z_style_matches_the_trained_encoder(library, take):
    from training.animation_infer import load_animation_models, style_of

    models, _ = load_animation_models(ARTIFACTS / "animation")
    _, x = take
    for start, frames in ((0, 100), (300, 250), (0, 1000)):
        window = x[start:start + frames]
        want = style_of(models, [window])[0]
        got = library.encode(window)
        assert got.shape == (128,) and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-4)
    # another performance, another style
    assert np.linalg.norm(library.encode(x[:100]) - library.encode(x[1500:1600])) > 0.1


def test_style_from_reads_takes_arrays_and_sidecar_json(take, tmp_path, capsys):
    from avatar_runtime.cli import main

    name, x = take
    npz = ARTIFACTS / "face" / "params.npz"
    assert main(["style-from", str(npz), "--take", name, "--seconds", "4", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 100 and len(doc["z_style"]) == 128
    np.save(tmp_path / "x.npy", x[:100])
    (tmp_path / "side.json").write_text(json.dumps([{"type": "frame", "params": f.tolist()}
                                                   for f in x[:100]]))
    for path in (tmp_path / "x.npy", tmp_path / "side.json"):
        assert main(["style-from", str(path), "--json"]) == 0
        got = json.loads(capsys.readouterr().out)["z_style"]
        np.testing.assert_allclose(got, doc["z_style"], atol=1e-5)
    assert main(["style-from", str(npz)]) == 1  # several takes, none chosen
    assert "pick one with --take" in capsys.readouterr().err
    assert main(["style-from", str(tmp_path / "x.npy"), "--seconds", "1"]) == 1
    assert "too short" in capsys.readouterr().err


def test_bad_references_are_refused_by_name(library, tmp_path):
    for bad, says in ((np.zeros((80, 517)), "518"), (np.zeros((10, 518)), "too short"),
                      (np.full((80, 518), np.nan), "NaN"), (np.zeros(518), "518"),
                      (np.zeros((1600, 518)), "too long"), ([[0.0, "a"]], "list of frames")):
        with pytest.raises(ParameterError, match=says):
            library.encode(bad)
    with pytest.raises(ParameterError, match="presets"):
        library.add("neutral", np.zeros((80, 518)))
    (tmp_path / "x.txt").write_text("1 2 3")
    with pytest.raises(ParameterError, match=r"\.npy, \.npz"):
        load_reference(tmp_path / "x.txt")
    with pytest.raises(ParameterError, match="cannot read"):
        load_reference(tmp_path / "missing.npy")
    assert StyleLibrary(None, set(), 25).encoder is None
    with pytest.raises(ParameterError, match="re-export"):
        StyleLibrary(None, set(), 25).encode(np.zeros((80, 518)))
