"""The default's rebuild between machines (``scripts/rebuild_state.py``,
``benchmarks/eval_build.py --renderer-only``), on the tiny build: what is kept, what a fresh work
folder gets back and when, and that the kept parts finish the bundle without the dataset."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from avatar_runtime.cli import main as avatar
from training.capture.true_mattes import MIN_REPLAY_PSNR
from training.data.dataset import CaptureDataset
from training.data.render_pairs import PAIRS_FORMAT
from training.face_params import load_params

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "scripts"), str(ROOT / "benchmarks")]

import eval_build  # noqa: E402
import rebuild_state  # noqa: E402


def _work(built) -> Path:
    return built[1].with_name("actor1.build")


def test_a_fresh_work_folder_finishes_the_bundle_from_the_kept_stages(built, tmp_path, capsys):
    root, _, _ = built
    saved, work = tmp_path / "saved", tmp_path / "work"
    rebuild_state.save(_work(built), saved)
    # the speech stage's parameters are not kept, only their hash: restore merges them again
    assert not (saved / "speech" / "params.npz").exists()
    want = rebuild_state._speech_hash(_work(built))
    assert want and json.loads((saved / rebuild_state.SPEECH_HASH).read_text()) == want
    assert not list((saved / "dataset-lite").rglob("*.npy"))  # no frames, masks or textures
    assert json.loads((saved / "state.json").read_text())["done"]["dataset"]["lite"]
    assert rebuild_state.restore(work, saved) == 0
    done = json.loads((work / "state.json").read_text())["done"]
    assert list(done) == ["capture", "dataset", "face", "speech", "animation", "presets",
                          "renderer"]  # fmt: skip
    assert rebuild_state._speech_hash(work) == want
    with np.load(_work(built) / "speech" / "params.npz") as a, \
            np.load(work / "speech" / "params.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])
    # the per-take fits and the speech takes' encodings, kept and put back
    for mine, kept in rebuild_state.PER_TAKE.items():
        names = {f.name for f in (_work(built) / mine).glob("*.npz")} - {"params.npz"}
        assert {f.name for f in (saved / kept).glob("*.npz")} == names
        assert {f.name for f in (work / mine).glob("*.npz")} >= names
    assert list((saved / "fit").glob("*.npz")) and list((saved / "speech-encoded").glob("*.npz"))
    capsys.readouterr()
    out = tmp_path / "actor1"
    assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                   "--work", str(work), "--no-progress"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert printed.count("done earlier") == 7 and "[9/9] proof: " in printed
    assert (out / "manifest.json").is_file()


def test_a_kept_speech_stage_missing_an_encoding_runs_again_with_what_needs_it(built, tmp_path,
                                                                              capsys):
    saved, work = tmp_path / "saved", tmp_path / "work"
    rebuild_state.save(_work(built), saved)
    gone = sorted((saved / "speech-encoded").glob("*.npz"))[0]
    gone.unlink()
    capsys.readouterr()
    assert rebuild_state.restore(work, saved) == 0  # nothing waits: they run again
    printed = capsys.readouterr().out
    assert "the kept speech stage is not put back, as 1 of the" in printed
    assert gone.stem in printed and "they need the speech stage" in printed
    assert "the kept animation stage needs speech, which runs again" in printed
    done = json.loads((work / "state.json").read_text())["done"]
    assert {"face", "renderer"} <= done.keys()
    assert not {"speech", "animation", "presets"} & done.keys()
    assert not (work / "speech" / "params.npz").exists() and not (work / "animation").exists()
    # kept encodings of other parameters than the kept stage's: not put back either
    shutil.rmtree(work)
    shutil.copy2(_work(built) / "speech" / gone.name, gone)
    (saved / rebuild_state.SPEECH_HASH).write_text(json.dumps("of other encodings"))
    assert rebuild_state.restore(work, saved) == 0
    assert "merge into other parameters" in capsys.readouterr().out
    assert not (work / "speech" / "params.npz").exists()
    assert "speech" not in json.loads((work / "state.json").read_text())["done"]


def test_a_kept_face_waits_for_the_dataset_it_was_trained_on(built, tmp_path, capsys):
    built_work = _work(built)
    saved, work = tmp_path / "saved", tmp_path / "work"
    state = json.loads((built_work / "state.json").read_text())
    copy = tmp_path / "unfinished"
    for part in ("face", "dataset"):
        shutil.copytree(built_work / part, copy / part)
    done = {k: state["done"][k] for k in ("capture", "dataset", "face")}
    (copy / "state.json").write_text(json.dumps({**state, "done": done}))
    rebuild_state.save(copy, saved)  # no renderer yet: the dataset is not kept
    assert not (saved / "dataset-lite").exists()
    assert rebuild_state.restore(work, saved) == 3  # the dataset stage runs first
    assert json.loads((work / "state.json").read_text())["done"] == {}
    assert not (work / "face").exists()
    # the dataset stage made other bytes, which the face model reads otherwise: not put back
    shutil.copytree(built_work / "dataset", work / "dataset")
    not_done = {**state, "done": {k: state["done"][k] for k in ("capture", "dataset")}}
    (work / "state.json").write_text(json.dumps(not_done))
    manifest = work / "dataset" / "dataset.json"
    doc = json.loads(manifest.read_text())
    doc["files"] = {**doc["files"], "other.npy": {"size": 1, "sha256": "0"}}
    manifest.write_text(json.dumps(doc))
    textures = sorted((work / "dataset" / "takes").glob("*/mouth.npy"))
    for path in textures:  # a negative of the mouth
        np.save(path, 255 - np.load(path))
    capsys.readouterr()
    assert rebuild_state.restore(work, saved) == 0
    printed = capsys.readouterr().out
    assert "trained on another dataset, and re-encodes this one" in printed
    assert "face" not in json.loads((work / "state.json").read_text())["done"]
    assert not (work / "face").exists()
    # other bytes the face reads as the kept encoding (as another CPU kind's): re-encoded
    for path in textures:
        shutil.copy2(built_work / "dataset" / path.relative_to(work / "dataset"), path)
    assert rebuild_state.restore(work, saved) == 0
    assert "restored the face stage from" in capsys.readouterr().out
    assert "face" in json.loads((work / "state.json").read_text())["done"]
    note = json.loads((work / rebuild_state.REENCODED_FILE).read_text())
    ours = CaptureDataset(work / "dataset").content_hash
    assert note["encoded_from"] == ours != note["trained_on"] and note["rms_sd"] < 1e-3
    assert load_params(work / "face" / "params.npz").data_hash == ours
    kept = load_params(saved / "face" / "params.npz")
    assert kept.data_hash == note["kept_encoded_from"] == note["trained_on"]
    # an unfinished renderer run of the kept parameters' dataset resumes on this one
    run = work / "renderer-run"
    run.mkdir()
    (run / "last.json").write_text(json.dumps({"data_hash": kept.data_hash, "step": 500}))
    (run / "best.json").write_text(json.dumps({"data_hash": "of another dataset"}))
    capsys.readouterr()
    rebuild_state._rehash_renderer_run(work, saved)
    printed = capsys.readouterr().out
    last = json.loads((run / "last.json").read_text())
    assert last == {"data_hash": ours, "step": 500, "resumed_on": [kept.data_hash]}
    assert json.loads((run / "best.json").read_text())["data_hash"] == "of another dataset"
    assert "best checkpoint was trained on another dataset than the kept face's" in printed
    shutil.rmtree(run)
    # the same bytes: put back as kept
    shutil.rmtree(work / "face")
    (work / "state.json").write_text(json.dumps(not_done))
    shutil.copy2(built_work / "dataset" / "dataset.json", manifest)
    assert rebuild_state.restore(work, saved) == 0
    assert "face" in json.loads((work / "state.json").read_text())["done"]
    assert (work / "face" / "mouth.json").is_file()
    assert not (work / rebuild_state.REENCODED_FILE).exists()


def test_the_renderer_figures_are_kept_for_a_machine_without_the_dataset(built, tmp_path,
                                                                         capsys):
    work = tmp_path / "work"
    for part in ("dataset", "pairs", "renderer"):
        shutil.copytree(_work(built) / part, work / part)
    root, _, truth = built
    args = ["--work", str(work), "--truth", str(truth), "--capture", str(root / "capture"),
            "--renderer-only"]  # fmt: skip
    assert eval_build.main(args) == 0
    kept = json.loads((work / "renderer" / eval_build.RENDERER_FIGURES).read_text())
    assert {"ours", "raster"} <= kept["figures"].keys()
    assert kept["figures"]["ours"]["psnr"] > 0
    # the matte against the build's estimated masks and against the shoot's true mattes
    assert kept["replay_psnr"] >= MIN_REPLAY_PSNR
    for figures in (kept["figures"]["ours"], kept["figures"]["raster"]):
        assert 0 < figures["iou"] <= 1 and 0 < figures["iou_true"] <= 1
    shutil.rmtree(work / "pairs")  # as on a fresh machine that restored the renderer stage
    capsys.readouterr()
    assert eval_build.main(args) == 0
    assert "kept in" in capsys.readouterr().out
    assert eval_build.renderer_figures(work) == kept["figures"]
    kept["weights_sha256"] = "of other weights"
    (work / "renderer" / eval_build.RENDERER_FIGURES).write_text(json.dumps(kept))
    with pytest.raises(SystemExit, match="pairs is missing"):
        eval_build.renderer_figures(work)


def test_a_kept_renderer_of_older_render_pairs_is_not_put_back(built, tmp_path, capsys):
    saved, work = tmp_path / "saved", tmp_path / "work"
    rebuild_state.save(_work(built), saved)
    path = saved / "state.json"
    kept = json.loads(path.read_text())
    assert kept["done"]["renderer"]["pairs"] == PAIRS_FORMAT
    del kept["done"]["renderer"]["pairs"]  # as one kept before the colour calibration
    path.write_text(json.dumps(kept))
    capsys.readouterr()
    # the renderer trains again on the dataset's frames: the dataset is made again, not restored
    assert rebuild_state.restore(work, saved) == 3
    assert "render pairs' format changed" in capsys.readouterr().out
    assert json.loads((work / "state.json").read_text())["done"] == {}
    assert not (work / "dataset").exists()
    shutil.copytree(_work(built) / "dataset", work / "dataset")
    state = json.loads((_work(built) / "state.json").read_text())
    (work / "state.json").write_text(json.dumps({**state, "done": {
        k: state["done"][k] for k in ("capture", "dataset")}}))  # fmt: skip
    assert rebuild_state.restore(work, saved) == 0
    done = json.loads((work / "state.json").read_text())["done"]
    assert "renderer" not in done and {"face", "speech", "animation", "presets"} <= done.keys()


def test_a_renderer_training_again_on_new_render_pairs_is_kept_as_unfinished(built, tmp_path):
    work, saved = tmp_path / "work", tmp_path / "saved"
    shutil.copytree(_work(built), work, ignore=shutil.ignore_patterns("pairs", "*.npy"))
    (work / "renderer-run").mkdir(exist_ok=True)
    (work / "renderer-run" / "last.json").write_text("{}")  # the new run's checkpoint
    path = work / "state.json"
    state = json.loads(path.read_text())
    del state["done"]["renderer"]["pairs"]  # the old renderer, still listed as done
    path.write_text(json.dumps(state))
    rebuild_state.save(work, saved)
    kept = json.loads((saved / "state.json").read_text())["done"]
    assert "renderer" not in kept and "lite" not in kept.get("dataset", {})
    assert not (saved / "renderer").exists() and not (saved / "dataset-lite").exists()
    assert (saved / "renderer-run" / "last.json").is_file()


def test_a_work_folder_a_build_holds_is_not_restored_into(built, tmp_path):
    from avatar_runtime.errors import AvatarError
    from exporters.capture_build import hold_work

    saved, work = tmp_path / "saved", tmp_path / "work"
    rebuild_state.save(_work(built), saved)
    work.mkdir()
    with hold_work(work):
        with pytest.raises(AvatarError, match="in use by another build"):
            rebuild_state.restore(work, saved)
    assert sorted(p.name for p in work.iterdir()) == ["build.lock"]  # nothing put back
    assert rebuild_state.restore(work, saved) == 0
