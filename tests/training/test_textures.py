"""The synthetic actor's dynamic mouth and eye textures: shapes, neutral, what each weight does."""

from __future__ import annotations

import numpy as np
import pytest

from avatar_runtime.render.head import HeadModel
from training.data.textures import TexturePainter
from training.head import mesh
from training.head import surface as sf


@pytest.fixture(scope="module")
def painter(head: HeadModel, atlas: np.ndarray) -> TexturePainter:
    return TexturePainter(head, atlas)


def _w(head: HeadModel, **weights: float) -> np.ndarray:
    w = np.zeros(len(head.expression_names))
    for name, value in weights.items():
        w[head.expression_names.index(name)] = value
    return w


def _crop(head: HeadModel, atlas: np.ndarray, region: str) -> np.ndarray:
    rect = head.mouth_rect if region == "mouth" else head.eyes_rect
    x, y, w, h = rect.pixels(*head.atlas_size)
    return atlas[y : y + h, x : x + w, :3]


def _band_rows(head: HeadModel, lo: float, hi: float) -> np.ndarray:
    """Rows of the mouth texture whose mouth-band position is in [lo, hi)."""
    _, y, _, h = head.mouth_rect.pixels(*head.atlas_size)
    _, band = mesh.t_of_v((np.arange(y, y + h) + 0.5) / head.atlas_size[1])
    return np.flatnonzero((band >= lo) & (band < hi))


