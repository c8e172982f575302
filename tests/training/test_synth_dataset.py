"""The synthetic capture dataset end to end: build the tiny preset, load it, check it."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image, ImageFilter

from training.data.build import build_dataset, get_config
from training.data.dataset import CaptureDataset, DatasetError
from training.evaluate.hidden import load_hidden_styles

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "tiny"
    manifest = build_dataset(get_config("tiny"), root, progress=False)
    return root, manifest


def test_manifest_and_loader(tiny, head) -> None:
    root, manifest = tiny
    ds = CaptureDataset(root, verify=True)
    assert ds.take_names == ["take1"] and ds.fps == 25 and ds.size == 96
    assert list(ds.cameras) == ["cam1", "cam2"]
    t = ds.take("take1")
    n = 75
    assert t.n_frames == n
    assert t.pose.shape == (n, 6) and t.b.shape == (n, 6) and t.gaze.shape == (n, 2)
    assert t.w.shape == (n, len(head.expression_names)) and t.w.dtype == np.float32
    assert t.visemes.shape == (n,) and t.visemes.min() >= 0 and t.visemes.max() < 15
    x, y, w, h = head.mouth_rect.pixels(*head.atlas_size)
    assert t.mouth.shape == (n, h, w, 3) and t.mouth.dtype == np.uint8
    x, y, w, h = head.eyes_rect.pixels(*head.atlas_size)
    assert t.eyes.shape == (n, h, w, 3)
    for cam in ds.cameras:
        frames = t.frames(cam)
        assert frames.shape == (n, 96, 96, 3) and frames.dtype == np.uint8
        masks = t.masks(cam)
        assert masks.shape == (n, 96, 96) and masks.dtype == bool
        assert 0.05 < masks.mean() < 0.8
        assert ds.background(cam).shape == (96, 96, 3)
    np.testing.assert_allclose(t.b, head.expression_to_b(t.w), atol=1e-5)
    assert t.phonemes[-1].end_s == pytest.approx(n / 25, abs=1e-6)
    train, val = ds.split()
    assert val == [("take1", slice(0, 25))] and train == [("take1", slice(25, n))]


def test_background_outside_the_mask(tiny) -> None:
    """Away from the head and its shadow, a captured frame is the clean plate."""
    root, _ = tiny
    ds = CaptureDataset(root)
    t = ds.take("take1")
    for cam in ds.cameras:
        frame, mask, plate = np.asarray(t.frames(cam)[10]), t.masks(cam, 10), ds.background(cam)
        # More than 16 px from the head: beyond its soft shadow and hair fuzz.
        grown = Image.fromarray(mask.astype(np.uint8) * 255).filter(ImageFilter.MaxFilter(33))
        far = np.asarray(grown) == 0
        assert far.sum() > 300
        assert np.abs(frame[far].astype(int) - plate[far].astype(int)).max() <= 2


def test_same_seed_same_bytes(tiny, tmp_path) -> None:
    root, manifest = tiny
    again = build_dataset(get_config("tiny"), tmp_path / "again", progress=False)
    assert again["files"] == manifest["files"]
    a, b = load_hidden_styles(root, "take1"), load_hidden_styles(tmp_path / "again", "take1")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    other = build_dataset(get_config("tiny", seed=1), tmp_path / "other", progress=False)
    assert other["files"]["takes/take1/params.npz"] != manifest["files"]["takes/take1/params.npz"]


def test_hidden_labels_apart_and_not_needed(tiny, tmp_path) -> None:
    root, manifest = tiny
    assert not any(rel.startswith("hidden") for rel in manifest["files"])
    hidden = load_hidden_styles(root, "take1")
    assert hidden["labels"].shape == (75,) and hidden["intensity"].shape == (75,)
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    shutil.rmtree(copy / "hidden")
    ds = CaptureDataset(copy, verify=True)  # trainers never need the hidden folder
    assert ds.take("take1").n_frames == 75


def test_verify_catches_a_changed_file(tiny, tmp_path) -> None:
    root, _ = tiny
    copy = tmp_path / "bad"
    shutil.copytree(root, copy)
    eyes = copy / "takes" / "take1" / "eyes.npy"
    data = bytearray(eyes.read_bytes())
    data[-1] ^= 0xFF
    eyes.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="eyes.npy does not match its sha256"):
        CaptureDataset(copy, verify=True)


def test_refuses_a_non_empty_output(tiny) -> None:
    root, _ = tiny
    with pytest.raises(DatasetError, match="not empty"):
        build_dataset(get_config("tiny"), root, progress=False)


def test_cli_synth_with_pictures(tmp_path, capsys) -> None:
    from training.cli import main

    out, pics = tmp_path / "ds", tmp_path / "pics"
    assert (
        main(
            [
                "synth",
                "--config",
                "tiny",
                "--out",
                str(out),
                "--pictures",
                str(pics),
                "--no-progress",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "1 takes, 75 frames, 2 cameras at 96 px" in text
    assert (pics / "contact_sheet.jpg").stat().st_size > 1000
    assert (pics / "style_timeline.png").stat().st_size > 1000


def test_style_statistics_table(tiny, capsys) -> None:
    from training.evaluate.style_stats import main, style_statistics

    root, _ = tiny
    stats = style_statistics(root)
    assert stats and sum(row["frames"] for row in stats.values()) == 75
    for row in stats.values():
        assert row["head_energy"] >= 0 and 0 <= row["smile"] <= 1
    assert main([str(root)]) == 0
    assert "head_energy" in capsys.readouterr().out


def test_a_resumed_writer_keeps_only_whole_takes_it_was_told_of(tmp_path) -> None:
    """``DatasetWriter(kept=...)``: the kept takes' files are checked, anything else is refused."""
    from training.data.dataset import DatasetWriter
    from training.head.build import default_camera

    meta = {"size": 8, "mouth_shape": [4, 4], "eyes_shape": [2, 4]}
    cams, plates = {"cam1": default_camera(8)}, {"cam1": np.zeros((8, 8, 3), np.uint8)}
    root = tmp_path / "ds"

    def write_take(writer, name, n=3):
        tw = writer.begin_take(name, n)
        z = np.zeros((n, 6), np.float32)
        tw.write_params(pose=z, b=z, w=np.zeros((n, 0)), gaze=np.zeros((n, 2)),
                        visemes=np.zeros(n, np.int64), sentences=["hi"], phonemes=[])
        tw.flush()

    write_take(DatasetWriter(root, meta, cams, plates), "take1")
    (root / "cameras.json").unlink()  # what a resuming stage deletes first
    shutil.rmtree(root / "backgrounds")
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(root, meta, cams, plates)  # not told of take1
    writer = DatasetWriter(root, meta, cams, plates, kept=("take1",))
    writer.adopt_take("take1", 3)
    write_take(writer, "take2")
    manifest = writer.finish()
    assert [t["name"] for t in manifest["takes"]] == ["take1", "take2"]
    assert "takes/take1/mouth.npy" in manifest["files"]
    with pytest.raises(DatasetError, match="has 3 frames, the take has 4; delete"):
        writer.adopt_take("take1", 4)
    (root / "takes" / "take2" / "eyes.npy").unlink()
    with pytest.raises(DatasetError, match="take2/eyes.npy is missing; delete"):
        writer.adopt_take("take2", 3)
