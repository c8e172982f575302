"""The landmark JSON: it round-trips, malformed files are refused by file and field, and the
per-take cache is used when current and refilled by the detector when not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from training.capture.format import CaptureError
from training.capture.landmarks import Landmarks, cached_landmarks, load_landmarks, save_landmarks


def _marks(n: int = 4, p: int = 5) -> Landmarks:
    pts = np.random.default_rng(0).uniform(0, 96, (n, p, 2)).astype(np.float32)
    score = np.full(n, 0.9, np.float32)
    pts[2], score[2] = np.nan, 0.0  # no face in frame 2
    return Landmarks(pts, score, "test-5", "unit test", (96, 96))


def test_landmarks_round_trip_with_a_frame_without_a_face(tmp_path) -> None:
    save_landmarks(tmp_path / "cam0.json", _marks())
    back = load_landmarks(tmp_path / "cam0.json")
    assert back.scheme == "test-5" and back.image_size == (96, 96)
    assert np.allclose(back.points[[0, 1, 3]], _marks().points[[0, 1, 3]], atol=1e-3)
    assert np.isnan(back.points[2]).all() and list(back.found) == [True, True, False, True]
    assert json.loads((tmp_path / "cam0.json").read_text())["frames"][2] is None


@pytest.mark.parametrize(("change", "match"), [
    (lambda d: d["frames"][0]["points"].pop(), r"frames.0.points has 4 points, n_points is 5"),
    (lambda d: d["frames"][1].__setitem__("score", 1.5), r"frames.1.*score"),
    (lambda d: d.__setitem__("format", "other"), r"format"),
    (lambda d: d["frames"][0]["points"][0].__setitem__(0, float("nan")), r"frames.0.points.0.0"),
    (lambda d: d.__setitem__("image_size", [96]), r"image_size"),
])  # fmt: skip
def test_a_malformed_landmark_file_is_refused_by_field(tmp_path, change, match) -> None:
    data = _marks().to_json()
    change(data)
    (tmp_path / "cam0.json").write_text(json.dumps(data))
    with pytest.raises(CaptureError, match=match) as err:
        load_landmarks(tmp_path / "cam0.json")
    assert err.value.path.endswith("cam0.json")


class CountingDetector:
    name, scheme = "counting", "test-5"

    def __init__(self) -> None:
        self.calls = 0

    def detect(self, frames: np.ndarray) -> Landmarks:
        self.calls += 1
        m = _marks(len(frames))
        return Landmarks(m.points, m.score, self.scheme, self.name, (96, 96))


def test_the_cache_is_filled_once_and_then_used(tmp_path) -> None:
    det, frames = CountingDetector(), lambda: np.zeros((4, 96, 96, 3), np.uint8)
    first = cached_landmarks(tmp_path, "cam0", frames, det, 4, (96, 96))
    again = cached_landmarks(tmp_path, "cam0", frames, det, 4, (96, 96))
    assert det.calls == 1 and np.array_equal(first.found, again.found)
    five = lambda: np.zeros((5, 96, 96, 3), np.uint8)  # noqa: E731
    cached_landmarks(tmp_path, "cam0", five, det, 5, (96, 96))  # the take changed: refilled
    assert det.calls == 2
    with pytest.raises(CaptureError, match="detected on"):
        cached_landmarks(tmp_path, "cam0", five, det, 5, (128, 128))
