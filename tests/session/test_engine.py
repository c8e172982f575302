"""The engine and bundle boundary: verification failures surface as clear errors, profiles."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from avatar_runtime.errors import ChecksumError, HeadModelError, ManifestError, OnnxModelError
from avatar_runtime.profiles import resolve_profile
from avatar_runtime.session import AvatarSession, Engine


@pytest.fixture
def copy(tmp_path, bundle_dir):
    dst = tmp_path / "bundle"
    shutil.copytree(bundle_dir, dst)
    return dst


def _rewrite_manifest(root, change) -> None:
    data = json.loads((root / "manifest.json").read_text())
    change(data)
    (root / "manifest.json").write_text(json.dumps(data))


def test_a_changed_model_is_refused_naming_the_file(copy) -> None:
    path = copy / "models" / "face_eyes_decoder.onnx"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ChecksumError, match="face_eyes_decoder.onnx"):
        Engine(copy)
    with pytest.raises(ChecksumError, match="face_eyes_decoder.onnx"):
        AvatarSession(copy)


def test_manifest_cross_references_are_checked(copy) -> None:
    _rewrite_manifest(copy, lambda d: d.update(default_style="no-such"))
    with pytest.raises(ManifestError, match="default_style"):
        Engine(copy)


def test_a_bad_motion_bank_is_refused(copy) -> None:
    import hashlib

    bank = copy / "animation" / "motion_bank.npz"
    np.savez(bank, format=np.array("something-else"))
    data = bank.read_bytes()

    def relist(d):
        for entry in d["files"]:
            if entry["path"] == "animation/motion_bank.npz":
                entry.update(sha256=hashlib.sha256(data).hexdigest(), size=len(data))

    _rewrite_manifest(copy, relist)
    with pytest.raises(HeadModelError, match="motion"):
        Engine(copy)


def test_paper_profile_needs_cuda_unless_a_fallback_is_allowed() -> None:
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this machine has CUDA")
    with pytest.raises(OnnxModelError, match="onnxruntime-gpu"):
        resolve_profile("paper")
    fallback = resolve_profile("paper", allow_cpu_fallback=True)
    assert fallback.name == "paper-cpu-fallback" and fallback.size == 512
    assert fallback.ort_providers == ("CPUExecutionProvider",)


@pytest.mark.gl
def test_paper_size_on_the_cpu_fallback_renders_512(bundle) -> None:
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this machine has CUDA")
    with Engine(bundle, "paper", allow_cpu_fallback=True) as engine:
        out = engine.render(np.zeros((1, 518), np.float32))
    assert out.shape == (1, 512, 512, 4)


@pytest.mark.gl
def test_render_refuses_bad_parameters(engine) -> None:
    from avatar_runtime.errors import ParameterError

    for bad in (np.zeros((1, 517)), np.zeros((0, 518)), np.full((1, 518), np.nan)):
        with pytest.raises(ParameterError):
            engine.render(bad)


@pytest.mark.gl
def test_styles_resolve_from_presets_vectors_and_points(engine) -> None:
    from avatar_runtime.errors import ParameterError
    from avatar_runtime.session import StyleValue

    preset = engine.z_style(StyleValue(preset="sad"))
    np.testing.assert_array_equal(preset, engine.manifest.styles["sad"].z_style)
    vec = engine.z_style(StyleValue(z_style=[0.5] * 128))
    assert vec.shape == (128,) and vec[0] == 0.5
    point = engine.z_style(StyleValue(point=engine.manifest.styles["sad"].point_2d))
    assert point.shape == (128,) and np.isfinite(point).all()
    # the 2-D decoder brings the preset's point back near the preset
    assert np.linalg.norm(point - preset) < np.linalg.norm(preset - engine.z_style(
        StyleValue(preset="happy_3")))
    with pytest.raises(ParameterError, match="sad"):  # lists the known presets
        engine.z_style(StyleValue(preset="gloomy"))


def test_intensity_scales_the_offset_from_neutral(engine) -> None:
    from pydantic import ValidationError

    from avatar_runtime.session import Style, StyleValue

    neutral, sad = (np.asarray(engine.manifest.styles[k].z_style, np.float32)
                    for k in ("neutral", "sad"))
    assert np.array_equal(engine.neutral_z, neutral)
    at = lambda i: engine.z_style(StyleValue(preset="sad", intensity=i))  # noqa: E731
    assert np.array_equal(at(0.0), neutral) and np.array_equal(at(1.0), sad)
    np.testing.assert_allclose(at(0.5), (neutral + sad) / 2, atol=1e-6)
    np.testing.assert_allclose(at(1.5) - neutral, 1.5 * (sad - neutral), atol=1e-5)
    vec = engine.z_style(StyleValue(z_style=[0.5] * 128, intensity=0.0))
    assert np.array_equal(vec, neutral)  # vectors and points scale from neutral too
    keyed = Style.model_validate({"keyframes": [{"t_s": 0, "preset": "sad", "intensity": 0.5},
                                                {"t_s": 1, "preset": "sad"}]})
    assert [v.intensity for _, v in keyed.values()] == [0.5, 1.0]
    assert Style.model_validate({"preset": "sad", "intensity": 0.25}).values()[0][1].intensity \
        == 0.25
    for bad in ({"preset": "sad", "intensity": 1.6}, {"preset": "sad", "intensity": -0.1},
                {"preset": "sad", "intensity": "strong"},
                {"keyframes": [{"t_s": 0, "preset": "sad"}], "intensity": 0.5}):
        with pytest.raises(ValidationError):
            Style.model_validate(bad)
