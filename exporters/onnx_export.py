"""The one torch -> ONNX export helper every model goes through (STYLE.md section 7, item 9).

``export_onnx`` puts the module in eval mode, exports with the TorchScript exporter
(``dynamo=False``: torch 2.13's default dynamo path needs onnxscript, which we do not ship) at a
fixed opset, with named inputs and outputs (the paper's names: ``z_mouth``, ``b``, ``x_mouth`` ...)
and symbolic axes, checks the model with ``onnx.checker``, stamps ``metadata_props`` (role, bundle
schema version, git commit, producer, plus anything the caller adds) so a stray ``.onnx`` stays
self-describing, and saves it as ONE file: external data is refused by the bundle loader, so it is
never written. ``tensor_specs`` reads the file back into the manifest's tensor specs, so a bundle
describes the file that was actually written, not what someone typed.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import onnx
import torch

from avatar_runtime.errors import AvatarError
from training.provenance import git_commit

OPSET = 17
#: The bundle manifest's schema version these exports are made for.
SCHEMA_VERSION = 1
PRODUCER = "style-avatar exporters"

_ONNX_DTYPES = {
    onnx.TensorProto.FLOAT: "float32",
    onnx.TensorProto.FLOAT16: "float16",
    onnx.TensorProto.INT64: "int64",
    onnx.TensorProto.INT32: "int32",
    onnx.TensorProto.UINT8: "uint8",
    onnx.TensorProto.BOOL: "bool",
}


class ExportError(AvatarError):
    """A model could not be exported, or its ONNX file is not what a bundle may hold."""


def export_onnx(
    module: torch.nn.Module,
    example_inputs: Sequence[torch.Tensor],
    path: str | Path,
    *,
    input_names: Sequence[str],
    output_names: Sequence[str],
    dynamic_axes: Mapping[str, Mapping[int, str]],
    role: str,
    metadata: Mapping[str, str] | None = None,
    opset: int = OPSET,
) -> Path:
    """Export ``module`` to the single ONNX file ``path`` and return the path.

    Args:
        module: the torch module (exported in eval mode, without gradients).
        example_inputs: one tensor per input, in ``input_names`` order.
        path: the ``.onnx`` file to write.
        input_names, output_names: tensor names, the paper's symbols.
        dynamic_axes: tensor name -> {axis: symbolic name}, e.g. ``{"z_mouth": {0: "B"}}``.
        role: the bundle role (``face_mouth_decoder`` ...), stored in ``metadata_props``.
        metadata: more ``metadata_props`` (e.g. the training run).
        opset: the ONNX opset.

    Raises:
        ExportError: the export fails, the checker rejects the model, or names disagree.
    """
    if len(example_inputs) != len(input_names):
        raise ExportError(f"{len(example_inputs)} example inputs for {len(input_names)} names")
    unknown = set(dynamic_axes) - set(input_names) - set(output_names)
    if unknown:
        raise ExportError(f"dynamic_axes names tensors that are not inputs or outputs: {unknown}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Restore each submodule's own mode afterwards: ``module.train(flag)`` would set the whole
    # tree, turning the dropout of an eval-mode model inside a fresh wrapper back on.
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    try:
        with torch.no_grad(), warnings.catch_warnings():
            # We choose the TorchScript exporter on purpose (see the module docstring); it and
            # its internals warn that they are deprecated on every call.
            warnings.simplefilter("ignore", DeprecationWarning)
            # A replicate pad's pad list is reversed by a Slice with step -1, which the
            # exporter leaves unfolded; harmless (parity is checked on the file).
            warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")
            torch.onnx.export(
                module,
                tuple(example_inputs),
                str(path),
                input_names=list(input_names),
                output_names=list(output_names),
                dynamic_axes={k: dict(v) for k, v in dynamic_axes.items()},
                opset_version=opset,
                do_constant_folding=True,
                dynamo=False,
            )
            ref = module(*example_inputs)
            ref = (ref,) if isinstance(ref, torch.Tensor) else tuple(ref)
    except Exception as exc:  # torch raises many types; keep the reason
        raise ExportError(f"torch.onnx.export failed for {role}: {exc}") from exc
    finally:
        for m, mode in modes:
            m.training = mode
    model = onnx.load(str(path))
    got_in = [i.name for i in model.graph.input]
    got_out = [o.name for o in model.graph.output]
    if got_in != list(input_names) or got_out != list(output_names) or len(ref) != len(got_out):
        raise ExportError(
            f"{path.name} has inputs {got_in} and outputs {got_out}, expected "
            f"{list(input_names)} and {list(output_names)}"
        )
    _fix_static_dims(ref, model, dynamic_axes)
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"the exported {path.name} fails the ONNX checker: {exc}") from exc
    props = {
        "role": role,
        "schema_version": str(SCHEMA_VERSION),
        "git_commit": git_commit() or "unknown",
        "producer": PRODUCER,
        **(metadata or {}),
    }
    onnx.helper.set_model_props(model, {k: str(v) for k, v in props.items()})
    onnx.save_model(model, str(path), save_as_external_data=False)
    return path


def _fix_static_dims(
    ref: tuple[torch.Tensor, ...],
    model: onnx.ModelProto,
    dynamic_axes: Mapping[str, Mapping[int, str]],
) -> None:
    """Write the example's sizes into every output axis not declared dynamic.

    The tracer names the output axes of shape ops (reshape, view) symbolically although they
    are fixed; the manifest's tensor specs, and the loader's check, need the real sizes.
    """
    for value, tensor in zip(model.graph.output, ref, strict=True):
        dims = value.type.tensor_type.shape.dim
        if len(dims) != tensor.dim():
            raise ExportError(
                f"output {value.name!r} has rank {len(dims)} in ONNX but {tensor.dim()} in torch"
            )
        for axis, dim in enumerate(dims):
            if axis not in dynamic_axes.get(value.name, {}):
                dim.Clear()
                dim.dim_value = int(tensor.shape[axis])


def metadata_props(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file."""
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


def tensor_specs(path: str | Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """``(inputs, outputs)`` of an ONNX file as manifest ``TensorSpec`` dicts
    (``{"shape": [...], "dtype": ...}``; symbolic sizes by name)."""
    model = onnx.load(str(path), load_external_data=False)

    def spec(values) -> dict[str, dict]:
        out = {}
        for v in values:
            t = v.type.tensor_type
            if t.elem_type not in _ONNX_DTYPES:
                raise ExportError(
                    f"{Path(path).name}: tensor {v.name!r} has an unsupported "
                    f"element type {t.elem_type}"
                )
            shape = [d.dim_param if d.dim_param else int(d.dim_value) for d in t.shape.dim]
            out[v.name] = {"shape": shape, "dtype": _ONNX_DTYPES[t.elem_type]}
        return out

    return spec(model.graph.input), spec(model.graph.output)


def random_inputs(
    path: str | Path, rng: np.random.Generator, *, sizes: Mapping[str, int] | None = None
) -> dict[str, np.ndarray]:
    """Fresh standard-normal float inputs for every input of ``path``; symbolic sizes come from
    ``sizes`` (default 2 each)."""
    inputs, _ = tensor_specs(path)
    sizes = dict(sizes or {})
    out = {}
    for name, s in inputs.items():
        if s["dtype"] not in ("float32", "float16"):
            raise ExportError(f"random_inputs only makes float inputs; {name!r} is {s['dtype']}")
        shape = [sizes.get(d, 2) if isinstance(d, str) else d for d in s["shape"]]
        out[name] = rng.standard_normal(shape).astype(s["dtype"])
    return out
