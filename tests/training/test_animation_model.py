"""The animation model (issue 6): shapes at any length, the sampler's split, a tiny smoke run
of the three training stages with resume and validation, the no-style ablation, export."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from training.animation_infer import load_animation_models
from training.configs import ANIMATION_PRESETS, animation_preset
from training.data.param_sequences import SequenceSampler, split_segments
from training.face_params import N_PARAMS, FaceParams
from training.models.animation_net import AnimationNet
from training.models.sequence_vae import SequenceVAE
from training.models.style_encoder import StyleEncoder
from training.models.style_vae_2d import StyleVAE2D
from training.train_animation import STAGES, train_animation

TINY = ANIMATION_PRESETS["tiny"]


def fake_params(frames=(120, 90), validation=("t1", 40)) -> FaceParams:
    """Parameters whose first column is the frame's global index, to trace what is drawn."""
    rng = np.random.default_rng(0)
    x, vis, offset = {}, {}, 0
    for i, n in enumerate(frames):
        name = f"t{i + 1}"
        x[name] = rng.standard_normal((n, N_PARAMS)).astype(np.float32)
        x[name][:, 0] = np.arange(offset, offset + n)
        vis[name] = rng.integers(0, 15, n)
        offset += n
    return FaceParams(x, vis, validation, 25, "hash")


