"""Human articulation of the synthetic actor: the midline gap of the rendered geometry, and
bilabial closures that shut whatever the style."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.visemes import VISEMES
from training.data.articulation import SEAL_FROM, midline_gap, seal_closures
from training.data.motion import perform_take
from training.data.styles import STYLES


def _middles(visemes: np.ndarray, viseme: str) -> np.ndarray:
    """The middle frame of each run of ``viseme``."""
    on = np.r_[False, visemes == VISEMES.index(viseme), False].astype(np.int8)
    starts, ends = np.flatnonzero(np.diff(on) == 1), np.flatnonzero(np.diff(on) == -1)
    return (starts + ends - 1) // 2


def test_the_midline_gap_of_the_rendered_geometry(head) -> None:
    gap = dict(zip(head.expression_names, midline_gap(head), strict=True))
    assert 0.015 < gap["jaw_open"] < 0.03  # metres at full weight
    assert gap["jaw_open"] == max(gap.values())
    assert gap["lip_press"] < 0  # pressing shuts, but PCA-6 keeps little of it
    assert abs(gap["brow_raise"]) < 1e-4 and abs(gap["blink_l"]) < 1e-4


def test_a_head_without_a_split_mouth_is_refused(head) -> None:
    from dataclasses import replace

    flat = replace(head, part=np.zeros_like(head.part))
    with pytest.raises(ValueError, match="midline"):
        midline_gap(flat)


def test_seal_shuts_only_where_the_lips_press(head) -> None:
    names, gap = head.expression_names, midline_gap(head)
    w = np.zeros((3, len(names)))
    col = {n: k for k, n in enumerate(names)}
    w[:, col["jaw_open"]] = 0.3
    w[:, col["smile_l"]] = w[:, col["smile_r"]] = 0.8
    w[:, col["lip_press"]] = [0.0, 0.9, 0.5 * (SEAL_FROM + 0.4)]
    out = seal_closures(w, names, gap)
    np.testing.assert_array_equal(out[0], w[0])  # no press: untouched
    assert abs(out[1] @ gap) < 1e-9  # a full press: shut
    assert 0 < out[2] @ gap < w[2] @ gap  # on the way in: partly
    np.testing.assert_array_equal(np.delete(out, col["jaw_open"], 1),
                                  np.delete(w, col["jaw_open"], 1))  # only the jaw moves


@pytest.mark.parametrize("style", STYLES)
def test_every_style_shuts_its_lips_on_p_b_m(head, style) -> None:
    perf = perform_take(head, TextFrontend(), 500, np.random.default_rng(11),
                        force_style=(style, 1.0))
    gap = perf.w.astype(np.float64) @ midline_gap(head)
    mid = _middles(perf.visemes, "PP")
    assert len(mid) >= 3
    assert np.median(gap[mid]) < 2e-4, gap[mid]  # metres: shut
    vowels = np.isin(perf.visemes, [VISEMES.index(v) for v in ("aa", "E", "oh")])
    assert np.percentile(gap[vowels], 90) > 0.006  # open vowels still open the mouth
