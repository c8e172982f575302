"""The capture folder: the synthetic shoot writes one, the reader takes it, and refuses bad ones."""

from __future__ import annotations

import json
import shutil
import wave
from pathlib import Path

import numpy as np
import pytest

from training.capture.format import CaptureError, CaptureFolder
from training.capture.synth import TAKES
from training.evaluate.hidden import HIDDEN_DIR
from training.head.identity import DEV_ACTOR


def _copy(shoot, tmp_path: Path) -> Path:
    dst = tmp_path / "capture"
    shutil.copytree(shoot[0], dst)
    return dst


def test_the_shoot_is_a_capture_folder_with_its_truth_apart(shoot) -> None:
    capture, truth, summary = shoot
    folder = CaptureFolder(capture)
    n = TAKES["tiny"][0]
    assert folder.fps == 25 and set(folder.cameras) == {"cam1", "cam2"}
    take = folder.takes["take1"]
    assert take.n_frames == n and len(take.transcript.split()) >= 4
    with wave.open(str(take.audio)) as w:
        assert abs(w.getnframes() / w.getframerate() - n / 25) < 1e-3
        pcm = np.frombuffer(w.readframes(w.getnframes()), np.int16)
    assert np.abs(pcm).max() > 1000  # it speaks
    frames = take.frames("cam1")
    assert frames.shape == (n, 96, 96, 3) and frames.std() > 10
    assert folder.background("cam1").shape == (96, 96, 3)
    # nothing of the truth is in the capture folder; the truth has it all
    names = {p.name for p in capture.rglob("*")}
    assert not names & {HIDDEN_DIR, "params.npz", "identity.json", "mesh.npz", "mouth.npy"}
    assert (truth / HIDDEN_DIR / "take1.npz").is_file()
    params = np.load(truth / "takes" / "take1" / "params.npz")
    assert params["b"].shape == (n, 6) and params["pose"].shape == (n, 6)
    assert summary["identity"]["seed"] == DEV_ACTOR


def test_the_recorded_calibration_is_a_little_off_the_truth(shoot) -> None:
    capture, truth, _ = shoot
    rec = json.loads((capture / "cameras.json").read_text())["cameras"]
    true = json.loads((truth / "cameras.json").read_text())["cameras"]
    for name in rec:
        r_err = np.asarray(rec[name]["R"]) @ np.asarray(true[name]["R"]).T
        angle = np.degrees(np.arccos(np.clip((np.trace(r_err) - 1) / 2, -1, 1)))
        t_err = np.linalg.norm(np.subtract(rec[name]["t"], true[name]["t"]))
        assert 0.0 < angle < 1.0 and 0.0 < t_err < 0.01
        assert rec[name]["K"] != true[name]["K"]


