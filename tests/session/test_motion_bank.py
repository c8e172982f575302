"""The motion bank: loading, the chain of nearest windows, its grid and determinism."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.animation.chunks import ReceptiveFields
from avatar_runtime.animation.motion import FORMAT, NEAREST, MotionBank
from avatar_runtime.errors import HeadModelError

FIELDS = ReceptiveFields(receptive_field=24)


def _bank(n=6, steps=16) -> MotionBank:
    rng = np.random.default_rng(0)
    return MotionBank(rng.standard_normal((n, 128)).astype(np.float32),
                      rng.standard_normal((n, steps * 4, 128)).astype(np.float32),
                      rng.standard_normal((n, steps, 128)).astype(np.float32), FIELDS)


@pytest.mark.parametrize("frames", [1, 15, 16, 17, 100, 1000])
def test_latents_cover_the_padded_grid(frames) -> None:
    eyes, pose = _bank().latents(np.zeros(128), frames, np.random.default_rng(1))
    tp = FIELDS.padded_length(frames)
    assert eyes.shape == (tp // 4, 128) and pose.shape == (tp // 16, 128)
    assert np.isfinite(eyes).all() and np.isfinite(pose).all()


def test_chain_is_seeded_and_uses_the_nearest_windows() -> None:
    bank = _bank(n=10)
    z = bank.z_style[3] + 0.01
    assert bank.nearest(z)[0] == 3 and len(bank.nearest(z)) == NEAREST
    a = bank.latents(z, 600, np.random.default_rng(5))
    b = bank.latents(z, 600, np.random.default_rng(5))
    np.testing.assert_array_equal(a[1], b[1])
    allowed = {int(i) for i in bank.nearest(z)}
    # every pose step away from the joins is a step of one of the nearest windows
    rows = {int(w) for step in a[1][1:5] for w in np.flatnonzero(
        np.isclose(bank.pose, step).all(axis=2).any(axis=1))}
    assert rows and rows <= allowed


def test_bad_banks_are_refused(tmp_path) -> None:
    with pytest.raises(HeadModelError, match="inconsistent"):
        MotionBank(np.zeros((2, 128)), np.zeros((2, 64, 128)), np.zeros((3, 16, 128)), FIELDS)
    with pytest.raises(HeadModelError, match="non-finite"):
        MotionBank(np.full((1, 128), np.nan), np.zeros((1, 64, 128)), np.zeros((1, 16, 128)),
                   FIELDS)
    path = tmp_path / "bank.npz"
    np.savez(path, format=np.array("other/1"), z_style=np.zeros((1, 128)))
    with pytest.raises(HeadModelError, match=FORMAT):
        MotionBank.load(path, FIELDS)
    path.write_bytes(b"not a zip")
    with pytest.raises(HeadModelError, match="readable"):
        MotionBank.load(path, FIELDS)
