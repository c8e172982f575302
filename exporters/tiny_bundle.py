"""A tiny test bundle: the ``tiny`` presets' architectures, untrained, through the real exporter.

Server and client tests check mechanics (sessions, protocol, pacing, limits), not pictures, and
need frames that cost little (RELIABILITY.md, tier T1). This builds a complete bundle from the
``tiny`` face, animation and renderer presets with seeded random weights: every component is
exported and parity-checked by the same code as the default avatar, the manifest is written and
the bundle is proved by the runtime (``exporters.bundle.write_bundle``). The face decoders start
at the atlas's own mouth and eye pictures (their mean texture), so frames show the head; the
renderer is fitted for a few seconds to pass the raster through (I_out = I_orig, F = the raster
mask), so the matte is a real one; the motion bank and the presets come from seeded random face
parameters. Its provenance says all
this: never ship it as an avatar.

    python -m exporters tiny-bundle --out runs/tiny-bundle [--size 128]
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from exporters.bundle import BundleSources, write_bundle

TINY_FRAMES = 800
"""Frames of random face parameters per take (two takes): enough for bank and style windows."""


FIT_STEPS = 300
"""Adam steps that teach the tiny renderer to pass the raster through (about 9 s; the shirt
fills the bottom corners, and 150 steps left 44/255 of matte at the top ones)."""


def fit_passthrough(renderer, raster: np.ndarray, steps: int = FIT_STEPS) -> float:
    """Train ``renderer`` on raster frames (N, H, W, 4) uint8 towards I_out = I_orig over random
    background colours and F = the raster mask; returns the last loss."""
    from training.models.renderer_unet import composite, foreground

    x = torch.from_numpy(raster).permute(0, 3, 1, 2).float() / 255.0
    mask = x[:, 3:4]
    opt = torch.optim.Adam(renderer.parameters(), lr=1e-2)
    gen = torch.Generator().manual_seed(0)
    renderer.train()
    loss = torch.zeros(())
    for _ in range(steps):
        idx = torch.randint(0, len(x), (4,), generator=gen)
        back = torch.rand(4, 3, 1, 1, generator=gen).expand(-1, -1, *x.shape[2:])
        out = renderer(x[idx])
        target = x[idx, :3] * mask[idx] + back * (1 - mask[idx])
        f = foreground(out).clamp(1e-4, 1 - 1e-4)
        loss = (composite(out, back) - target).abs().mean() + F.binary_cross_entropy(f, mask[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    renderer.eval()
    return float(loss.detach())


def tiny_sources(size: int = 128, seed: int = 0) -> BundleSources:
    """``BundleSources`` of untrained tiny-preset models (see the module docstring)."""
    from training.animation_infer import models_for, style_of, style_to_2d
    from training.configs import animation_preset, face_preset, renderer_preset, to_dict
    from training.data.rig import background_plate, frontal_camera
    from training.face_params import N_PARAMS, FaceParams
    from training.head.build import build_head
    from training.models.face_vae import FaceVAE, b_owners
    from training.models.renderer_unet import NeuralRenderer

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    head, atlas, _ = build_head()
    owners = b_owners(head)
    face_cfg = face_preset("tiny")
    face, face_meta = {}, {}
    for region, rect in (("mouth", head.mouth_rect), ("eyes", head.eyes_rect)):
        x, y, w, h = rect.pixels(*head.atlas_size)
        vae = FaceVAE(face_cfg.model, (h, w), owners[region]).eval()
        patch = torch.from_numpy(atlas[y : y + h, x : x + w, :3].copy()).permute(2, 0, 1)
        vae.set_mean(patch.float() / 255.0)
        face[region] = vae
        face_meta[region] = {"config": to_dict(face_cfg), "data_hash": "untrained-tiny"}
    anim_cfg = animation_preset("tiny")
    animation = {k: m.eval() for k, m in models_for(anim_cfg).items()}
    # Untrained outputs have unit scale; small output statistics keep the head in frame and its
    # face near the atlas (the parameters stay in the range the real models produce).
    for stats, dim in ((animation["eyes_prior"].stats, 256), (animation["pose_prior"].stats, 6),
                       (animation["animation_net"].mouth_stats, 256)):
        stats.set(torch.zeros(dim), torch.full((dim,), 0.02))
    net_cfg = renderer_preset("tiny").net
    renderer = NeuralRenderer(**to_dict(net_cfg))
    takes = {f"take{i}": (rng.standard_normal((TINY_FRAMES, N_PARAMS)) * 0.02).astype(np.float32)
             for i in (1, 2)}
    visemes = {t: rng.integers(0, 15, TINY_FRAMES).astype(np.int64) for t in takes}
    params = FaceParams(takes, visemes, ("take2", 100), 25, "random-tiny")
    windows = [takes["take1"][a : a + 100] for a in (0, 300, 600)]
    z = style_of(animation, windows)
    points = style_to_2d(animation, z)
    presets = {name: {"z_style": z[i].tolist(), "point_2d": points[i].tolist(),
                      "description": "a random window of the tiny test bundle"}
               for i, name in enumerate(("neutral", "happy", "sad"))}
    front, camera = frontal_camera(size)
    raster = _raster(takes["take1"][::25], face, head, atlas, camera, size)
    fit_loss = fit_passthrough(renderer, raster)
    light_cfg = replace(net_cfg, levels=2, space_to_depth=2)  # a second tier, for tier tests
    light = NeuralRenderer(**to_dict(light_cfg))
    fit_passthrough(light, raster, steps=FIT_STEPS // 2)
    note: dict[str, Any] = {"tiny_test_bundle": "untrained tiny-preset models and random face "
                                                "parameters; for tests of mechanics only",
                            "renderer_passthrough_loss": round(fit_loss, 4)}
    return BundleSources(
        face=face, face_meta=face_meta, animation=animation,
        animation_meta={"config": to_dict(anim_cfg), "data_hash": "untrained-tiny"},
        renderer=renderer, renderer_meta={"config": {"net": to_dict(net_cfg)},
                                          "data_hash": "untrained-tiny"},
        params=params, presets=presets, head=head, atlas=atlas,
        background=background_plate(front, size, seed), camera=camera, size=size,
        default_style="neutral", metrics=note, renderer_light=light,
        renderer_light_meta={"config": {"net": to_dict(light_cfg)},
                             "data_hash": "untrained-tiny"})


def _raster(x: np.ndarray, face, head, atlas, camera, size: int) -> np.ndarray:
    """Raster frames (N, size, size, 4) of parameters ``x`` through the tiny face decoders."""
    from avatar_runtime.render.raster import Rasterizer
    from training.face_params import POSE, decode_params

    b, tex_m, tex_e = decode_params(x, face["mouth"], face["eyes"])
    raster = Rasterizer(head, atlas, camera, (size, size))
    try:
        return raster.render_batch(b, x[:, POSE], mouth=tex_m, eyes=tex_e).rgba
    finally:
        raster.close()


def build_tiny_bundle(out: str | Path, *, size: int = 128, seed: int = 0) -> dict[str, Any]:
    """Write the tiny test bundle to ``out`` (proved, like every bundle); returns the report."""
    return write_bundle(tiny_sources(size, seed), out, name="tiny-test")
