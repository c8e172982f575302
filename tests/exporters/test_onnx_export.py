"""The shared export helper and the parity check, on a tiny two-output decoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar_runtime.bundle.manifest import ComponentSpec
from avatar_runtime.bundle.onnx_model import OnnxModel
from avatar_runtime.bundle.onnx_scan import scan_onnx
from exporters.onnx_export import ExportError, export_onnx, metadata_props, tensor_specs
from exporters.parity import ParityError, check_parity


class TinyDecoder(torch.nn.Module):
    """z (B, 8) -> b (B, 6) and a texture crop (B, 3, 4, 5), like a face decoder."""

    def __init__(self) -> None:
        super().__init__()
        self.fc = torch.nn.Linear(8, 16)
        self.b = torch.nn.Linear(16, 6)
        self.tex = torch.nn.Linear(16, 60)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.relu(self.fc(z))  # (B, 16)
        return self.b(h), torch.sigmoid(self.tex(h)).reshape(-1, 3, 4, 5)


NAMES = {"input_names": ["z_mouth"], "output_names": ["b", "tex_mouth"]}
AXES = {"z_mouth": {0: "B"}, "b": {0: "B"}, "tex_mouth": {0: "B"}}


@pytest.fixture
def exported(tmp_path):
    torch.manual_seed(0)
    module = TinyDecoder()
    path = export_onnx(
        module,
        (torch.zeros(2, 8),),
        tmp_path / "dec.onnx",
        **NAMES,
        dynamic_axes=AXES,
        role="face_mouth_decoder",
        metadata={"run": "test"},
    )
    return module, path


def test_export_names_axes_metadata_single_file(exported) -> None:
    _, path = exported
    inputs, outputs = tensor_specs(path)
    assert inputs == {"z_mouth": {"shape": ["B", 8], "dtype": "float32"}}
    assert outputs["tex_mouth"] == {"shape": ["B", 3, 4, 5], "dtype": "float32"}
    props = metadata_props(path)
    assert props["role"] == "face_mouth_decoder" and props["schema_version"] == "1"
    assert props["run"] == "test" and props["git_commit"]
    scan = scan_onnx(path.read_bytes())
    assert not scan.has_external_data
    assert list(path.parent.iterdir()) == [path]  # nothing written beside it


def test_specs_satisfy_the_bundle_loader_check(exported) -> None:
    _, path = exported
    inputs, outputs = tensor_specs(path)
    spec = ComponentSpec(path="models/dec.onnx", inputs=inputs, outputs=outputs)
    OnnxModel(path, spec)  # raises ShapeError on any mismatch


def test_parity_holds_and_reports(exported) -> None:
    module, path = exported
    report = check_parity(module, path, **NAMES, batch_sizes=(1, 4))
    assert 0 <= report.max_abs_error < 1e-5 and report.trials == 2
    assert set(report.per_output) == {"b", "tex_mouth"}


def test_parity_catches_a_different_module(exported) -> None:
    _, path = exported
    other = TinyDecoder()
    with torch.no_grad():
        other.b.bias.add_(0.01)
    with pytest.raises(ParityError, match="differ by"):
        check_parity(other, path, **NAMES)


def test_export_refuses_mismatched_names(tmp_path) -> None:
    with pytest.raises(ExportError, match="example inputs"):
        export_onnx(
            TinyDecoder(),
            (torch.zeros(2, 8),),
            tmp_path / "x.onnx",
            input_names=["a", "b"],
            output_names=["b", "t"],
            dynamic_axes={},
            role="r",
        )
    with pytest.raises(ExportError, match="dynamic_axes"):
        export_onnx(
            TinyDecoder(),
            (torch.zeros(2, 8),),
            tmp_path / "x.onnx",
            **NAMES,
            dynamic_axes={"nope": {0: "B"}},
            role="r",
        )


def test_module_mode_is_restored(tmp_path) -> None:
    module = TinyDecoder().train()
    export_onnx(
        module, (torch.zeros(1, 8),), tmp_path / "m.onnx", **NAMES, dynamic_axes=AXES, role="r"
    )
    assert module.training
    np.testing.assert_equal(module.fc.weight.requires_grad, True)


def test_export_leaves_every_submodule_in_its_own_mode(tmp_path) -> None:
    """A wrapper made around an eval-mode model is in train mode itself; exporting it must not
    switch the inner model's dropout back on."""
    import torch
    from torch import nn

    from exporters.onnx_export import export_onnx

    inner = nn.Sequential(nn.Linear(4, 4), nn.Dropout(0.5)).eval()
    wrapper = nn.Sequential(inner)  # train mode, like the exporters' wrappers
    export_onnx(wrapper, [torch.zeros(1, 4)], tmp_path / "m.onnx", input_names=["x"],
                output_names=["y"], dynamic_axes={}, role="test", metadata={})
    assert wrapper.training and not inner.training and not inner[1].training
