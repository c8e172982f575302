"""The shoot's true mattes, replayed from its truth folder (``training.capture.true_mattes``),
on the tiny shoot of actor 1: they are the frames' foreground, a replay that is not the shoot is
refused, and they are replayed once."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from scipy import ndimage

from training.capture import true_mattes as tm
from training.capture.dataset_stage import estimate_masks
from training.capture.format import CaptureFolder
from training.data.build import get_config
from training.head.identity import DEV_ACTOR

FRAMES = slice(5, 45)


def test_the_replayed_mattes_are_the_foreground_of_the_shot_frames(shoot):
    capture, truth, _ = shoot
    config, actor = tm.shoot_config(truth)
    assert (config.name, config.seed, actor) == ("tiny", get_config("tiny").seed, DEV_ACTOR)
    masks, psnr = tm.replay(truth, capture, config, actor, "take1", FRAMES)
    assert psnr >= tm.MIN_REPLAY_PSNR
    folder = CaptureFolder(capture)
    for cam, true in masks.items():
        assert true.shape == (FRAMES.stop - FRAMES.start, config.size, config.size)
        frames = folder.takes["take1"].frames(cam)[FRAMES]
        est = estimate_masks(frames, folder.background(cam))
        # what differs from the plate lies on the true matte, but for the strands' blur and
        # the shadow the head casts on the plate ...
        near = np.stack([ndimage.binary_dilation(m, iterations=2) for m in true])
        assert (est & near).sum() / est.sum() > 0.95
        # ... and the two agree about the face; a matte of other frames does not
        assert (est & true).sum() / (est | true).sum() > 0.6  # 0.70 when written
        assert (est & near[::-1]).sum() / est.sum() < (est & near).sum() / est.sum()


def test_a_replay_that_is_not_the_shoot_is_refused(shoot):
    capture, truth, _ = shoot
    with pytest.raises(tm.ReplayError, match="is not the shoot of"):
        tm.replay(truth, capture, get_config("tiny", seed=7), DEV_ACTOR, "take1", FRAMES)
    with pytest.raises(tm.ReplayError, match="is not the shoot of"):
        tm.replay(truth, capture, get_config("tiny"), 2, "take1", FRAMES)  # another actor


def test_a_truth_without_its_shoot_record_needs_the_config_named(shoot, tmp_path):
    _, truth, _ = shoot
    old = tmp_path / "truth"
    shutil.copytree(truth, old, ignore=shutil.ignore_patterns("textures", "hidden"))
    (old / tm.SHOOT_FILE).unlink()
    with pytest.raises(FileNotFoundError, match="--synth-config"):
        tm.shoot_config(old)
    config, actor = tm.shoot_config(old, "tiny")
    # the identity says whose shoot it is
    assert (config.name, actor) == ("tiny", json.loads((truth / "identity.json").read_text())
                                    ["seed"])  # fmt: skip


def test_the_mattes_are_cropped_like_the_frames_and_replayed_once(shoot, tmp_path, monkeypatch):
    capture, truth, _ = shoot
    mine = tmp_path / "truth"
    shutil.copytree(truth, mine)

    class Dataset:  # the parts of a CaptureDataset true_mattes reads, at half the shoot's size
        size = get_config("tiny").size // 2
        cameras = {c: None for c in CaptureFolder(capture).cameras}

    found, psnr = tm.true_mattes(mine, capture, Dataset(), [("take1", FRAMES)])
    assert psnr >= tm.MIN_REPLAY_PSNR
    full, _ = tm.replay(truth, capture, *tm.shoot_config(truth), "take1", FRAMES)
    for cam in Dataset.cameras:
        first, masks = found["take1", cam]
        assert first == FRAMES.start and masks.shape == (len(full[cam]), Dataset.size,
                                                         Dataset.size)  # fmt: skip
        # half the size: each pixel is 2 x 2 of the full masks, on at half coverage or more
        cover = full[cam].reshape(len(masks), Dataset.size, 2, Dataset.size, 2).mean((2, 4))
        assert np.mean(masks == (cover >= 0.5)) > 0.98

    def no_replay(*args, **kwargs):
        raise AssertionError("replayed again")

    monkeypatch.setattr(tm, "replay", no_replay)
    again, psnr_again = tm.true_mattes(mine, capture, Dataset(), [("take1", FRAMES)])
    assert psnr_again == psnr
    assert all(np.array_equal(again[k][1], found[k][1]) for k in found)
