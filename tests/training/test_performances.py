"""Extra performances (``avatar perform``) are encoded exactly as the capture is: with a
dataset's seed, ``perform_params`` gives what ``face_params.encode_takes`` gives for that
dataset's take."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.data.build import get_config
from training.data.dataset import CaptureDataset
from training.face_params import encode_takes, load_params
from training.performances import perform_params, write_performances
from training.train_face import load_face_model

FACE = Path(__file__).resolve().parents[2] / "artifacts" / "face"


def test_a_dataset_seed_reproduces_its_encoded_take(synth_tiny) -> None:
    config = get_config("tiny")
    models = {r: load_face_model(FACE, r)[0] for r in ("mouth", "eyes")}
    encoded = encode_takes(CaptureDataset(synth_tiny), models)
    n = len(encoded["take1"])
    x, vis = perform_params(FACE, (n,), config.seed, progress=False)
    truth = CaptureDataset(synth_tiny)
    np.testing.assert_array_equal(vis["perf1"], next(iter(truth.takes())).visemes)
    np.testing.assert_allclose(x["perf1"], encoded["take1"], atol=1e-4)


def test_the_file_loads_as_training_takes(tmp_path) -> None:
    path = write_performances(tmp_path / "perf.npz", FACE, (60, 40), 7, progress=False)
    extra = load_params(path)
    assert {k: len(v) for k, v in extra.x.items()} == {"perf1": 60, "perf2": 40}
    assert extra.validation == ("", 0) and len(extra.data_hash) == 64
    again = load_params(write_performances(tmp_path / "b.npz", FACE, (60, 40), 7, progress=False))
    assert again.data_hash == extra.data_hash
    np.testing.assert_array_equal(again.x["perf2"], extra.x["perf2"])
