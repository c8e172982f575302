"""The animation evaluation's parts on data with a known answer: style windows from the hidden
timeline, the lookup baseline, the probe, the cluster naming, and merging extra takes."""

from __future__ import annotations

import numpy as np
import pytest

from training.evaluate.animation_eval import (
    WINDOW,
    LookupBaseline,
    majority_labels,
    name_clusters,
    probe_accuracy,
    style_windows,
)
from training.evaluate.hidden import write_hidden_styles
from training.face_params import Z_MOUTH, FaceParams, merge_params

STYLES = ("neutral", "happy", "angry", "sad")


def _params(n: int = 400) -> FaceParams:
    rng = np.random.default_rng(0)
    vis = {t: rng.integers(0, 15, n) for t in ("t1", "t2")}
    x = {t: rng.standard_normal((n, 518)).astype(np.float32) for t in vis}
    return FaceParams(x, vis, ("t1", 100), 25, "hash")


def test_style_windows_stay_inside_one_segment(tmp_path) -> None:
    params = _params()
    labels = np.repeat([0, 1, 2, 3], [60, 150, 30, 160])  # 30 frames: shorter than 2 s
    for take in params.x:
        write_hidden_styles(tmp_path, take, labels=labels, intensity=np.ones(400),
                            styles=STYLES, modulation={})
    windows, styles = style_windows(tmp_path, params)
    assert styles == list(STYLES)
    assert {w.label for w in windows} == {0, 1, 3}  # the 30-frame segment is skipped
    for w in windows:
        assert (labels[w.start:w.stop] == w.label).all() and w.stop - w.start <= WINDOW
    assert len({w.segment for w in windows}) == 6  # three segments in each of two takes
    spans = [(w.take, w.start, w.stop) for w in windows]
    assert (majority_labels(tmp_path, spans) == [w.label for w in windows]).all()


def test_lookup_baseline_learns_the_table_and_its_smoothing() -> None:
    params = _params()
    table = np.random.default_rng(1).standard_normal((15, 256)).astype(np.float32)
    for take, vis in params.visemes.items():
        params.x[take][:, Z_MOUTH] = table[vis]  # mouth = a pure function of the viseme
    lookup = LookupBaseline(params)
    assert lookup.sigma == 0.0  # no smoothing beats any smoothing on unsmoothed targets
    np.testing.assert_allclose(lookup(np.arange(15)), table, atol=1e-5)


def test_probe_finds_a_linear_code_and_not_noise() -> None:
    rng = np.random.default_rng(0)
    labels = np.repeat(np.arange(4), 30)
    groups = np.arange(120) // 3
    centres = rng.standard_normal((4, 16)) * 3.0
    z = centres[labels] + rng.standard_normal((120, 16))
    assert probe_accuracy(z, labels, groups) > 0.9
    assert probe_accuracy(rng.standard_normal((120, 16)), labels, groups) < 0.5


def test_clusters_are_named_by_their_majority_style() -> None:
    assign = np.array([0, 0, 0, 1, 1, 2, 2, 3, 3])
    labels = np.array([2, 2, 1, 2, 2, 0, 0, 3, 3])  # clusters 0 and 1 both look like style 2
    names = name_clusters(assign, labels, list(STYLES))
    assert names == ["angry", "angry_2", "neutral", "sad"]  # cluster 0 holds more angry
    sparse = name_clusters(np.array([0, 0, 2]), np.array([1, 1, 3]), list(STYLES), k=4)
    assert sparse == ["happy", "unnamed_1", "sad", "unnamed_3"]  # no labelled window: no name


def test_merge_params_keeps_the_validation_and_refuses_clashes() -> None:
    base = _params()
    extra = FaceParams({"p1": base.x["t1"]}, {"p1": base.visemes["t1"]}, ("", 0), 25, "other")
    merged = merge_params(base, extra)
    assert set(merged.x) == {"t1", "t2", "p1"} and merged.validation == ("t1", 100)
    assert merged.data_hash not in ("hash", "other")
    with pytest.raises(ValueError, match="in both"):
        merge_params(base, base)
    with pytest.raises(ValueError, match="fps"):
        merge_params(base, FaceParams({}, {}, ("", 0), 30, "x"))
