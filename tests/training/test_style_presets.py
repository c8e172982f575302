"""Choosing how many presets: the silhouette criterion finds the number of styles in windows
that hold that many, and refuses to compare when there are too few windows."""

from __future__ import annotations

import numpy as np
import pytest

from training.style_presets import choose_k, silhouettes


@pytest.mark.parametrize("styles", [2, 4, 5])
def test_the_silhouette_finds_as_many_clusters_as_there_are_styles(styles):
    rng = np.random.default_rng(styles)
    centres = rng.normal(0, 3, (styles, 128))
    z = np.concatenate([c + rng.normal(0, 1, (30, 128)) for c in centres])
    k, scores = choose_k(z, k_max=6)
    assert k == styles and set(scores) == set(range(2, 7))
    assert all(-1 <= s <= 1 for s in scores.values())


def test_too_few_windows_give_one_preset():
    assert choose_k(np.zeros((2, 128)), k_max=6) == (1, {})
    assert set(silhouettes(np.random.default_rng(0).normal(size=(4, 8)), range(2, 7))) == {2, 3}


@pytest.mark.parametrize(("shown", "gain"), [(0.5, 2.0), (0.8, 1.3), (1.1, 1.0), (0.3, 2.0)])
def test_the_gain_is_the_least_push_at_which_the_model_shows_the_preset(monkeypatch, shown, gain):
    """A model that shows ``shown`` of any style offset it is asked for needs the smallest gain
    g with shown * g >= 1 (capped at 2); a preset at the origin keeps 1."""
    import training.style_presets as sp

    origin = np.full(128, 0.25, np.float32)
    monkeypatch.setattr(sp, "animate", lambda models, v, z: np.asarray(z)[None])
    monkeypatch.setattr(sp, "style_of", lambda models, xs: np.stack(
        [origin + shown * (x[0] - origin) for x in xs]))
    presets = np.stack([origin + np.linspace(-1, 1, 128, dtype=np.float32), origin])
    gains, reach = sp.strength_gains({}, presets, origin, [np.zeros(10, np.int64)] * 2)
    np.testing.assert_allclose(gains, [gain, 1.0])
    np.testing.assert_allclose(reach, [shown, 1.0], rtol=1e-5)


def test_script_visemes_are_windows_of_the_training_takes():
    from pathlib import Path

    from training.face_params import load_params
    from training.style_presets import PRESET_WINDOW, script_visemes

    params = load_params(Path(__file__).resolve().parents[2] / "artifacts" / "face" / "params.npz")
    windows = script_visemes(params, 5)
    assert len(windows) == 5 and all(len(w) == PRESET_WINDOW for w in windows)
    assert all(w.dtype.kind in "iu" and w.max() < 15 for w in windows)


def test_applying_the_strength_twice_changes_nothing(monkeypatch):
    import training.style_presets as sp

    monkeypatch.setattr(sp, "animate", lambda models, v, z: np.asarray(z)[None])
    monkeypatch.setattr(sp, "style_of", lambda models, xs: np.stack([0.8 * x[0] for x in xs]))
    monkeypatch.setattr(sp, "style_to_2d", lambda models, z: z[:, :2] * 10)
    centre = np.linspace(-1, 1, 128).tolist()
    presets = {"a": {"z_style": centre, "point_2d": [0.0, 0.0], "description": "cluster 1"}}
    once = sp.apply_strength({}, presets, [np.zeros(10, np.int64)])
    assert once["a"]["gain"] == 1.3
    np.testing.assert_allclose(once["a"]["centre"], centre, rtol=1e-6)
    np.testing.assert_allclose(once["a"]["z_style"], 1.3 * np.array(centre), rtol=1e-6)
    np.testing.assert_allclose(once["a"]["point_2d"], 13 * np.array(centre[:2]), rtol=1e-6)
    assert once["a"]["description"].startswith("cluster 1 (pushed x1.3 from the zero style")
    assert sp.apply_strength({}, once, [np.zeros(10, np.int64)]) == once
