"""The face decoders' export: names, dynamic batch, metadata, parity, and the b ownership
contract as the runtime sees it (issue 5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar_runtime.bundle.manifest import ComponentSpec
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.bundle.onnx_scan import scan_onnx
from exporters.__main__ import main as exporters_main
from exporters.face import export_face_decoder, io_names
from exporters.onnx_export import metadata_props, tensor_specs
from training.checkpoints import save_checkpoint
from training.configs import FACE_PRESETS, to_dict
from training.models.face_vae import FaceVAE

SHAPES = {"mouth": (168, 352), "eyes": (144, 448)}
OWNED = {"mouth": (True, True, True, True, False, True),
         "eyes": (False, False, False, False, True, False)}


def tiny(region: str) -> FaceVAE:
    torch.manual_seed(1)
    return FaceVAE(FACE_PRESETS["tiny"].model, SHAPES[region], OWNED[region]).eval()


@pytest.mark.parametrize("region", ["mouth", "eyes"])
def test_export_names_metadata_and_parity(region, tmp_path) -> None:
    model = tiny(region)
    path, report = export_face_decoder(model, region, tmp_path, data_hash="abc")
    assert path.name == f"face_{region}_decoder.onnx"
    assert report.max_abs_error <= 1e-4 and report.trials == 2
    scan = scan_onnx(path.read_bytes())  # what the bundle loader checks before ORT sees it
    assert not scan.has_external_data and scan.op_domains <= {"", "ai.onnx"}
    props = metadata_props(path)
    assert props["role"] == f"face_{region}_decoder" and props["schema_version"] == "1"
    assert props["region"] == region and props["data_hash"] == "abc"
    assert props["b_owned"] == ("4" if region == "eyes" else "0,1,2,3,5")
    inputs, outputs = tensor_specs(path)
    h, w = SHAPES[region]
    assert inputs == {f"z_{region}": {"shape": ["B", 256], "dtype": "float32"}}
    assert outputs == {
        f"b_{region}": {"shape": ["B", 6], "dtype": "float32"},
        f"tex_{region}": {"shape": ["B", h, w, 3], "dtype": "float32"},
    }
    ComponentSpec.model_validate({"path": f"models/{path.name}", "inputs": inputs,
                                  "outputs": outputs})


def test_runtime_blend_gets_each_weight_from_one_decoder(tmp_path) -> None:
    """ORT outputs at batch 5: unowned weights are exactly 0, so b = b_mouth + b_eyes."""
    z = np.random.default_rng(0).standard_normal((5, 256)).astype(np.float32) * 2
    b = {}
    for region in ("mouth", "eyes"):
        path, _ = export_face_decoder(tiny(region), region, tmp_path)
        names_in, names_out = io_names(region)
        out = OnnxModel(path, label=region)(**{names_in[0]: z})
        b[region] = out[names_out[0]]
        tex = out[names_out[1]]
        assert tex.shape == (5, *SHAPES[region], 3)
        assert tex.min() >= 0.0 and tex.max() <= 1.0
    assert np.all(b["mouth"][:, 4] == 0) and np.all(b["eyes"][:, [0, 1, 2, 3, 5]] == 0)
    assert np.all((b["mouth"] != 0) | (b["eyes"] != 0))


def test_cli_exports_artifacts(tmp_path, capsys) -> None:
    art = tmp_path / "art"
    for region in ("mouth", "eyes"):
        model = tiny(region)
        meta = {"config": to_dict(FACE_PRESETS["tiny"]), "tex_shape": list(SHAPES[region]),
                "b_owned": list(OWNED[region]), "data_hash": "abc"}
        weights = {f"vae.{k}": v for k, v in model.state_dict().items()}
        save_checkpoint(art, region, weights, meta, dtype=torch.float16)
    assert exporters_main(["face", "--artifacts", str(art), "--out", str(tmp_path / "onnx")]) == 0
    out = capsys.readouterr().out
    assert out.count("parity max abs error") == 2
    assert (tmp_path / "onnx" / "face_eyes_decoder.onnx").is_file()
    assert exporters_main(["face", "--artifacts", str(tmp_path / "none"), "--out",
                           str(tmp_path / "x")]) == 1
    assert "no checkpoint" in capsys.readouterr().err
    save_checkpoint(tmp_path / "other", "mouth", {"w": torch.zeros(2)}, {"config": {}})
    assert exporters_main(["face", "--artifacts", str(tmp_path / "other"), "--out",
                           str(tmp_path / "x")]) == 1
    assert "not a face-model checkpoint" in capsys.readouterr().err
