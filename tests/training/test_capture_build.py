"""``avatar build --config tiny``: a capture folder to a served bundle, every stage, resumable."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from avatar_runtime.cli import main as avatar
from tests.training.conftest import SPEECH_FRAMES


def test_the_build_goes_through_every_stage_from_the_capture_alone(built):
    from avatar_runtime import load_bundle
    from exporters.capture_build import STAGES
    from training.data.dataset import CaptureDataset

    root, out, truth = built
    state = json.loads((out.with_name("actor1.build") / "state.json").read_text())
    assert list(state["done"]) == list(STAGES)
    assert state["done"]["proof"]["frames"] == state["done"]["proof"]["expected"] > 0
    assert load_bundle(out).manifest.name == "actor1"
    ds = CaptureDataset(out.with_name("actor1.build") / "dataset", verify=True)
    assert ds.manifest["producer"]["tool"] == "avatar build"
    assert ds.manifest["capture"]["visemes"] == "speech aligner"
    take = ds.take("take1")
    true = np.load(truth / "takes" / "take1" / "params.npz")
    # the aligner's visemes of the espeak audio agree with the shoot's own timing
    assert np.mean(take.visemes == true["visemes"]) > 0.8
    assert np.isfinite(take.pose).all() and np.isfinite(take.b).all()
    # the bundle wears the fitted head and the extracted atlas, not the template's
    from avatar_runtime.render.head import HeadModel, load_atlas
    from training.head.build import build_head

    head, atlas = ds.head()
    shipped = HeadModel.load_npz(out / "head" / "mesh.npz")
    assert np.array_equal(shipped.vertices, head.vertices)
    assert np.array_equal(load_atlas(out / "textures" / "atlas.png"), atlas)
    assert not np.array_equal(head.vertices, build_head()[0].vertices)


def test_a_built_bundles_style_encoder_gives_the_trained_encoders_z_style(built):
    """A style from an example (``StyleLibrary``, ``avatar style-from``) on a built bundle: its
    exported style encoder gives a window's z_style as the build's torch encoder does."""
    from avatar_runtime.bundle import Role, load_bundle
    from avatar_runtime.session.named_styles import StyleLibrary
    from exporters.capture_build import training_params
    from training.animation_infer import load_animation_models, style_of

    _, out, _ = built
    work = out.with_name("actor1.build")
    models, _ = load_animation_models(work / "animation")
    x = np.concatenate(list(training_params(work).x.values()))
    with load_bundle(out) as b:
        library = StyleLibrary(b.model(Role.STYLE_ENCODER), set(b.manifest.styles),
                               b.manifest.fps)  # fmt: skip
        for start, frames in ((0, 100), (50, 150), (0, len(x))):
            window = x[start:start + frames]
            got = library.encode(window)
            assert got.shape == (128,) and got.dtype == np.float32
            np.testing.assert_allclose(got, style_of(models, [window])[0], atol=1e-4)


def test_the_speech_takes_train_the_animation_model_beside_the_takes(built, monkeypatch):
    """The speech stage encodes the speech takes (two at once, in two processes) with the build's
    face model; the animation model trains on them and the take; a rerun keeps the encoded
    takes, a changed input redoes them."""
    from exporters.capture_build import BUILD_CONFIGS, training_params
    from training.capture import dataset_stage
    from training.capture.face_mesh import MediaPipeDetector
    from training.capture.speech_stage import speech_params
    from training.face_params import load_params

    root, out, _ = built
    work = out.with_name("actor1.build")
    state = json.loads((work / "state.json").read_text())["done"]
    assert state["speech"]["takes"] == 2 and state["speech"]["frames"] == 2 * SPEECH_FRAMES
    speech = load_params(work / "speech" / "params.npz")
    assert list(speech.x) == ["speech1", "speech2"]
    for x, vis in zip(speech.x.values(), speech.visemes.values(), strict=True):
        assert x.shape == (SPEECH_FRAMES, 518) and np.isfinite(x).all()
        assert x[:, :512].std() > 0.1 and (vis > 0).mean() > 0.3  # it speaks
    assert not np.allclose(speech.x["speech1"], speech.x["speech2"])
    # calibrated onto the takes' encoding by the mirror of take1 through cam1
    from training.capture.speech_stage import calibrate

    mirror = np.load(work / "speech" / "mirror" / "take1@cam1.npz")["x"].astype(np.float32)
    raw = np.load(work / "speech" / "speech1.npz")["x"].astype(np.float32)
    assert mirror.shape == (len(load_params(work / "face" / "params.npz").x["take1"]), 518)
    assert np.allclose(speech.x["speech1"], calibrate(work, {"take1": mirror}).apply(raw),
                       atol=5e-3, rtol=1e-3)  # params.npz holds float16
    from training.capture.format import CaptureError

    with pytest.raises(CaptureError, match="take1: 1 frames in the capture, .* fresh --work"):
        calibrate(work, {"take1": mirror[:1]})  # the capture changed after the dataset stage
    calibration = state["speech"]["calibration"]["cam1"]
    for part, held in calibration["held_out_rmse_std"].items():  # never worse than none
        assert held["calibrated"] <= held["raw"]
        if calibration["lambdas"][part] is None:  # too few frames: the part is kept raw
            assert held["calibrated"] == held["raw"]
    from training.capture.speech_calibration import PARTS

    for part, cols in PARTS.items():  # a part kept raw is left as encoded, the others mapped
        kept = calibration["lambdas"][part] is None
        assert np.allclose(speech.x["speech1"][:, cols], raw[:, cols], atol=5e-3,
                           rtol=1e-3) == kept  # fmt: skip
    trained = training_params(work)
    assert set(trained.x) == {"take1", "speech1", "speech2"}
    assert trained.validation[0] == "take1"
    meta = json.loads((work / "animation-run" / "animation.json").read_text())
    assert meta["data_hash"] == trained.data_hash

    def no_crops(*a, **k):
        raise AssertionError("the encoded speech take was redone")

    monkeypatch.setattr(dataset_stage.Crops, "frame", no_crops)
    every = BUILD_CONFIGS["tiny"].keyframe_every
    again = speech_params(root / "capture", work, keyframe_every=every,
                          detector=MediaPipeDetector(), workers=1)  # fmt: skip
    assert {k: again[k] for k in ("takes", "frames", "fit_rms_px")} == {
        k: state["speech"][k] for k in ("takes", "frames", "fit_rms_px")}
    assert np.array_equal(load_params(work / "speech" / "params.npz").x["speech1"],
                          speech.x["speech1"])  # fmt: skip
    with pytest.raises(AssertionError, match="was redone"):  # another keyframe spacing
        speech_params(root / "capture", work, keyframe_every=every + 1,
                      detector=MediaPipeDetector(), workers=1)  # fmt: skip
    assert not (work / "speech" / "params.npz").exists()  # no stale file is left to train on
    from avatar_runtime.errors import AvatarError

    with pytest.raises(AvatarError, match="params.npz is missing.*2 speech takes"):
        training_params(work)  # nor are the takes left out of training without a word
    monkeypatch.undo()  # the build's own spacing writes it again from the encoded takes
    speech_params(root / "capture", work, keyframe_every=every, detector=MediaPipeDetector(),
                  workers=1)  # fmt: skip
    assert np.array_equal(load_params(work / "speech" / "params.npz").x["speech1"],
                          speech.x["speech1"])  # fmt: skip


def test_a_finished_build_resumes_without_redoing_a_stage(built, capsys):
    root, out, _ = built
    assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                   "--no-progress"]) == 0
    assert capsys.readouterr().out.count("done earlier") == 9


def test_a_build_of_another_config_in_the_same_work_folder_is_refused(built, capsys):
    root, out, _ = built
    assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "cpu",
                   "--no-progress"]) != 0
    assert "another capture or config" in capsys.readouterr().err


def test_a_capture_without_clean_plates_is_refused_by_name(shoot, tmp_path, capsys):
    capture, _, _ = shoot
    shutil.copytree(capture, tmp_path / "capture", ignore=shutil.ignore_patterns("backgrounds"))
    assert avatar(["build", str(tmp_path / "capture"), "--out", str(tmp_path / "a"),
                   "--no-progress"]) != 0
    assert "backgrounds/cam1.png is missing" in capsys.readouterr().err


def test_the_server_serves_the_built_avatar_beside_another(built, tiny_bundle, tmp_path):
    import httpx

    from tests.server.conftest import connect, live_server, new_session, read_until, run

    _, out, _ = built
    bundles = tmp_path / "avatars"
    bundles.mkdir()
    shutil.copytree(out, bundles / "actor1")
    shutil.copytree(tiny_bundle, bundles / "tiny")

    async def go(server):
        async with httpx.AsyncClient(base_url=server.url, timeout=30) as c:
            listed = (await c.get("/v1/avatars")).json()
            ids = {a["id"] for a in listed["avatars"]}
            assert {"actor1", "tiny"} <= ids
            info = await new_session(c, avatar="actor1")
            async with connect(info) as ws:
                await read_until(ws, "ready")
                r = await c.post(f"/v1/sessions/{info['session_id']}/say",
                                 json={"text": "Hello there."})
                assert r.status_code == 200, r.text
                said = r.json()
                _, frames = await read_until(ws, "ended", utterance_id=said["utterance_id"])
            got = [h for h, _ in frames if h["kind"] == 1 and h["utterance_id"] ==
                   said["utterance_id"]]
            assert abs(len(got) - said["frames"]) <= 1

    with live_server(bundles) as server:
        run(go(server))


def test_a_capture_at_another_frame_rate_is_refused_before_any_work(shoot, tmp_path, capsys):
    capture, _, _ = shoot
    shutil.copytree(capture, tmp_path / "capture")
    meta = json.loads((tmp_path / "capture" / "capture.json").read_text())
    (tmp_path / "capture" / "capture.json").write_text(json.dumps(meta | {"fps": 30}))
    assert avatar(["build", str(tmp_path / "capture"), "--out", str(tmp_path / "a"),
                   "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "capture.json: fps is 30" in err and "needs 25" in err
    assert not (tmp_path / "capture" / "takes" / "take1" / "landmarks").exists()


def test_a_take_too_big_to_decode_in_memory_is_refused_by_name(shoot, monkeypatch):
    import os

    from training.capture.dataset_stage import check_capture
    from training.capture.format import CaptureError, CaptureFolder

    capture, _, _ = shoot
    folder = CaptureFolder(capture)
    check_capture(folder)  # this machine holds the tiny shoot
    monkeypatch.setattr(os, "sysconf", lambda name: 1 if name == "SC_PAGE_SIZE" else 2**20)
    with pytest.raises(CaptureError, match="take1: its videos decode to .* split it"):
        check_capture(folder)


def test_an_interrupted_dataset_stage_resumes_after_its_last_whole_take(built, tmp_path,
                                                                        monkeypatch):
    """A stage killed in its second take keeps the first and writes the same takes.

    The capture is the tiny shoot with its take twice (the fit cached for both), so the two takes
    must be alike, and their frames, masks and fit the one-take build's. The per-frame texture
    crops, the stage's slow part, are the static atlas's here, to keep the test short."""
    from dataclasses import asdict

    from exporters.capture_build import BUILD_CONFIGS
    from training.capture import dataset_stage
    from training.capture.face_mesh import MediaPipeDetector
    from training.data.dataset import CaptureDataset

    root, out, _ = built
    clean = CaptureDataset(out.with_name("actor1.build") / "dataset")
    assert [t["name"] for t in clean.manifest["takes"]] == ["take1"]
    capture, work = tmp_path / "capture", tmp_path / "work"
    shutil.copytree(root / "capture", capture)
    shutil.copytree(capture / "takes" / "take1", capture / "takes" / "take2")
    shutil.copytree(out.with_name("actor1.build") / "fit", work / "fit")
    shutil.copy(work / "fit" / "take1.npz", work / "fit" / "take2.npz")
    cfg = BUILD_CONFIGS["tiny"]
    calls = []

    def static_crops(self, fit, views_of, i, n, static, die_after=None):
        calls.append(i)
        if die_after is not None and len(calls) > die_after:
            raise KeyboardInterrupt
        return {r: static[y : y + h, x : x + w, :3] for r, (x, y, w, h) in self.rects.items()}

    def build():
        return dataset_stage.capture_to_dataset(
            capture, tmp_path / "dataset", work, size=cfg.size, keyframe_every=cfg.keyframe_every,
            static_keyframes=2, detector=MediaPipeDetector(),
            config=asdict(cfg), resume=True)

    n_frames = clean.manifest["takes"][0]["n_frames"]
    monkeypatch.setattr(dataset_stage.Crops, "frame",
                        lambda *a: static_crops(*a, die_after=n_frames + 3))
    with pytest.raises(KeyboardInterrupt):
        build()
    kept = tmp_path / "dataset" / "takes" / "take1" / "mouth.npy"
    written = kept.stat().st_mtime_ns
    assert json.loads((work / dataset_stage.DONE_TAKES).read_text())["takes"] == ["take1"]
    monkeypatch.setattr(dataset_stage.Crops, "frame", static_crops)
    calls.clear()
    manifest = build()
    assert calls == list(range(n_frames))  # only the second take was written
    assert kept.stat().st_mtime_ns == written
    assert [t["name"] for t in manifest["takes"]] == ["take1", "take2"]
    files = {take: {k.split("/", 2)[2]: v for k, v in manifest["files"].items()
                    if k.startswith(f"takes/{take}/") and k.endswith(".npy")}
             for take in ("take1", "take2")}  # fmt: skip
    assert len(files["take1"]) == 2 + 2 * len(clean.manifest["cameras"])
    assert files["take1"] == files["take2"]
    # the captured frames and masks are the one-take build's, byte for byte
    real = {k.split("/", 2)[2]: v for k, v in clean.manifest["files"].items()
            if k.startswith(("takes/take1/frames_", "takes/take1/masks_"))}  # fmt: skip
    assert real.items() <= files["take1"].items()
    # and the fit; the aligner's phoneme times differ in their last bits from run to run
    resumed = CaptureDataset(tmp_path / "dataset", verify=True)
    for take in (resumed.take("take1"), resumed.take("take2")):
        assert np.array_equal(take.pose, clean.take("take1").pose)
        assert np.array_equal(take.b, clean.take("take1").b)
        assert np.mean(take.visemes == clean.take("take1").visemes) > 0.95


def test_changed_speech_takes_redo_the_stages_that_need_them(built, monkeypatch, capsys):
    from exporters import capture_build

    root, out, _ = built
    path = out.with_name("actor1.build") / "state.json"
    kept = path.read_text()
    state = json.loads(kept)
    assert state["done"]["speech"]["fingerprint"] == capture_build.speech_fingerprint(
        root / "capture")
    state["done"]["speech"]["fingerprint"] = "another shoot"
    state["done"]["presets"]["names"] = {"style-1": "calm"}
    path.write_text(json.dumps(state))
    ran = []
    for stage in ("speech", "animation", "export", "proof"):
        monkeypatch.setattr(capture_build, f"_{stage}", lambda *a, s=stage: ran.append(s))
    monkeypatch.setattr(capture_build, "build_presets",
                        lambda *a: ran.append(("presets", a[-1])) or {"presets": 2, "names": {}})
    try:
        assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                       "--no-progress"]) == 0
        # the retrained model's clusters are new, so the names given earlier are dropped
        assert ran == ["speech", "animation", ("presets", {}), "export", "proof"]
        printed = capsys.readouterr().out
        assert "speech takes (or how" in printed and printed.count("done earlier") == 4
        assert "names given earlier (style-1=calm) are dropped" in printed
    finally:
        path.write_text(kept)


def test_a_target_runs_only_the_stages_it_needs(built, monkeypatch, capsys):
    from exporters import capture_build

    root, out, _ = built
    path = out.with_name("actor1.build") / "state.json"
    kept = path.read_text()
    state = json.loads(kept)
    for stage in ("face", "speech", "renderer", "export", "proof"):
        del state["done"][stage]
    path.write_text(json.dumps(state))
    ran = []
    for stage in ("face", "speech", "animation", "renderer", "export", "proof"):
        monkeypatch.setattr(capture_build, f"_{stage}", lambda *a, s=stage: ran.append(s))
    try:
        args = ["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                "--no-progress", "--target"]
        assert avatar([*args, "renderer"]) == 0
        assert ran == ["face", "renderer"]  # not the speech stage, which the renderer does not need
        printed = capsys.readouterr().out
        assert "speech: not run (renderer does not need it)" in printed
        assert "build again without --target" in printed
        assert {"face", "renderer"} <= json.loads(path.read_text())["done"].keys()
        assert "speech" not in json.loads(path.read_text())["done"]
        assert avatar([*args, "rendering"]) != 0
        assert "unknown build stage 'rendering'" in capsys.readouterr().err
        assert ran == ["face", "renderer"]
    finally:
        path.write_text(kept)


def test_a_work_folder_another_build_holds_is_refused_by_name(built, capsys):
    import os

    from avatar_runtime.errors import AvatarError
    from exporters.capture_build import hold_work

    root, out, _ = built
    work = out.with_name("actor1.build")
    kept = (work / "state.json").read_text()
    args = ["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
            "--no-progress"]  # fmt: skip
    with hold_work(work):
        assert avatar(args) != 0
        err = capsys.readouterr().err
        assert f"{work} is in use by another build (pid {os.getpid()})" in err
        assert "--work" in err
        with pytest.raises(AvatarError, match="in use by another build"):
            with hold_work(work):
                pass
    assert (work / "state.json").read_text() == kept
    # the lock goes with its holder: the build runs, every stage done earlier
    assert avatar(args) == 0
    assert "[9/9] proof: done earlier" in capsys.readouterr().out
    assert (work / "build.lock").read_text() == ""


def test_presets_are_named_at_build_time_and_the_names_kept(built, capsys):
    """Naming the clusters redoes the presets, the export and the proof alone; ``neutral`` is
    the bundle's default style and the others' origin; a rerun keeps the names."""
    from avatar_runtime import load_bundle

    root, out, _ = built
    work = out.with_name("actor1.build")
    build = ["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
             "--no-progress"]
    before = json.loads((work / "presets" / "presets.json").read_text())
    assert set(load_bundle(out).manifest.styles) == set(before) == {"style-1", "style-2"}
    assert avatar([*build, "--preset-name", "style-2=neutral"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("done earlier") == 6 and "unnamed presets: style-1;" in printed
    manifest = load_bundle(out).manifest
    assert set(manifest.styles) == {"style-1", "neutral"} and manifest.default_style == "neutral"
    assert "named neutral at build time" in manifest.styles["neutral"].description
    named = json.loads((work / "presets" / "presets.json").read_text())
    assert named["neutral"]["cluster"] == 2
    assert named["neutral"]["centre"] == before["style-2"]["centre"]  # the same cluster
    assert "from neutral" in named["style-1"]["description"]  # pushed from it, not from zero

    assert avatar([*build, "--preset-name", "style-9=happy"]) != 0
    assert "has no preset style-9; its presets are style-1, style-2" in capsys.readouterr().err
    assert avatar(build) == 0  # neither the bundle nor the names were touched
    assert capsys.readouterr().out.count("done earlier") == 9
    assert load_bundle(out).manifest.default_style == "neutral"


@pytest.mark.parametrize("pairs, error", [
    (["style-1"], "write CLUSTER=NAME"),
    (["style-1=Happy"], "a preset name is"),
    (["style-1=a", "style-1=b"], "names style-1 twice"),
    (["style-1=happy", "style-2=happy"], "to two presets"),
])  # fmt: skip
def test_bad_preset_names_are_refused_before_any_work(pairs, error):
    from avatar_runtime.errors import ParameterError
    from exporters.build_presets import parse_preset_names

    with pytest.raises(ParameterError, match=error):
        parse_preset_names(pairs)


def test_a_preset_name_another_preset_keeps_is_refused():
    from avatar_runtime.errors import ParameterError
    from exporters.build_presets import rename_presets

    presets = {f"style-{i}": {"z_style": [0.0], "description": "c"} for i in (1, 2, 3)}
    assert list(rename_presets(presets, {"style-3": "sad"})) == ["style-1", "style-2", "sad"]
    with pytest.raises(ParameterError, match="style-2 would name two presets"):
        rename_presets(presets, {"style-1": "style-2"})
    assert list(rename_presets(presets, {"style-1": "style-2", "style-2": "style-1"})) == [
        "style-2", "style-1", "style-3"]



def test_the_render_pairs_are_calibrated_to_the_served_cameras_colours(built):
    from training.data.colour_gains import frame_ratios
    from training.data.dataset import CaptureDataset
    from training.data.render_pairs import PAIRS_FORMAT, RenderPairs

    _, out, _ = built
    work = out.with_name("actor1.build")
    doc = json.loads((work / "pairs" / "pairs.json").read_text())
    state = json.loads((work / "state.json").read_text())
    ref = doc["colour"]["reference"]
    assert doc["format"] == PAIRS_FORMAT and state["done"]["renderer"]["pairs"] == PAIRS_FORMAT
    rendered = state["done"]["renderer"]  # the best validation's weights, and the last's figures
    assert 1 <= rendered["kept_step"] <= rendered["last"]["step"]
    assert ref == state["done"]["export"]["camera"]  # the camera serving renders from
    ds = CaptureDataset(work / "dataset")
    n = ds.take("take1").n_frames
    pairs = RenderPairs(work / "pairs", ds, [("take1", slice(0, n))], list(ds.cameras))
    spread = {}
    for k, cam in enumerate(ds.cameras):
        rows = np.arange(k * n, (k + 1) * n)
        assert pairs.sources[pairs.locate(int(rows[0]))[0]][4] == cam
        iorig, frames, _ = pairs.get(rows)
        raw = np.asarray(ds.take("take1").frames(cam))
        spread[cam] = (np.log(frame_ratios(iorig, raw)), np.log(frame_ratios(iorig, frames)))
    assert np.array_equal(*spread[ref], equal_nan=True)  # the reference's frames are its own
    for cam in set(ds.cameras) - {ref}:
        before, after = (np.nanmedian(np.abs(s - r))
                         for s, r in zip(spread[cam], spread[ref], strict=True))
        assert after < 0.03 and after < before, (cam, before, after)


@pytest.mark.parametrize(("key", "said"), [
    ("pairs", "render pairs' format changed"),  # a renderer of uncalibrated pairs
    ("kept_step", "best validation weights now"),  # one that shipped its run's last weights
])  # fmt: skip
def test_a_renderer_of_an_older_build_is_made_again(built, monkeypatch, capsys, key, said):
    from exporters import capture_build

    root, out, _ = built
    path = out.with_name("actor1.build") / "state.json"
    kept = path.read_text()
    state = json.loads(kept)
    del state["done"]["renderer"][key]
    path.write_text(json.dumps(state))
    ran = []
    for stage in ("renderer", "export", "proof"):
        monkeypatch.setattr(capture_build, f"_{stage}", lambda *a, s=stage: ran.append(s))
    try:
        assert avatar(["build", str(root / "capture"), "--out", str(out), "--config", "tiny",
                       "--no-progress"]) == 0
        assert ran == ["renderer", "export", "proof"]
        printed = capsys.readouterr().out
        assert said in printed and printed.count("done earlier") == 6
    finally:
        path.write_text(kept)
