"""The speech takes' calibration: a ridge map from single-view to multi-view parameters."""

from __future__ import annotations

import numpy as np
import pytest

from training.capture.speech_calibration import PARTS, fit_calibration, mirror_name


def _takes(rng, n_takes=4, frames=400):
    """Multi-view parameters of a few latent factors, and a single-view encoding of them that
    mixes the dimensions, shifts them and adds noise."""
    mix = rng.normal(size=(518, 518)) * 0.05 + np.eye(518) * 0.6
    shift = rng.normal(size=518) * 0.5
    factors = rng.normal(size=(16, 518))
    pairs = []
    for _ in range(n_takes):
        m = rng.normal(size=(frames, 16)) @ factors + rng.normal(size=(frames, 518)) * 0.1
        s = m @ mix + shift + rng.normal(size=(frames, 518)) * 0.3
        pairs.append((s.astype(np.float32), m.astype(np.float32)))
    return pairs


def test_the_map_learnt_on_some_takes_brings_another_onto_the_multi_view_encoding():
    rng = np.random.default_rng(0)
    *train, (s, m) = _takes(rng, 5)
    cal = fit_calibration(train)
    rmse = lambda a: float(np.sqrt(np.mean((a - m) ** 2)))  # noqa: E731
    assert rmse(cal.apply(s)) < 0.5 * rmse(s)
    assert abs(cal.apply(s).mean(0) - m.mean(0)).mean() < 0.1 * abs(s.mean(0) - m.mean(0)).mean()
    for part in PARTS:  # the held-out figures say so too
        assert cal.held_out[part]["calibrated"] < 0.6 * cal.held_out[part]["raw"]


def test_one_take_is_held_out_by_halves_and_bad_pairs_are_refused():
    rng = np.random.default_rng(1)
    (s, m), *_ = _takes(rng, 1, 300)
    cal = fit_calibration([(s, m)])
    assert cal.weights.shape == (519, 518) and set(cal.lambdas) == set(PARTS)
    assert cal.held_out["mouth"]["calibrated"] < cal.held_out["mouth"]["raw"]
    with pytest.raises(ValueError, match="equal shape"):
        fit_calibration([(s[:10], m[:11])])
    with pytest.raises(ValueError, match="too few frames"):
        fit_calibration([(s[:1], m[:1]), (s[1:2], m[1:2])])
    assert mirror_name("take1", ["cam0", "cam1"]) == "take1@cam0+cam1"


def test_a_part_no_map_beats_keeps_the_raw_encoding():
    """Where the single view already is the multi-view encoding, no penalty does better than
    none on held-out takes, so every part is kept as it is."""
    rng = np.random.default_rng(2)
    pairs = [(m, m) for _, m in _takes(rng, 3, 200)]
    cal = fit_calibration(pairs)
    assert cal.lambdas == {part: None for part in PARTS}
    assert np.allclose(cal.apply(pairs[0][0]), pairs[0][0], atol=1e-4)
    assert all(h["calibrated"] == h["raw"] == 0.0 for h in cal.held_out.values())