def _eye_columns(head: HeadModel, side: int) -> slice:
    """Columns of the eye texture on one side of the face (+1: the actor's left, +x)."""
    _, _, w, _ = head.eyes_rect.pixels(*head.atlas_size)
    return slice(w // 2, w) if side > 0 else slice(0, w // 2)


def _sclera(eyes: np.ndarray) -> np.ndarray:
    return eyes[..., :3].min(-1) > 215


def _iris(eyes: np.ndarray) -> np.ndarray:
    rgb = eyes[..., :3].astype(int)
    return (rgb[..., 2] > rgb[..., 0] + 25) & (rgb[..., 2] > 70)


def _lum(img: np.ndarray) -> np.ndarray:
    return img[..., :3].astype(float).mean(-1)


def test_shapes_are_the_atlas_rectangles(painter: TexturePainter, head: HeadModel) -> None:
    for region, rect in (("mouth", head.mouth_rect), ("eyes", head.eyes_rect)):
        _, _, w, h = rect.pixels(*head.atlas_size)
        assert getattr(painter, f"{region}_shape") == (h, w)
    mouth, eyes = painter.paint(_w(head, jaw_open=0.5), np.array([0.1, 0.0]))
    assert mouth.shape == painter.mouth_shape + (4,) and mouth.dtype == np.uint8
    assert eyes.shape == painter.eyes_shape + (4,) and eyes.dtype == np.uint8
    assert (mouth[..., 3] == 255).all() and (eyes[..., 3] == 255).all()


def test_neutral_is_the_static_atlas(painter: TexturePainter, head, atlas) -> None:
    mouth, eyes = painter.paint(_w(head), np.zeros(2))
    np.testing.assert_array_equal(mouth[..., :3], _crop(head, atlas, "mouth"))
    np.testing.assert_array_equal(eyes[..., :3], _crop(head, atlas, "eyes"))
    # A vanishing gaze goes through the repaint: still the atlas, to a grey level.
    _, eyes = painter.paint(_w(head), np.array([1e-9, 0.0]))
    assert np.abs(eyes[..., :3].astype(int) - _crop(head, atlas, "eyes")).max() <= 1


def test_batch_equals_single_frames_and_is_deterministic(painter, head) -> None:
    rng = np.random.default_rng(0)
    w = np.clip(rng.normal(0.2, 0.3, (3, len(head.expression_names))), 0, 1)
    gaze = rng.uniform(-0.3, 0.3, (3, 2))
    mouths, eyes = painter.paint_batch(w, gaze)
    assert mouths.shape == (3,) + painter.mouth_shape + (4,)
    for i in range(3):
        m, e = painter.paint(w[i], gaze[i])
        np.testing.assert_array_equal(mouths[i], m)
        np.testing.assert_array_equal(eyes[i], e)
    again = painter.paint_batch(w, gaze)
    assert again[0].tobytes() == mouths.tobytes() and again[1].tobytes() == eyes.tobytes()


@pytest.mark.parametrize(("name", "side"), [("blink_l", 1), ("blink_r", -1)])
def test_blink_closes_one_eye(painter, head, name: str, side: int) -> None:
    _, open_ = painter.paint(_w(head), np.zeros(2))
    _, half = painter.paint(_w(head, **{name: 0.5}), np.zeros(2))
    _, shut = painter.paint(_w(head, **{name: 1.0}), np.zeros(2))
    this, other = _eye_columns(head, side), _eye_columns(head, -side)
    counts = [_sclera(e[:, this]).sum() for e in (open_, half, shut)]
    assert counts[0] > 300 and counts[0] > counts[1] > counts[2] and counts[2] < 0.05 * counts[0]
    np.testing.assert_array_equal(shut[:, other], open_[:, other])


def test_squint_narrows_both_lids(painter, head) -> None:
    _, open_ = painter.paint(_w(head), np.zeros(2))
    _, squint = painter.paint(_w(head, eye_squint_l=1.0), np.zeros(2))
    left = _eye_columns(head, 1)
    assert 0.2 * _sclera(open_[:, left]).sum() < _sclera(squint[:, left]).sum()
    assert _sclera(squint[:, left]).sum() < 0.8 * _sclera(open_[:, left]).sum()


def test_gaze_moves_the_iris(painter, head) -> None:
    def centroid(gaze: tuple[float, float], side: int) -> np.ndarray:
        _, eyes = painter.paint(_w(head), np.array(gaze))
        rows, cols = np.nonzero(_iris(eyes[:, _eye_columns(head, side)]))
        return np.array([rows.mean(), cols.mean()])

    for side in (1, -1):
        still = centroid((0.0, 0.0), side)
        # +yaw looks toward +x, the actor's left: higher atlas columns (u grows with x).
        assert centroid((0.3, 0.0), side)[1] > still[1] + 5
        assert centroid((-0.3, 0.0), side)[1] < still[1] - 5
        assert centroid((0.0, 0.3), side)[0] < still[0] - 1.5  # +pitch looks up: rows above


def test_looking_down_lowers_the_upper_lid(painter, head) -> None:
    x0 = head.eyes_rect.pixels(*head.atlas_size)[0]
    u_eye = mesh.u_of_x_front(np.array([sf.EYE_X]), 0.40)[0] * head.atlas_size[0] - x0

    def lash_row(gaze: tuple[float, float]) -> int:
        _, eyes = painter.paint(_w(head), np.array(gaze))
        column = eyes[60:, int(u_eye) - 3 : int(u_eye) + 4, :3].max(-1).max(-1)  # below the brows
        return 60 + int(np.flatnonzero(column < 60)[0])  # the top of the lash line

    assert lash_row((0.0, -0.35)) > lash_row((0.0, 0.0)) + 2


def test_jaw_open_darkens_the_cavity_and_shows_teeth(painter, head) -> None:
    band = _band_rows(head, 0.0, 1.0)
    dark = []
    for jaw in (0.0, 0.5, 1.0):
        mouth, _ = painter.paint(_w(head, jaw_open=jaw), np.zeros(2))
        dark.append((_lum(mouth[band]) < 35).sum())  # the throat deepens and widens
    assert dark[2] > dark[1] > dark[0] and dark[2] > 1.8 * dark[0]
    closed, _ = painter.paint(_w(head), np.zeros(2))
    opened, _ = painter.paint(_w(head, jaw_open=1.0), np.zeros(2))
    _, _, w, _ = head.mouth_rect.pixels(*head.atlas_size)
    upper = _band_rows(head, 0.44, 0.49)  # what an open mouth shows just behind the upper lip
    bright = lambda img: (img[upper, w // 2 - 40 : w // 2 + 40, :3].min(-1) > 150).mean()  # noqa: E731
    assert bright(opened) > 0.5 and bright(closed) < 0.2


def test_tongue_follows_the_visemes(painter, head) -> None:
    spread, _ = painter.paint(_w(head, jaw_open=0.5, lip_stretch_l=1, lip_stretch_r=1), np.zeros(2))
    rounded, _ = painter.paint(_w(head, jaw_open=0.5, lip_pucker=1.0), np.zeros(2))
    _, _, w, _ = head.mouth_rect.pixels(*head.atlas_size)
    rows = _band_rows(head, 0.52, 0.60)
    rgb = lambda img: img[rows, w // 2 - 30 : w // 2 + 30, :3].astype(float)  # noqa: E731
    pink = lambda img: ((rgb(img)[..., 0] > 110) & (rgb(img)[..., 1] > 50)).mean()  # noqa: E731
    assert pink(spread) > pink(rounded) + 0.2  # "ee" raises the tongue, "oo" pulls it back


def test_lip_press_darkens_the_contact_line(painter, head, atlas) -> None:
    pressed, eyes = painter.paint(_w(head, lip_press=1.0), np.zeros(2))
    np.testing.assert_array_equal(eyes[..., :3], _crop(head, atlas, "eyes"))
    neutral = _crop(head, atlas, "mouth")
    seam = _band_rows(head, 0.0, 1.0)[[0, -1]] + np.array([-1, 1])  # rows just outside the band
    _, _, w, _ = head.mouth_rect.pixels(*head.atlas_size)
    cols = slice(w // 2 - 60, w // 2 + 60)
    assert _lum(pressed[seam, cols]).mean() < _lum(neutral[seam, cols]).mean() - 15


def test_pucker_adds_gloss_and_wrinkles(painter, head, atlas) -> None:
    puckered, _ = painter.paint(_w(head, lip_pucker=1.0), np.zeros(2))
    diff = _lum(puckered) - _lum(_crop(head, atlas, "mouth"))
    assert diff.max() > 25 and diff.min() < -10


def test_brow_raise_adds_forehead_lines(painter, head, atlas) -> None:
    _, raised = painter.paint(_w(head, brow_raise=1.0), np.zeros(2))
    neutral = _crop(head, atlas, "eyes")
    _, y, w, h = head.eyes_rect.pixels(*head.atlas_size)
    forehead = slice(
        0, 14
    )  # the rows above the brows (the rectangle's top is 2.8 cm above the eyes)
    darker = _lum(neutral[forehead]) - _lum(raised[forehead])
    assert (darker > 8).sum() > 200
    eyes_rows = slice(h // 2, h)
    np.testing.assert_array_equal(raised[eyes_rows, ..., :3], neutral[eyes_rows])


def test_brow_lower_adds_frown_lines_between_the_brows(painter, head, atlas) -> None:
    _, frown = painter.paint(_w(head, brow_lower=1.0), np.zeros(2))
    darker = _lum(_crop(head, atlas, "eyes")) - _lum(frown)
    _, _, w, _ = head.eyes_rect.pixels(*head.atlas_size)
    between = darker[:, w // 2 - 25 : w // 2 + 25]
    assert (between > 10).sum() > 30
    rows, _ = np.nonzero(between > 10)
    assert np.ptp(rows) > 15  # vertical lines, not a spot


def test_bad_inputs_are_refused(painter, head, atlas) -> None:
    e = len(head.expression_names)
    with pytest.raises(ValueError, match="must be"):
        painter.paint(np.zeros(e + 1), np.zeros(2))
    with pytest.raises(ValueError, match="must be"):
        painter.paint_batch(np.zeros(e), np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        painter.paint(np.full(e, np.nan), np.zeros(2))
    with pytest.raises(ValueError, match="not the procedural atlas"):
        TexturePainter(head, np.full_like(atlas, 128))


def test_the_tongue_tip_shows_between_the_front_teeth(painter, head) -> None:
    _, _, w, _ = head.mouth_rect.pixels(*head.atlas_size)
    rows = _band_rows(head, 0.50, 0.60)  # the gap between the front teeth
    rgb = lambda img: img[rows, w // 2 - 20 : w // 2 + 20, :3].astype(float)  # noqa: E731
    pink = lambda img: ((rgb(img)[..., 0] > 150) & (rgb(img)[..., 1] < 120)).mean()  # noqa: E731
    open_, _ = painter.paint(_w(head, jaw_open=0.25), np.zeros(2))
    th, _ = painter.paint(_w(head, jaw_open=0.25, tongue_tip=1.0), np.zeros(2))
    pressed, _ = painter.paint(_w(head, jaw_open=0.25, tongue_tip=1.0, lip_press=1.0),
                               np.zeros(2))  # fmt: skip
    assert pink(th) > pink(open_) + 0.3
    assert pink(pressed) < pink(th) - 0.3  # lips over the teeth hide it
