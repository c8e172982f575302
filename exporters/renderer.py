"""Export the neural renderer to ONNX (bundle role ``renderer_unet``) and prove it against torch.

``renderer_unet.onnx`` takes ``i_orig`` (B, 4, H, W) and gives ``rgba`` (B, 4, H, W); with
``with_plate`` also ``i_backg`` -> ``i_out`` (``exporters/wrappers.RendererExport``). B, H and W
are symbolic, but H and W must be multiples of ``size_multiple`` (metadata; 256 for the five
levels of factor 4): the graph up-samples by the constant factor, which onnxruntime keeps in its
fast blocked layout. The metadata also carries the architecture, the size it was trained at,
its FLOPs per frame at that size, the perceptual term it was trained with and the data hash.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from avatar_runtime.bundle.manifest import Role
from exporters.onnx_export import ExportError, export_onnx
from exporters.parity import ParityReport, check_parity
from exporters.wrappers import RendererExport
from training.models.renderer_unet import NeuralRenderer, renderer_flops


def io_names(with_plate: bool) -> tuple[list[str], list[str]]:
    """(input names, output names) of the exported renderer."""
    if with_plate:
        return ["i_orig", "i_backg"], ["rgba", "i_out"]
    return ["i_orig"], ["rgba"]


def export_renderer(model: NeuralRenderer, out: str | Path, *, size: int,
                    meta: dict[str, Any] | None = None, with_plate: bool = False,
                    name: str | None = None) -> tuple[Path, ParityReport]:
    """Export to ``out/renderer_unet.onnx`` (or ``name``) and check parity at ``size``^2 on
    batch 1 and 2; returns (path, report).

    Raises:
        ExportError: ``size`` is not a multiple of the model's ``size_multiple``, or the export
            or its checks fail.
        ParityError: ORT and torch differ by more than 1e-4.
    """
    role = Role.RENDERER_UNET
    if size % model.unet.size_multiple:
        raise ExportError(f"the renderer exports at sizes that are multiples of "
                          f"{model.unet.size_multiple}, not {size}")
    wrapper = RendererExport(model.eval(), with_plate=with_plate)
    inputs, outputs = io_names(with_plate)
    example = [torch.rand(1, 4, size, size)]
    if with_plate:
        example.append(torch.rand(1, 3, size, size))
    meta = meta or {}
    net = meta.get("config", {}).get("net", {})
    path = export_onnx(
        wrapper, example, Path(out) / (name or f"{role.value}.onnx"),
        input_names=inputs, output_names=outputs,
        dynamic_axes={n: {0: "B", 2: "H", 3: "W"} for n in inputs + outputs}, role=role.value,
        metadata={
            "head": model.head, "trained_size": str(size),
            "size_multiple": str(model.unet.size_multiple),
            "gflop_per_frame": f"{renderer_flops(model, size) / 1e9:.3f}",
            "architecture": ",".join(f"{k}={v}" for k, v in sorted(net.items())),
            "perceptual": str(meta.get("perceptual", "unknown")),
            "data_hash": str(meta.get("data_hash", "unknown")),
        },
    )
    report = check_parity(wrapper, path, input_names=inputs, output_names=outputs,
                          batch_sizes=(1, 2), sizes={"H": size, "W": size})
    return path, report


class _Feeds:
    """An onnxruntime ``CalibrationDataReader`` over a list of input dicts."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


def quantize_renderer(src: str | Path, dst: str | Path,
                      calibration: list[dict[str, np.ndarray]], *, keep_ends: bool = False
                      ) -> Path:
    """Static int8 quantization of an exported renderer, QDQ format (the form onnxruntime runs
    with VNNI / AMX kernels on x86): int8 weights per output channel, uint8 activations with
    min-max ranges from ``calibration`` (feeds of real I_orig frames, e.g. 32 training frames).
    The head (tanh, softmax, composite) stays float: only Conv inputs are quantized. With
    ``keep_ends`` the first and the last Conv (image in, the 6 output logits) stay float too."""
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src, dst = Path(src), Path(dst)
    pre = dst.with_name(dst.stem + ".pre.onnx")
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    convs = [n.name for n in onnx.load(str(pre)).graph.node if n.op_type == "Conv"
             and "smooth" not in n.name]
    exclude = [convs[0], convs[-1]] if keep_ends and convs else []
    try:
        quantize_static(str(pre), str(dst), _Feeds(calibration), quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        per_channel=True, op_types_to_quantize=["Conv"],
                        nodes_to_exclude=exclude)
    finally:
        pre.unlink(missing_ok=True)
    return dst
