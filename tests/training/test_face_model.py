"""The face model: b ownership, the VAE's shapes, training (falls, finite, resumes exactly),
checkpoints, the 518-d parameters and the artifacts (issue 5)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from training.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from training.configs import FACE_PRESETS, face_config_from_dict, face_preset, to_dict
from training.data.dataset import CaptureDataset
from training.data.face_frames import RegionFrames, load_region
from training.face_params import (
    N_PARAMS,
    POSE,
    Z_EYES,
    Z_MOUTH,
    encode_takes,
    load_params,
    write_params,
)
from training.models.face_vae import FaceVAE, b_owners, kl_divergence, working_shape
from training.train_face import RegionTrainer, load_face_model, train_face

TINY = FACE_PRESETS["tiny"]
MOUTH, EYES = (168, 352), (144, 448)


def tiny_model(owned=(True, True, True, True, False, True), shape=MOUTH) -> FaceVAE:
    torch.manual_seed(0)
    return FaceVAE(TINY.model, shape, owned)


def fixed_frames(n: int, shape, seed: int = 0) -> RegionFrames:
    # Smooth random images (coarse noise, upsampled): learnable, like real texture crops.
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(n, 3, 3, 5, generator=g)
    smooth = torch.nn.functional.interpolate(coarse, size=shape, mode="bilinear")
    tex = (smooth * 255).round().to(torch.uint8)
    mean = torch.nn.functional.interpolate(coarse.mean(dim=0, keepdim=True), size=MOUTH)[0]
    return RegionFrames(tex, torch.randn(n, 6, generator=g), np.zeros((n, 2), np.int64), mean)


def trainer(tmp_path, config=TINY, region="mouth", frames=None) -> RegionTrainer:
    model = tiny_model()
    frames = frames or fixed_frames(8, model.shape)
    owned = tuple(bool(x) for x in model.b_mask)
    return RegionTrainer(config, region, frames, frames, MOUTH, owned, tmp_path / region, "hash")


def test_b_ownership_splits_the_six_weights(head) -> None:
    owners = b_owners(head)
    mouth, eyes = np.array(owners["mouth"]), np.array(owners["eyes"])
    assert mouth.shape == eyes.shape == (6,)
    assert np.all(mouth ^ eyes), "every weight has exactly one owner"
    # Component 4 is the brow raise/lower one (docs/face.md); the eyes own it and nothing else.
    assert eyes.tolist() == [False, False, False, False, True, False]
    assert abs(head.expr_to_b[head.expression_names.index("brow_raise"), 4]) > 1.0


def test_working_shape_rounds_up_to_the_conv_grid() -> None:
    assert working_shape(MOUTH, 0.5, 4) == (96, 176)
    assert working_shape(EYES, 0.5, 4) == (80, 224)
    assert working_shape((10, 10), 0.1, 3) == (8, 8)


@torch.no_grad()
def test_vae_shapes_and_unowned_weights_are_zero() -> None:
    model = tiny_model().eval()
    tex = torch.rand(3, 3, *model.shape)
    b_hat, tex_hat, mu, logvar = model(tex, torch.randn(3, 6), sample=False)
    assert b_hat.shape == (3, 6) and tex_hat.shape == tex.shape
    assert mu.shape == logvar.shape == (3, 256)
    assert torch.all(b_hat[:, 4] == 0)
    b_full, tex_full = model.decode_full(torch.randn(5, 256) * 3)
    assert b_full.shape == (5, 6) and tex_full.shape == (5, *MOUTH, 3)
    assert float(tex_full.min()) >= 0.0 and float(tex_full.max()) <= 1.0
    assert model.decoder_flops() > 0


def test_kl_is_zero_at_the_prior_and_positive_elsewhere() -> None:
    assert float(kl_divergence(torch.zeros(2, 8), torch.zeros(2, 8))) == 0.0
    assert float(kl_divergence(torch.ones(2, 8), torch.zeros(2, 8))) == pytest.approx(4.0)


def test_losses_fall_on_a_fixed_batch(tmp_path) -> None:
    # One frame, drawn batch-size times: every step sees the same batch.
    config = face_preset("tiny", lr=3e-3, lr_final=1.0, adv_start=0.5)
    frames = fixed_frames(1, tiny_model().shape)
    # A mean far from the frame, so the offset the decoder must learn is large.
    t = trainer(tmp_path, config, frames=replace(frames, mean=1.0 - frames.mean))
    losses = [t.train_step() for _ in range(20)]
    for step in losses:
        assert all(np.isfinite(v) for v in step.values())
    first, last = losses[0], losses[-1]
    assert last["l1"] < 0.8 * first["l1"]
    assert last["b_mse"] < 0.5 * first["b_mse"]
    assert any(s["adv_d"] > 0 for s in losses[10:]), "the discriminator switched on"
    assert all(s["adv_d"] == 0 for s in losses[:10])


def test_checkpoint_roundtrip_and_tamper(tmp_path) -> None:
    weights = {"a": torch.randn(3, 4), "n": torch.arange(3)}
    opt_state = {"state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.ones(2)}},
                 "param_groups": [{"lr": 0.1, "params": [0]}]}
    save_checkpoint(tmp_path, "ck", weights, {"config": {"x": 1}, "step": 7},
                    train_state={"opt": opt_state, "rng": torch.tensor([1, 2], dtype=torch.uint8)})
    w, meta, state = load_checkpoint(tmp_path, "ck", train_state=True)
    assert torch.equal(w["a"], weights["a"]) and torch.equal(w["n"], weights["n"])
    assert meta["step"] == 7 and meta["config"] == {"x": 1} and "git_commit" in meta
    assert state["opt"]["state"][0]["step"].item() == 3.0
    assert state["opt"]["param_groups"] == [{"lr": 0.1, "params": [0]}]
    save_checkpoint(tmp_path, "half", weights, {}, dtype=torch.float16)
    assert load_checkpoint(tmp_path, "half")[0]["a"].dtype == torch.float16
    (tmp_path / "ck.safetensors").write_bytes((tmp_path / "half.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(tmp_path, "ck")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path, "missing")
    with pytest.raises(CheckpointError, match="cannot resume"):
        load_checkpoint(tmp_path, "half", train_state=True)


def test_config_roundtrip_refuses_unknown_fields() -> None:
    for preset in FACE_PRESETS.values():
        data = json.loads(json.dumps(to_dict(preset)))
        assert face_config_from_dict(data) == preset
    data = to_dict(TINY)
    data["model"]["depth"] = 3
    with pytest.raises(ValueError, match="depth"):
        face_config_from_dict(data)
    with pytest.raises(KeyError, match="paper, cpu, tiny"):
        face_preset("huge")


def test_resume_continues_exactly(tmp_path) -> None:
    config = face_preset("tiny", steps=6, checkpoint_every=3, log_every=3, adv_start=0.3)
    straight = trainer(tmp_path / "a", config)
    straight.run(progress=False)
    first = trainer(tmp_path / "b", face_preset("tiny", steps=6, checkpoint_every=3, log_every=3,
                                                adv_start=0.3))
    # Stop after the first checkpoint, as a killed run would.
    while first.step < 3:
        first.train_step()
    first.save(first.validate())
    again = trainer(tmp_path / "b", config)
    assert again.resume() and again.step == 3
    again.run(progress=False)
    for k, v in straight.model.state_dict().items():
        torch.testing.assert_close(again.model.state_dict()[k], v, rtol=0, atol=0)
    assert (tmp_path / "b" / "mouth" / "losses.png").is_file()
    chatty = trainer(tmp_path / "b", replace(config, log_every=1, checkpoint_every=1))
    assert chatty.resume() and chatty.step == 6
    other = trainer(tmp_path / "b", replace(config, lr=1.0))
    with pytest.raises(ValueError, match="differs in lr"):
        other.resume()


@pytest.mark.gl
def test_tiny_preset_trains_two_steps_on_the_dataset(synth_tiny, head, tmp_path) -> None:
    results = train_face(synth_tiny, tmp_path, face_preset("tiny", steps=2), head=head,
                         progress=False)
    assert set(results) == {"mouth", "eyes"}
    for region, metrics in results.items():
        assert np.isfinite(metrics["l1"]) and np.isfinite(metrics["b_rmse"])
        model, meta = load_face_model(tmp_path / region)
        assert meta["step"] == 2 and meta["region"] == region
        assert meta["data_hash"] == CaptureDataset(synth_tiny).content_hash
        assert tuple(meta["tex_shape"]) == model.tex_shape
        assert meta["b_owned"] == list(b_owners(head)[region])
    other = tmp_path / "other"
    train_face(synth_tiny, other, face_preset("tiny", steps=1), head=head, regions=("mouth",),
               progress=False)
    meta_path = other / "mouth" / "last.json"
    meta = json.loads(meta_path.read_text())
    meta["data_hash"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="other data"):
        train_face(synth_tiny, other, face_preset("tiny", steps=1), head=head,
                   regions=("mouth",), progress=False)


@pytest.mark.gl
def test_params_encode_and_roundtrip(synth_tiny, tmp_path) -> None:
    ds = CaptureDataset(synth_tiny)
    shapes = {"mouth": tuple(ds.manifest["mouth_shape"]), "eyes": tuple(ds.manifest["eyes_shape"])}
    models = {r: FaceVAE(TINY.model, shapes[r], (True,) * 6).eval() for r in shapes}
    x = encode_takes(ds, models)
    take = ds.take("take1")
    assert x["take1"].shape == (take.n_frames, N_PARAMS)
    np.testing.assert_array_equal(x["take1"][:, POSE], take.pose)
    frames = load_region(ds, [("take1", slice(0, 4))], "eyes", models["eyes"].shape)
    with torch.no_grad():
        mu, _ = models["eyes"].encode(*frames.batch(torch.arange(4)))
    np.testing.assert_allclose(x["take1"][:4, Z_EYES], mu.numpy(), atol=1e-5)
    assert np.abs(x["take1"][:, Z_MOUTH]).max() > 0
    params = load_params(write_params(tmp_path / "params.npz", ds, x))
    np.testing.assert_allclose(params.x["take1"], x["take1"], rtol=2e-3, atol=2e-3)
    np.testing.assert_array_equal(params.visemes["take1"], take.visemes)
    assert params.validation == ("take1", 25) and params.fps == 25
    assert params.data_hash == ds.content_hash
    np.savez(tmp_path / "bad.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not an avatar-face-params"):
        load_params(tmp_path / "bad.npz")


@pytest.mark.gl
def test_artifacts_from_a_tiny_run(synth_tiny, head, tmp_path, capsys) -> None:
    from training.cli import main
    from training.face_artifacts import FP16_TOLERANCE

    run, out, docs = tmp_path / "run", tmp_path / "art", tmp_path / "docs"
    assert main(["train-face", "--data", str(synth_tiny), "--out", str(run), "--config", "tiny",
                 "--steps", "3", "--no-progress"]) == 0
    assert main(["face-artifacts", "--data", str(synth_tiny), "--run", str(run), "--out", str(out),
                 "--docs", str(docs)]) == 0
    printed = capsys.readouterr().out
    for method in ("mean texture", "PCA-256", "resize only", "VAE", "VAE fp16 weights"):
        assert f"| mouth | {method} |" in printed and f"| eyes | {method} |" in printed
    for region in ("mouth", "eyes"):
        weights, meta, _ = load_checkpoint(out, region)
        assert meta["weights_dtype"] == "float16"  # a 3-step model is far inside the tolerance
        assert meta["fp16_max_abs_error"] <= FP16_TOLERANCE
        assert all(v.dtype == torch.float16 for k, v in weights.items() if "b_mask" not in k)
        assert not any(k.startswith("disc.") for k in weights)
        assert set(meta["eval"]) >= {"VAE", "PCA-256"} and meta["step"] == 3
        model, _ = load_face_model(out, region)
        assert model.tex_mean.abs().sum() > 0, "the mean texture travels with the weights"
        assert (docs / f"losses_{region}.png").is_file()
    params = load_params(out / "params.npz")
    assert params.x["take1"].shape == (75, N_PARAMS)
    # Re-encoding with the committed (fp16) weights gives the committed parameters.
    loaded = {r: load_face_model(out, r)[0] for r in ("mouth", "eyes")}
    again = encode_takes(CaptureDataset(synth_tiny), loaded)["take1"]
    np.testing.assert_allclose(params.x["take1"], again, rtol=1e-3, atol=1e-3)
    assert (docs / "reconstruction.jpg").stat().st_size > 10_000
    assert (out / "scores.md").read_text().startswith("| region | method |")


def test_cli_refuses_a_foreign_dataset_without_a_head(tmp_path, capsys) -> None:
    from training.cli import main

    (tmp_path / "dataset.json").write_text(json.dumps({
        "format": "avatar-capture", "format_version": 1, "producer": {"tool": "a real rig"},
        "fps": 25, "size": 256, "expression_names": [], "cameras": [], "takes": []}))
    (tmp_path / "cameras.json").write_text("{}")
    assert main(["train-face", "--data", str(tmp_path), "--out", str(tmp_path / "r")]) == 1
    assert "pass --head mesh.npz" in capsys.readouterr().err


def test_cli_presets_are_the_registry() -> None:
    from training.cli import build_parser
    from training.configs import ANIMATION_PRESETS

    parser = build_parser()
    for command, presets in (("train-face", FACE_PRESETS), ("train-animation", ANIMATION_PRESETS)):
        action = next(a for a in parser._subparsers._group_actions[0].choices[command]._actions
                      if a.dest == "config")
        assert set(action.choices) == set(presets)
    with pytest.raises(SystemExit):
        parser.parse_args(["train-face", "--data", "d", "--out", "o", "--config", "huge"])
