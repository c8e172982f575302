"""The style probe that can fail (issue 23): dynamics-only styles, mean and moment matching, and
the evaluation end to end on the committed models."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from training.data.styles import (
    MEAN_CHANNELS,
    NEUTRAL_VALUES,
    STYLE_VALUES,
    STYLES,
    StyleTimeline,
    dynamics_only,
    style_modulation,
)
from training.evaluate.style_dynamics import (
    evaluate_dynamics,
    format_table,
    match_means,
    match_moments,
    windows_of,
)

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"


def _timeline(n: int = 200) -> StyleTimeline:
    labels = np.repeat(np.arange(len(STYLES)), n // len(STYLES)).astype(np.int64)
    return StyleTimeline(labels, np.where(labels > 0, 1.0, 0.0).astype(np.float32))


def test_dynamics_only_styles_keep_every_offset_channel_neutral() -> None:
    table = dynamics_only()
    mod = style_modulation(_timeline(), values=table)
    for channel in MEAN_CHANNELS:
        np.testing.assert_array_equal(mod[channel], np.float32(NEUTRAL_VALUES[channel]))
    full = style_modulation(_timeline())
    for channel in set(NEUTRAL_VALUES) - set(MEAN_CHANNELS):
        np.testing.assert_array_equal(mod[channel], full[channel])  # the dynamics are kept
    assert any(np.ptp(mod[c]) > 0 for c in ("articulation", "rate", "head_amp"))
    # the default table is what it was
    assert style_modulation(_timeline(), values=STYLE_VALUES)["smile"].tobytes() == \
        full["smile"].tobytes()


def test_a_style_table_must_name_every_style() -> None:
    with pytest.raises(ValueError, match="lacks sad"):
        style_modulation(_timeline(), values={s: {} for s in STYLES[:3]})


def test_matched_windows_share_their_means_and_moments() -> None:
    rng = np.random.default_rng(0)
    w = rng.normal(size=(5, 100, 7)) * rng.uniform(0.5, 3, (5, 1, 7)) + rng.normal(size=(5, 1, 7))
    w[:, :, 3] = 2.0  # a parameter constant in every window stays so
    m = match_means(w)
    np.testing.assert_allclose(m.mean(axis=1), np.broadcast_to(w.mean(axis=(0, 1)), (5, 7)),
                               atol=1e-12)
    np.testing.assert_allclose(m - m.mean(1, keepdims=True), w - w.mean(1, keepdims=True))
    s = match_moments(w)
    np.testing.assert_allclose(s.mean(axis=1), m.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(s.std(axis=1), np.broadcast_to(s.std(axis=1)[0], (5, 7)))
    np.testing.assert_array_equal(s[:, :, 3], 2.0)


def test_windows_cover_each_take_by_half_a_window() -> None:
    xs = [np.zeros((250, 3)), np.ones((100, 3))]
    windows, labels, groups = windows_of(xs, np.array([2, 0]))
    assert windows.shape == (4 + 1, 100, 3)
    assert labels.tolist() == [2, 2, 2, 2, 0] and groups.tolist() == [0, 0, 0, 0, 1]


def test_too_short_takes_are_refused() -> None:
    with pytest.raises(ValueError, match="at least 4 s"):
        evaluate_dynamics(ARTIFACTS / "face", ARTIFACTS / "animation", seconds=3.0, cache=None,
                          progress=False)


def test_the_evaluation_runs_on_the_committed_models(tmp_path) -> None:
    result = evaluate_dynamics(ARTIFACTS / "face", ARTIFACTS / "animation", takes_per_style=3,
                               seconds=6.0, folds=3, untrained_seeds=1, cache=tmp_path,
                               progress=False)
    assert result["takes"] == 12 and result["windows"] == 24 and result["chance"] == 0.25
    for cond in ("mean_matched", "moments_matched", "raw"):
        assert set(result[cond]) == {"trained", "untrained_0", "untrained", "window_std"}
        assert all(0.0 <= v <= 1.0 for v in result[cond].values())
    # the window's spread separates the styles on raw windows, and matching moments takes most
    # of it away (not all: a parameter constant over a window stays constant)
    assert result["raw"]["window_std"] > 1.5 * result["chance"]  # 24 windows: well above chance
    assert result["moments_matched"]["window_std"] < result["raw"]["window_std"]
    assert len(list(tmp_path.glob("takes-*.npz"))) == 1  # the takes are cached
    assert "| trained |" in format_table(result)
