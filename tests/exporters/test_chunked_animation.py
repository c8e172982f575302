"""Chunked animation inference on ONNX (``avatar_runtime/animation``) equals the whole-sequence
result, and the receptive fields it relies on bound what the torch models really depend on."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar_runtime.animation.animator import Animator
from avatar_runtime.animation.chunks import ReceptiveFields, chunk_ranges, plan_chunk
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.errors import OnnxModelError, ParameterError
from tests.training.test_animation_model import fake_params
from training.configs import ANIMATION_PRESETS
from training.models.animation_net import AnimationNet
from training.models.sequence_vae import SequenceVAE
from training.train_animation import build_models

CPU = ANIMATION_PRESETS["cpu"]


@pytest.fixture(scope="module", params=["tiny", "cpu"])
def animator(request, tmp_path_factory) -> Animator:
    from exporters.animation import export_animation

    params = fake_params()
    for x in params.x.values():  # unit-scale data (the index column would set a mean of ~100)
        x[:, 0] = np.random.default_rng(0).standard_normal(len(x))
    models = build_models(ANIMATION_PRESETS[request.param], params)  # random weights
    out = tmp_path_factory.mktemp("onnx")
    paths = {role: path for role, (path, _) in export_animation(models, out).items()}
    return Animator(OnnxModel(paths["animation_net"]), OnnxModel(paths["eyes_prior_decoder"]),
                    OnnxModel(paths["pose_prior_decoder"]))


@pytest.mark.parametrize("frames", [1, 5, 16, 37, 100, 161])
def test_chunked_equals_whole(animator: Animator, frames: int) -> None:
    rng = np.random.default_rng(frames)
    vis = rng.integers(0, 15, frames)
    z = rng.standard_normal(128).astype(np.float32)
    whole = animator.whole(vis, z)
    assert whole.shape == (frames, 518)
    for chunk in (1, 7, 25):
        streamed = np.concatenate([p for _, p in animator.stream(vis, z, chunk)])
        assert np.abs(streamed - whole).max() <= 1e-5, chunk
    for _ in range(5):
        t0 = int(rng.integers(0, frames))
        t1 = int(rng.integers(t0 + 1, frames + 1))
        got = animator.frames(vis, z, t0, t1)
        assert np.abs(got - whole[t0:t1]).max() <= 1e-5, (t0, t1)


def test_the_window_is_needed(animator: Animator) -> None:
    """A window without the context differs: the equality above is not trivially true."""
    rng = np.random.default_rng(1)
    vis, z = rng.integers(0, 15, 160), rng.standard_normal(128).astype(np.float32)
    whole = animator.whole(vis, z)
    alone = animator.whole(vis[64:96], z)  # the same frames without their neighbours
    assert np.abs(alone - whole[64:96]).max() > 1e-3


def test_bad_inputs_are_refused(animator: Animator) -> None:
    z = np.zeros(128, np.float32)
    with pytest.raises(ParameterError, match="viseme IDs"):
        animator.whole(np.array([0, 15]), z)
    with pytest.raises(ParameterError, match="non-empty"):
        animator.whole(np.array([], dtype=np.int64), z)
    with pytest.raises(ParameterError, match="z_style"):
        animator.whole(np.array([1, 2]), np.full(128, np.nan, np.float32))
    with pytest.raises(ParameterError, match="chunk"):
        animator.frames(np.array([1, 2]), z, 1, 1)
    with pytest.raises(ParameterError, match="chunk"):
        list(animator.stream(np.array([1, 2]), z, 0))


def test_models_without_the_metadata_are_refused(animator: Animator, tmp_path) -> None:
    import onnx

    model = onnx.load(str(animator.net.path))
    del model.metadata_props[:]
    onnx.save(model, str(tmp_path / "bare.onnx"))
    with pytest.raises(OnnxModelError, match="receptive_field"):
        Animator(OnnxModel(tmp_path / "bare.onnx"), animator.eyes, animator.pose)


def test_plan_respects_the_pooling_grid() -> None:
    fields = ReceptiveFields(receptive_field=24)
    for frames in (1, 17, 250, 1000):
        for t0, t1 in chunk_ranges(frames, 25):
            plan = plan_chunk(t0, t1, frames, fields)
            a, b = plan.window
            assert a % 16 == 0 and (b - a) % 16 == 0 and 0 <= a < b <= fields.padded_length(frames)
            assert a <= t0 and t1 <= b
    assert chunk_ranges(5, 2) == [(0, 2), (2, 4), (4, 5)]


@torch.no_grad()
def test_receptive_fields_bound_the_torch_models() -> None:
    """Perturb one input step: only outputs within the documented reach may move."""
    torch.manual_seed(0)
    net = AnimationNet(CPU.anim).eval()
    r, t = net.receptive_field, 160
    vis, z = torch.randint(0, 15, (1, t)), torch.randn(1, 128)
    base = net.forward_aligned(vis, z)[0]
    vis2 = vis.clone()
    vis2[0, 80] = (vis[0, 80] + 1) % 15
    moved = (net.forward_aligned(vis2, z)[0] - base).abs().amax(dim=2)[0] > 0
    idx = torch.nonzero(moved)[:, 0]
    assert idx.min() >= 80 - r and idx.max() <= 80 + r and moved[80 - r + 2 : 80 + r - 2].all()
    for config in (CPU.eyes_prior, CPU.pose_prior):
        prior = SequenceVAE(config, 6).eval()
        c, steps = prior.decoder_context, 12
        latent = torch.randn(1, steps, config.latent)
        out = prior.decode(latent)
        latent[0, 6] += 1.0
        moved = (prior.decode(latent) - out).abs().amax(dim=2)[0] > 0
        frames = torch.nonzero(moved)[:, 0] // prior.factor  # the steps of the moved frames
        assert frames.min() >= 6 - c and frames.max() <= 6 + c
