"""The realism check (``training/evaluate/realism.py``; ``benchmarks/eval_realism.py`` is its
command) on a short run: MediaPipe takes the synthetic actor for a face and reads its mouth shut
at /p b m/ and open on vowels; a bundle is measured on the runtime path; frames with no face to
find are figures, not errors."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from training.capture.face_mesh import MediaPipeDetector  # noqa: E402
from training.evaluate import realism as eval_realism  # noqa: E402


@pytest.fixture(scope="module")
def detector() -> MediaPipeDetector:
    return MediaPipeDetector()


def test_closures_are_the_middle_of_each_bilabial_run() -> None:
    v = np.array([0, 1, 1, 1, 10, 1, 0, 1, 1, 0])
    np.testing.assert_array_equal(np.flatnonzero(eval_realism.closures(v)), [2, 5, 7])
    assert not eval_realism.closures(np.zeros(5, int)).any()


def test_the_aperture_is_over_the_eye_corner_width() -> None:
    pts = np.zeros((1, 478, 2))
    pts[0, eval_realism.EYE_R], pts[0, eval_realism.EYE_L] = (10, 50), (110, 50)
    pts[0, eval_realism.UPPER_INNER], pts[0, eval_realism.LOWER_INNER] = (60, 90), (60, 102)
    assert eval_realism.aperture_ratio(pts)[0] == pytest.approx(0.12)


def test_the_actor_is_a_face_that_speaks(detector) -> None:
    frames = eval_realism.actor_frames(4.0, 3, 192, styles=("neutral", "happy"))
    r = eval_realism.summarise(frames, detector)
    assert r["frames"] == 200 and r["detection"] >= 0.95
    assert 0.5 < r["score_mean"] <= 1.0
    assert r["closures"] >= 2
    assert r["closure_median"] < 0.5 * r["aperture_p95"]  # shut on p b m, open on vowels
    assert set(r["by_style"]) == {"neutral", "happy"}


def test_a_bundle_speaks_on_the_runtime_path(detector, tiny_bundle) -> None:
    frames = eval_realism.bundle_frames(tiny_bundle, 0, styles=("neutral", "sad"), sentences=1)
    n = len(frames.rgb)
    assert n > 20 and len(frames.closure) == len(frames.speech) == len(frames.style) == n
    assert frames.rgb.dtype == np.uint8 and frames.speech.any() and not frames.speech.all()
    r = eval_realism.summarise(frames, detector)
    assert r["frames"] == n and 0.0 <= r["detection"] <= 1.0
    assert set(r["by_style"]) == {"neutral", "sad"}


def test_a_face_not_found_is_a_figure_not_a_crash(detector) -> None:
    n = 4
    frames = eval_realism.Frames(np.full((n, 96, 96, 3), 120, np.uint8),
                                 np.array([False, True, False, False]), np.ones(n, bool),
                                 np.array(["neutral"] * n))
    r = eval_realism.summarise(frames, detector)
    assert r["detection"] == 0 and r["closures"] == 0
    assert np.isnan(r["aperture_p95"]) and np.isnan(r["closure_median"])


def test_a_bundle_without_the_styles_is_refused(tiny_bundle) -> None:
    with pytest.raises(SystemExit, match="angry"):
        eval_realism.bundle_frames(tiny_bundle, 0)


def test_the_moments_spread_over_the_sentence_and_one_shuts_the_lips() -> None:
    from avatar_runtime.text.frontend import TextFrontend
    from training.evaluate.realism_pictures import SENTENCE, pick_moments

    phonemes = TextFrontend().run(SENTENCE).phonemes
    spoken = [p for p in phonemes if p.phoneme != "sil"]
    picks = pick_moments(phonemes)
    assert len(picks) == 4 and picks == sorted(picks) and picks[-1] > len(spoken) // 2
    assert any(spoken[i].phoneme in ("P", "B", "M") for i in picks)


def test_the_side_by_side_picture(tiny_bundle, tmp_path) -> None:
    from PIL import Image

    from training.evaluate.realism_pictures import TILE, side_by_side

    out = side_by_side(f"bundle:{tiny_bundle}", "actor", tmp_path / "sbs.jpg",
                       "Maybe we should go.", styles=("neutral", "sad"))
    with Image.open(out) as im:
        assert im.height > 2 * TILE and im.width > 2 * TILE
    with pytest.raises(ValueError, match="bundle:PATH or actor"):
        side_by_side("nonsense", "actor", tmp_path / "x.jpg", styles=("neutral",))
