"""The committed animation artifacts (``artifacts/animation``) are what later steps can build on:
they load, export with parity, stream in chunks equal to the whole, hold valid presets, and
reproduce the lip-sync figures that ``scores.md`` reports."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import TypeAdapter

from avatar_runtime.bundle.manifest import Name, StylePreset
from training.animation_infer import MODEL_NAMES, animate, load_animation_models
from training.style_presets import PRESETS_K

ROOT = Path(__file__).resolve().parents[2]
ART = ROOT / "artifacts" / "animation"
FACE = ROOT / "artifacts" / "face"


@pytest.fixture(scope="module")
def models():
    return load_animation_models(ART, "animation")


def test_weights_load_with_their_meta(models) -> None:
    loaded, meta = models
    assert set(loaded) == set(MODEL_NAMES)
    assert meta["weights_dtype"] in ("float16", "float32")
    assert meta["fp16_max_error_std"] <= 0.01 or meta["weights_dtype"] == "float32"
    ablation, ab_meta = load_animation_models(ART, "no_style")
    assert set(ablation) == {"animation_net"} and ab_meta["config"]["use_style"] is False


def test_presets_are_valid_bundle_styles(models) -> None:
    presets = json.loads((ART / "presets.json").read_text())
    assert len(presets) == PRESETS_K
    origin = np.array(presets["neutral"]["centre"])
    for name, preset in presets.items():
        TypeAdapter(Name).validate_python(name)  # a valid bundle style name
        style = StylePreset.model_validate({k: preset[k] for k in ("z_style", "point_2d",
                                                                    "description")})
        assert len(style.z_style) == 128 and style.point_2d is not None, name
        # the shipped vector is the cluster centre pushed from neutral by its gain
        assert 1.0 <= preset["gain"] <= 2.0, name
        np.testing.assert_allclose(style.z_style, origin + preset["gain"] * (
            np.array(preset["centre"]) - origin), atol=1e-5)
    assert (ART / "style_map.jpg").stat().st_size > 10_000


def test_export_and_chunked_streaming_of_the_trained_model(models, tmp_path) -> None:
    from avatar_runtime.animation import Animator
    from avatar_runtime.bundle.onnx_model import OnnxModel
    from exporters.animation import export_animation
    from training.face_params import load_params

    loaded, _ = models
    results = export_animation(loaded, tmp_path)
    assert all(r.max_abs_error <= 1e-4 for _, r in results.values())
    animator = Animator(*(OnnxModel(results[r][0]) for r in
                          ("animation_net", "eyes_prior_decoder", "pose_prior_decoder")))
    assert animator.fields.receptive_field == loaded["animation_net"].receptive_field
    vis = load_params(FACE / "params.npz").visemes["take3"][:237]  # not a multiple of 16
    z = np.array(json.loads((ART / "presets.json").read_text()).popitem()[1]["z_style"],
                 np.float32)
    whole = animator.whole(vis, z)
    np.testing.assert_allclose(whole, animate(loaded, vis, z), atol=1e-4)  # ORT == torch
    streamed = np.concatenate([p for _, p in animator.stream(vis, z, 25)])
    assert np.abs(streamed - whole).max() <= 1e-5


def test_the_reported_lip_sync_figures_come_from_these_weights(models) -> None:
    from training.animation_infer import style_of
    from training.evaluate.animation_eval import LipGeometry, LookupBaseline, lip_sync
    from training.face_params import Z_MOUTH, load_params
    from training.head.build import build_head
    from training.train_face import load_face_model

    loaded, meta = models
    params = load_params(FACE / "params.npz")
    geometry = LipGeometry(build_head()[0], load_face_model(FACE, "mouth")[0],
                           load_face_model(FACE, "eyes")[0])
    lookup = LookupBaseline(params)
    got = lip_sync(params, geometry, {
        "ours": lambda x, v: animate(loaded, v, style_of(loaded, [x])[0])[:, Z_MOUTH],
        "lookup": lambda x, v: lookup(v)})
    reported = meta["eval"]["lip_sync"]
    for name in got:
        assert got[name]["landmark_px"] == pytest.approx(reported[name]["landmark_px"], rel=1e-4)