def test_the_mouth_moves_with_the_sound(shoot) -> None:
    """espeak's timing drives the motion: the jaw opens while the audio is loud."""
    capture, truth, _ = shoot
    with wave.open(str(capture / "takes" / "take1" / "audio.wav")) as w:
        sr = w.getframerate()
        pcm = np.frombuffer(w.readframes(w.getnframes()), np.int16).astype(np.float64)
    hop = sr // 25
    energy = np.array([np.sqrt(np.mean(pcm[i * hop:(i + 1) * hop] ** 2) + 1e-9)
                       for i in range(len(pcm) // hop)])  # fmt: skip
    vis = np.load(truth / "takes" / "take1" / "params.npz")["visemes"][: len(energy)]
    loud = energy > 0.1 * energy.max()
    assert (vis[loud] != 0).mean() > 0.8 and (vis[~loud] == 0).mean() > 0.5


@pytest.mark.parametrize(("breakage", "match"), [
    (lambda d: (d / "cameras.json").unlink(), "cameras.json is missing"),
    (lambda d: (d / "cameras.json").write_text("{"), "cameras.json is not UTF-8 JSON"),
    (lambda d: _edit(d, lambda c: c["cam1"].__setitem__("K", [[1, 0, 0], [0, 1, 0], [0, 0, 2]])),
     r"cameras.json: cameras.cam1.K: K must be"),
    (lambda d: _edit(d, lambda c: c["cam2"].__setitem__("R", (2 * np.eye(3)).tolist())),
     r"cameras.cam2.R: R is not a rotation"),
    (lambda d: _edit(d, lambda c: c["cam1"].__setitem__("dist", [0.1, 0.0, 0.0])),
     r"cameras.cam1.dist: dist has 3 coefficients"),
    (lambda d: _edit(d, lambda c: c["cam1"].__setitem__("image_size", [128, 96])),
     r"cam1.mp4 is 96x96 but cameras.json gives cam1 image_size 128x96"),
    (lambda d: _edit(d, lambda c: c.pop("cam2")), "which cameras.json does not calibrate"),
    (lambda d: _edit(d, lambda c: c.__setitem__("cam9", c["cam1"])), "no video of camera"),
    (lambda d: (d / "takes" / "take1" / "transcript.txt").unlink(), "transcript.txt is missing"),
    (lambda d: (d / "takes" / "take1" / "transcript.txt").write_bytes(b"\xff\xfe"),
     "not UTF-8 text"),
    (lambda d: (d / "takes" / "take1" / "audio.wav").unlink(), "needs one audio file"),
    (lambda d: (d / "takes" / "take1" / "cam2.mp4").write_bytes(b"not a video"),
     "cam2.mp4 is not a video PyAV can read"),
    (lambda d: (d / "capture.json").write_text('{"fps": 0}'), r"capture.json: fps: "),
    (lambda d: shutil.rmtree(d / "takes"), "holds no take directories"),
])  # fmt: skip
def test_a_bad_capture_folder_is_refused_naming_the_file_and_field(shoot, tmp_path, breakage,
                                                                   match) -> None:  # fmt: skip
    d = _copy(shoot, tmp_path)
    breakage(d)
    with pytest.raises(CaptureError, match=match):
        CaptureFolder(d)


def test_cameras_whose_frame_counts_differ_are_refused(shoot, tmp_path) -> None:
    from avatar_runtime.media import write_video

    d = _copy(shoot, tmp_path)
    write_video(d / "takes" / "take1" / "cam2.mp4", np.zeros((10, 96, 96, 4), np.uint8),
                codec="h264", overwrite=True)  # fmt: skip
    with pytest.raises(CaptureError, match="frame counts differ"):
        CaptureFolder(d)


def test_a_webcam_capture_is_the_same_format_with_one_camera(shoot, tmp_path) -> None:
    d = _copy(shoot, tmp_path)
    _edit(d, lambda c: c.pop("cam2"))
    (d / "takes" / "take1" / "cam2.mp4").unlink()
    frames_dir = d / "takes" / "take1" / "cam1"
    frames_dir.mkdir()
    from PIL import Image

    for k in range(3):  # an image sequence instead of a video
        Image.fromarray(np.full((96, 96, 3), 40 * k, np.uint8)).save(frames_dir / f"{k:04d}.png")
    (d / "takes" / "take1" / "cam1.mp4").unlink()
    folder = CaptureFolder(d)
    assert list(folder.cameras) == ["cam1"] and folder.takes["take1"].n_frames == 3
    assert folder.takes["take1"].frames("cam1").shape == (3, 96, 96, 3)


def _edit(root: Path, change) -> None:
    path = root / "cameras.json"
    data = json.loads(path.read_text())
    change(data["cameras"])
    path.write_text(json.dumps(data))



def test_the_default_actor_is_shot_as_a_capture(tmp_path, capsys) -> None:
    """``avatar synth --actor default``: the face of avatars/default, as a capture folder that
    ``avatar build`` can rebuild it from."""
    from dataclasses import replace

    from avatar_runtime.render.head import HeadModel
    from training.capture.synth import synth_capture
    from training.data.build import get_config
    from training.head.build import build_head

    summary = synth_capture(replace(get_config("tiny"), takes=(100,)), None, tmp_path / "c",
                            progress=False)  # fmt: skip
    assert json.loads((tmp_path / "c" / "capture.json").read_text())["name"] == "default"
    truth = Path(summary["truth"])
    assert json.loads((truth / "identity.json").read_text())["seed"] is None
    shot = HeadModel.load_npz(truth / "head" / "mesh.npz")
    np.testing.assert_array_equal(shot.vertices, build_head()[0].vertices)
    CaptureFolder(tmp_path / "c")  # a valid capture folder


@pytest.mark.parametrize("bad", ["-1", "first", "1.5"])
def test_a_bad_actor_is_refused(tmp_path, bad, capsys) -> None:
    from training.cli import main

    assert main(["synth", "--config", "tiny", "--actor", bad, "--out", str(tmp_path / "x")]) != 0
    assert "a seed >= 0 or 'default'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_speech_takes_are_filmed_by_some_cameras_and_their_truth_kept_apart(shoot, tmp_path,
                                                                            capsys) -> None:
    """``avatar synth --speech-takes N --append``: more speech, filmed by the front camera
    alone, beside the takes; the reader takes it, and refuses a bad one by name."""
    from training.cli import main

    d, truth = _copy(shoot, tmp_path), tmp_path / "truth"
    args = ["synth", "--config", "tiny", "--actor", str(DEV_ACTOR), "--out", str(d), "--truth",
            str(truth), "--speech-takes", "1", "--speech-frames", "100", "--append",
            "--no-progress"]  # fmt: skip
    assert main(args) == 0
    folder = CaptureFolder(d)
    assert list(folder.takes) == ["take1"] and list(folder.speech) == ["speech1"]
    speech = folder.speech["speech1"]
    assert speech.cameras == ["cam1"] and speech.n_frames == 100
    assert speech.transcript and speech.transcript != folder.takes["take1"].transcript
    assert speech.frames("cam1").std() > 10
    assert (truth / "speech" / "speech1" / "params.npz").is_file()
    assert (truth / HIDDEN_DIR / "speech1.npz").is_file()
    assert not list((truth / "speech").rglob("*.npy"))  # no texture arrays
    assert main(args) == 0  # a second one, numbered on
    assert list(CaptureFolder(d).speech) == ["speech1", "speech2"]
    assert not (d / ".speech-partial").exists()
    second = CaptureFolder(d).speech["speech2"]
    assert second.transcript != speech.transcript
    shutil.rmtree(d / "speech" / "speech2")  # shot again: the same take (espeak-ng's timing
    assert main(args) == 0                   # varies by a few samples from call to call)
    again = CaptureFolder(d).speech["speech2"]
    assert again.transcript == second.transcript
    assert np.abs(again.frames("cam1").astype(int) - second.frames("cam1")).mean() < 1.0
    assert main([*args[:4], "default", *args[5:]]) != 0
    assert "is not default's capture" in capsys.readouterr().err

    shutil.copy(speech.root / "cam1.mp4", speech.root / "cam9.mp4")
    with pytest.raises(CaptureError, match="cam9.*does not calibrate"):
        CaptureFolder(d)
    (speech.root / "cam9.mp4").unlink()
    (speech.root / "cam1.mp4").rename(tmp_path / "cam1.mp4")
    with pytest.raises(CaptureError, match="speech1 has no video"):
        CaptureFolder(d)
    (tmp_path / "cam1.mp4").rename(speech.root / "cam1.mp4")
    speech.root.rename(speech.root.with_name("take1"))
    with pytest.raises(CaptureError, match="have the names of takes"):
        CaptureFolder(d)


def test_plate_gains_undo_another_sessions_exposure(shoot) -> None:
    """A speech take 10 % brighter in red than its camera's clean plate is brought back."""
    from training.capture.format import CaptureFolder as Folder
    from training.capture.speech_stage import plate_gains

    folder = Folder(shoot[0])
    plate = folder.background("cam1").astype(np.float32)
    frames = np.repeat(plate[None], 30, axis=0) * np.array([1.1, 1.0, 0.95], np.float32)
    frames[:, 30:70, 30:70] = 20.0  # the actor, whose pixels must not count
    gains = plate_gains(np.clip(frames, 0, 255).astype(np.uint8), plate.astype(np.uint8))
    assert gains.shape == (30, 3)
    np.testing.assert_allclose(gains, np.broadcast_to([1 / 1.1, 1.0, 1 / 0.95], (30, 3)),
                               atol=0.02)
