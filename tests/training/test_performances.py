"""Extra performances (``avatar perform``) are encoded exactly as the capture is: with the cpu
dataset's seed, the first take comes out as the committed ``params.npz`` has it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.face_params import load_params
from training.performances import perform_params, write_performances

FACE = Path(__file__).resolve().parents[2] / "artifacts" / "face"


def test_the_capture_seed_reproduces_the_committed_parameters() -> None:
    params = load_params(FACE / "params.npz")
    n = len(params.x["take1"])
    x, vis = perform_params(FACE, (n,), 2026, progress=False)  # the cpu dataset's seed
    np.testing.assert_array_equal(vis["perf1"], params.visemes["take1"])
    np.testing.assert_allclose(x["perf1"], params.x["take1"], atol=4e-3)  # fp16 in the file


def test_the_file_loads_as_training_takes(tmp_path) -> None:
    path = write_performances(tmp_path / "perf.npz", FACE, (60, 40), 7, progress=False)
    extra = load_params(path)
    assert {k: len(v) for k, v in extra.x.items()} == {"perf1": 60, "perf2": 40}
    assert extra.validation == ("", 0) and len(extra.data_hash) == 64
    again = load_params(write_performances(tmp_path / "b.npz", FACE, (60, 40), 7, progress=False))
    assert again.data_hash == extra.data_hash
    np.testing.assert_array_equal(again.x["perf2"], extra.x["perf2"])
