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
