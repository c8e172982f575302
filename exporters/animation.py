"""Export the animation model's runtime parts to ONNX and prove them against torch: the
animation net (dynamic batch and length), the two prior decoders and the 2D style decoder.

* ``animation_net``: ``visemes`` (B, T) int64 with T a multiple of 16, ``z_style`` (B, 128)
  -> ``x_mouth`` (B, T, 256), ``Z_eyes`` (B, T/4, 128), ``Z_pose`` (B, T/16, 128);
* ``eyes_prior_decoder``: ``Z_eyes`` (B, T', 128) -> ``x_eyes`` (B, 4 T', 256), per-frame z_eyes;
* ``pose_prior_decoder``: ``Z_pose`` (B, T', 128) -> ``x_pose`` (B, 16 T', 6), per-frame pose;
* ``style_decoder_2d``: ``style_2d`` (B, 2) -> ``z_style`` (B, 128);
* ``style_encoder``: ``x`` (B, T, 518) -> ``z_style`` (B, 128), the encoder's mean, for styles
  from an example (dynamic T).

Capitals mark the priors' latent sequences (the paper's bold Z); ``z_eyes`` stays the face
decoder's per-frame input.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from avatar_runtime.bundle.manifest import Role
from exporters.onnx_export import export_onnx
from exporters.parity import ParityReport, check_parity
from exporters.wrappers import (
    AnimationNetExport,
    PriorDecoderExport,
    StyleDecoder2DExport,
    StyleEncoderExport,
)


def _export(module: nn.Module, example: list[torch.Tensor], out_dir: Path, role: Role,
            names: tuple[list[str], list[str]], axes: dict[str, dict[int, str]],
            metadata: dict[str, str]) -> Path:
    return export_onnx(module, example, out_dir / f"{role.value}.onnx", input_names=names[0],
                       output_names=names[1], dynamic_axes=axes, role=role.value,
                       metadata=metadata)


def export_animation(
    models: dict[str, nn.Module], out_dir: str | Path, *, data_hash: str = "unknown"
) -> dict[str, tuple[Path, ParityReport]]:
    """Export the five runtime models of ``models`` (``train_animation`` output) and check each
    against torch; returns role -> (path, parity report).

    The animation net's parity runs on random viseme IDs (the shared random-input helper only
    makes floats), at lengths 16 and 48.
    """
    out_dir = Path(out_dir)
    meta = {"data_hash": data_hash}
    results: dict[str, tuple[Path, ParityReport]] = {}
    for name, role, z_name, out_name in (
        ("eyes_prior", Role.EYES_PRIOR_DECODER, "Z_eyes", "x_eyes"),
        ("pose_prior", Role.POSE_PRIOR_DECODER, "Z_pose", "x_pose"),
    ):
        prior = models[name].eval()
        wrapper = PriorDecoderExport(prior)
        axes = {z_name: {0: "B", 1: "Tz"}, out_name: {0: "B", 1: "T"}}
        path = _export(wrapper, [torch.zeros(1, 2, prior.config.latent)], out_dir, role,
                       ([z_name], [out_name]), axes, {**meta, "frames_per_step": str(prior.factor),
                        "context_steps": str(prior.decoder_context)})
        report = check_parity(wrapper, path, input_names=[z_name], output_names=[out_name],
                              sizes={"Tz": 5})
        results[role.value] = (path, report)
    s2d = StyleDecoder2DExport(models["style_vae_2d"].eval())
    path = _export(s2d, [torch.zeros(1, 2)], out_dir, Role.STYLE_DECODER_2D,
                   (["style_2d"], ["z_style"]), {"style_2d": {0: "B"}, "z_style": {0: "B"}}, meta)
    results[Role.STYLE_DECODER_2D.value] = (
        path, check_parity(s2d, path, input_names=["style_2d"], output_names=["z_style"]))
    enc = StyleEncoderExport(models["style_encoder"].eval())
    path = _export(enc, [torch.zeros(1, 64, 518)], out_dir, Role.STYLE_ENCODER,
                   (["x"], ["z_style"]), {"x": {0: "B", 1: "T"}, "z_style": {0: "B"}}, meta)
    results[Role.STYLE_ENCODER.value] = (
        path, check_parity(enc, path, input_names=["x"], output_names=["z_style"],
                           sizes={"T": 100}))
    net = AnimationNetExport(models["animation_net"].eval())
    names = (["visemes", "z_style"], ["x_mouth", "Z_eyes", "Z_pose"])
    axes = {"visemes": {0: "B", 1: "T"}, "z_style": {0: "B"}, "x_mouth": {0: "B", 1: "T"},
            "Z_eyes": {0: "B", 1: "T_eyes"}, "Z_pose": {0: "B", 1: "T_pose"}}
    example = [torch.zeros(1, 32, dtype=torch.int64), torch.zeros(1, 128)]
    anim = models["animation_net"]
    fields = {"length_multiple": anim.config.pose_factor, "receptive_field": anim.receptive_field,
              "head_reach": anim.head_reach, "eyes_factor": anim.config.eyes_factor,
              "pose_factor": anim.config.pose_factor}
    path = _export(net, example, out_dir, Role.ANIMATION_NET, names, axes,
                   {**meta, **{k: str(v) for k, v in fields.items()}})
    results[Role.ANIMATION_NET.value] = (path, _animation_parity(net, path))
    return results


def _animation_parity(net: AnimationNetExport, path: Path) -> ParityReport:
    from avatar_runtime.bundle.onnx_model import OnnxModel
    from exporters.parity import FP32_ATOL, ParityError

    rng = np.random.default_rng(0)
    model = OnnxModel(path, label=path.name)
    worst: dict[str, float] = {"x_mouth": 0.0, "Z_eyes": 0.0, "Z_pose": 0.0}
    for batch, frames in ((1, 16), (3, 48)):
        vis = rng.integers(0, 15, (batch, frames)).astype(np.int64)
        z = rng.standard_normal((batch, 128)).astype(np.float32)
        got = model(visemes=vis, z_style=z)
        with torch.no_grad():
            ref = net(torch.from_numpy(vis), torch.from_numpy(z))
        for name, r in zip(worst, ref, strict=True):
            if got[name].shape != tuple(r.shape):
                raise ParityError(f"{path.name} {name}: ORT {got[name].shape} vs torch "
                                  f"{tuple(r.shape)}")
            worst[name] = max(worst[name], float(np.abs(got[name] - r.numpy()).max()))
    report = ParityReport(max(worst.values()), worst, FP32_ATOL, 2)
    if report.max_abs_error > FP32_ATOL:
        raise ParityError(f"{path.name}: ORT and torch differ by {report.max_abs_error:.3g}")
    return report