@pytest.mark.parametrize("frames", [1, 15, 16, 37, 64])
@torch.no_grad()
def test_shapes_at_lengths_that_are_not_multiples_of_the_pooling(frames) -> None:
    eyes = SequenceVAE(TINY.eyes_prior, 256).eval()
    pose = SequenceVAE(TINY.pose_prior, 6).eval()
    anim = AnimationNet(TINY.anim).eval()
    x_eyes, x_pose = torch.randn(2, frames, 256), torch.randn(2, frames, 6)
    mu_e, _ = eyes.encode(x_eyes)
    mu_p, _ = pose.encode(x_pose)
    assert mu_e.shape == (2, -(-frames // 4), 128) and mu_p.shape == (2, -(-frames // 16), 128)
    assert eyes(x_eyes, sample=False)[0].shape == x_eyes.shape
    assert pose(x_pose, sample=False)[0].shape == x_pose.shape
    x_mouth, z_eyes, z_pose = anim(torch.randint(0, 15, (2, frames)), torch.randn(2, 128))
    assert x_mouth.shape == (2, frames, 256)
    assert z_eyes.shape == mu_e.shape and z_pose.shape == mu_p.shape
    mu, logvar = StyleEncoder(TINY.style, N_PARAMS)(torch.randn(2, frames, N_PARAMS))
    assert mu.shape == logvar.shape == (2, 128)


@torch.no_grad()
def test_style_vae_2d_and_prior_statistics() -> None:
    s2d = StyleVAE2D(TINY.style2d)
    mu, _ = s2d.encode(torch.randn(3, 128))
    assert mu.shape == (3, 2) and s2d.decode(mu).shape == (3, 128)
    prior = SequenceVAE(TINY.pose_prior, 6)
    prior.stats.set(torch.full((6,), 5.0), torch.zeros(6))
    assert float(prior.stats.std.min()) > 0, "a constant dimension must not divide by zero"
    assert torch.allclose(prior.decode(torch.zeros(1, 2, 128)).mean(), torch.tensor(5.0), atol=1)


def test_sampler_never_draws_validation_frames() -> None:
    params = fake_params()
    train, val = split_segments(params)
    assert [(s.take, s.start, len(s.x)) for s in val] == [("t1", 0, 40)]
    sampler = SequenceSampler(train, 25, 0.5, 3.0)
    gen = torch.Generator().manual_seed(0)
    seen = set()
    for _ in range(50):
        x, vis = sampler.batch(4, sampler.length(gen), gen)
        assert vis.dtype == torch.int64 and x.shape[:2] == vis.shape
        seen.update(x[:, :, 0].flatten().long().tolist())
    assert min(seen) >= 40, "frames 0-39 of t1 are held out"
    rows = [x[:, :, 0] for x, _ in (sampler.batch(8, 10, gen) for _ in range(5))]
    for r in rows:
        assert torch.all(r[:, 1:] - r[:, :-1] == 1), "a window is contiguous within one take"
    with pytest.raises(ValueError, match="no segment holds"):
        sampler.batch(1, 500, gen)


def test_tiny_stages_train_and_resume(tmp_path) -> None:
    params = fake_params()
    models = train_animation(params, tmp_path, TINY, progress=False)
    for stage in STAGES:
        assert (tmp_path / f"{stage}.safetensors").is_file()
        assert (tmp_path / f"losses_{stage}.png").is_file()
    before = {k: v.clone() for k, v in models["animation_net"].state_dict().items()}
    again = train_animation(params, tmp_path, TINY, progress=False)  # every stage is done
    for k, v in again["animation_net"].state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="stage animation was trained with another lr_anim"):
        train_animation(params, tmp_path, animation_preset("tiny", lr_anim=1.0), progress=False)
    meta = json.loads((tmp_path / "animation.json").read_text())
    assert meta["history"]["val_step"] == [2, 4] and len(meta["history"]["val_mouth_mse"]) == 2


def test_an_interrupted_run_resumes_bit_exactly_with_dropout(tmp_path, monkeypatch) -> None:
    from dataclasses import replace

    from training import train_animation as module

    config = replace(TINY, anim=replace(TINY.anim, dropout=0.5))
    params = fake_params()
    whole = train_animation(params, tmp_path / "whole", config, progress=False)
    save = module.Stage.save

    def save_then_stop(self):
        save(self)
        if self.name == "animation" and self.step == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(module.Stage, "save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        train_animation(params, tmp_path / "cut", config, progress=False)
    monkeypatch.setattr(module.Stage, "save", save)
    resumed = train_animation(params, tmp_path / "cut", config, progress=False)
    for name in ("animation_net", "style_encoder", "style_vae_2d"):
        for k, v in whole[name].state_dict().items():
            torch.testing.assert_close(resumed[name].state_dict()[k], v, rtol=0, atol=0)


def test_the_animation_stages_clip_the_gradient_and_log_its_norm(tmp_path, monkeypatch) -> None:
    seen: dict[tuple[int, ...], list[float]] = {}
    step = torch.optim.Adam.step

    def record(self, *args, **kwargs):
        grads = [p.grad for g in self.param_groups for p in g["params"] if p.grad is not None]
        key = tuple(id(p) for g in self.param_groups for p in g["params"])
        seen.setdefault(key, []).append(float(torch.linalg.vector_norm(
            torch.stack([torch.linalg.vector_norm(g) for g in grads]))))
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", record)
    train_animation(fake_params(), tmp_path, animation_preset("tiny", clip_grad=1e-4),
                    progress=False)
    priors, anim, style2d = seen.values()  # one optimiser per stage, in order
    assert min(priors) > 1e-4  # the priors are not clipped
    assert max(anim + style2d) <= 1e-4 * (1 + 1e-4)
    for stage in ("animation", "style2d"):
        norms = json.loads((tmp_path / f"{stage}.json").read_text())["history"]["grad_norm"]
        assert norms and min(norms) > 1e-4  # logged before the clip
    with pytest.raises(ValueError, match="stage animation was trained with another clip_grad"):
        train_animation(fake_params(), tmp_path, TINY, progress=False)


def test_a_run_from_before_the_clip_is_not_resumed_as_clipped(tmp_path) -> None:
    train_animation(fake_params(), tmp_path, TINY, progress=False)
    for stage in ("animation", "style2d"):  # as written before the field existed
        meta = json.loads((tmp_path / f"{stage}.json").read_text())
        del meta["config"]["clip_grad"]
        (tmp_path / f"{stage}.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="stage animation was trained with another clip_grad"):
        train_animation(fake_params(), tmp_path, TINY, progress=False)
    train_animation(fake_params(), tmp_path, animation_preset("tiny", clip_grad=None),
                    progress=False)  # the same run, asked for unclipped, is reused


def test_the_no_style_ablation_reuses_the_priors(tmp_path) -> None:
    params = fake_params()
    train_animation(params, tmp_path / "main", TINY, progress=False)
    ablation = tmp_path / "ablation"
    ablation.mkdir()
    for f in (tmp_path / "main").glob("priors.*"):
        shutil.copyfile(f, ablation / f.name)
    config = animation_preset("tiny", use_style=False)
    models = train_animation(params, ablation, config, progress=False)
    assert not (ablation / "style2d.json").exists()  # no style, no 2D style map
    meta = json.loads((ablation / "animation.json").read_text())
    assert "style_kl" not in meta["history"] and meta["step"] == TINY.anim_steps
    priors = json.loads((ablation / "priors.json").read_text())
    assert priors["step"] == TINY.prior_steps  # reused, not retrained
    main, _ = load_animation_models(tmp_path / "main")
    for k, v in main["eyes_prior"].state_dict().items():
        torch.testing.assert_close(models["eyes_prior"].state_dict()[k], v, rtol=0, atol=0)


def test_export_parity_of_the_runtime_parts(tmp_path) -> None:
    from avatar_runtime.bundle.onnx_model import OnnxModel
    from exporters.animation import export_animation
    from exporters.onnx_export import metadata_props, tensor_specs

    models = train_animation(fake_params(), tmp_path / "run", TINY, progress=False)
    results = export_animation(models, tmp_path / "onnx", data_hash="hash")
    assert set(results) == {"animation_net", "eyes_prior_decoder", "pose_prior_decoder",
                            "style_decoder_2d", "style_encoder"}
    for role, (path, report) in results.items():
        assert report.max_abs_error <= 1e-4, role
        assert metadata_props(path)["role"] == role
    inputs, outputs = tensor_specs(results["animation_net"][0])
    assert inputs["visemes"] == {"shape": ["B", "T"], "dtype": "int64"}
    assert outputs["x_mouth"]["shape"] == ["B", "T", 256]
    # Padding the visemes with the last one == the torch model's own padding, then cropped.
    vis = torch.randint(0, 15, (1, 37))
    z = torch.randn(1, 128)
    padded = torch.cat([vis, vis[:, -1:].expand(1, 11)], dim=1).numpy()
    got = OnnxModel(results["animation_net"][0])(visemes=padded, z_style=z.numpy())
    with torch.no_grad():
        ref = models["animation_net"](vis, z)
    np.testing.assert_allclose(got["x_mouth"][:, :37], ref[0].numpy(), atol=1e-4)
    np.testing.assert_allclose(got["Z_eyes"][:, :10], ref[1].numpy(), atol=1e-4)
    np.testing.assert_allclose(got["Z_pose"], ref[2].numpy(), atol=1e-4)


def test_bf16_autocast_path_trains(tmp_path, monkeypatch) -> None:
    from dataclasses import replace

    import training.step_loop

    monkeypatch.setattr(training.step_loop, "cpu_has_amx", lambda: True)  # the path, on any CPU
    config = replace(TINY, autocast_bf16=True, prior_steps=2, anim_steps=2, style2d_steps=2)
    models = train_animation(fake_params(), tmp_path, config, progress=False)
    for stage in STAGES:
        assert (tmp_path / f"{stage}.json").is_file()
    assert all(torch.isfinite(p).all() for m in models.values() for p in m.parameters())
