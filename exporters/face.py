"""Export the face model's two decoders to ONNX and prove them against torch.

The files are named for their bundle roles (``face_mouth_decoder.onnx``,
``face_eyes_decoder.onnx``). Each takes ``z_<region>`` (B, 256) and gives ``b_<region>`` (B, 6;
zero outside the weights the region owns, see ``training/models/face_vae.py``) and
``tex_<region>`` (B, H, W, 3) float32 in [0, 1] at the atlas rectangle's size. ``metadata_props``
carry the role, schema version and commit (``export_onnx``) plus the region, the owned weights,
the working size and the training data hash.
"""

from __future__ import annotations

from pathlib import Path

import torch

from avatar_runtime.bundle.manifest import Role
from exporters.onnx_export import export_onnx
from exporters.parity import ParityReport, check_parity
from exporters.wrappers import FaceDecoderExport
from training.models.face_vae import FaceVAE

ROLES = {"mouth": Role.FACE_MOUTH_DECODER, "eyes": Role.FACE_EYES_DECODER}


def io_names(region: str) -> tuple[list[str], list[str]]:
    """(input names, output names) of a region's decoder."""
    return [f"z_{region}"], [f"b_{region}", f"tex_{region}"]


def export_face_decoder(
    model: FaceVAE, region: str, out_dir: str | Path, *, data_hash: str = "unknown"
) -> tuple[Path, ParityReport]:
    """Export ``region``'s decoder to ``out_dir/<role>.onnx``, reload it through onnxruntime
    and check parity on fresh random latents (batch 1 and 3); returns (path, report).

    Raises:
        ExportError: the export or its checks fail.
        ParityError: ORT and torch differ by more than 1e-4.
    """
    role = ROLES[region]
    wrapper = FaceDecoderExport(model.eval())
    inputs, outputs = io_names(region)
    z = torch.zeros(1, model.config.latent)
    path = export_onnx(
        wrapper, [z], Path(out_dir) / f"{role.value}.onnx",
        input_names=inputs, output_names=outputs,
        dynamic_axes={n: {0: "B"} for n in inputs + outputs}, role=role.value,
        metadata={
            "region": region,
            "b_owned": ",".join(str(i) for i, o in enumerate(model.b_mask.tolist()) if o),
            "working_shape": "x".join(map(str, model.shape)),
            "data_hash": data_hash,
        },
    )
    report = check_parity(wrapper, path, input_names=inputs, output_names=outputs)
    return path, report
