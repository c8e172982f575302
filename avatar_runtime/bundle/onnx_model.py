"""``OnnxModel``: one ONNX Runtime session with the project's options, called by input name.

Like diffusers' ``OnnxRuntimeModel``, a model is called with keyword arguments named after its
inputs and returns a dict of its outputs. Inputs are checked against the session's own input list
(names, dtypes, ranks, fixed sizes) and never cast: a float64 array for a float32 input is an
error, not a silent copy. ``check_against`` compares the session with a manifest ``ComponentSpec``;
the loader calls it once per component so a bundle whose models disagree with its manifest fails
at load time, naming the file and the tensor.

Sessions use ``SessionOptions(execution_mode=ORT_SEQUENTIAL, inter_op_num_threads=1,
intra_op_num_threads=profile.ort_threads, graph_optimization_level=ORT_ENABLE_ALL)`` and the
profile's providers (STYLE.md section 3). A profile that asks for CUDA gets CUDA or an error; ORT's
own quiet fallback to the CPU is detected and refused.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from avatar_runtime.bundle.manifest import ComponentSpec, TensorSpec
from avatar_runtime.errors import OnnxModelError, ShapeError
from avatar_runtime.profiles import Profile, get_profile

ORT_TO_NP_TYPE: dict[str, np.dtype] = {
    "tensor(float)": np.dtype(np.float32),
    "tensor(float16)": np.dtype(np.float16),
    "tensor(double)": np.dtype(np.float64),
    "tensor(int64)": np.dtype(np.int64),
    "tensor(int32)": np.dtype(np.int32),
    "tensor(int16)": np.dtype(np.int16),
    "tensor(int8)": np.dtype(np.int8),
    "tensor(uint64)": np.dtype(np.uint64),
    "tensor(uint32)": np.dtype(np.uint32),
    "tensor(uint16)": np.dtype(np.uint16),
    "tensor(uint8)": np.dtype(np.uint8),
    "tensor(bool)": np.dtype(np.bool_),
}
"""ONNX Runtime type strings -> numpy dtypes (the types a bundle model may use, and a few more)."""

SPEC_TO_ORT_TYPE: dict[str, str] = {
    "float32": "tensor(float)",
    "float16": "tensor(float16)",
    "int64": "tensor(int64)",
    "int32": "tensor(int32)",
    "uint8": "tensor(uint8)",
    "bool": "tensor(bool)",
}
"""``TensorSpec.dtype`` -> ONNX Runtime type string."""

_CUDA = "CUDAExecutionProvider"


@dataclass(frozen=True)
class TensorInfo:
    """One input or output as the session reports it."""

    name: str
    type: str
    """ONNX Runtime type string, e.g. ``"tensor(float)"``."""
    shape: tuple[int | str | None, ...] | None
    """Fixed sizes as ints, symbolic sizes as their names, unnamed dynamic sizes as None."""


def _info(arg: ort.NodeArg) -> TensorInfo:
    shape = None if arg.shape is None else tuple(arg.shape)
    return TensorInfo(arg.name, arg.type, shape)


def _spec_dtype(tensor_type: str) -> str:
    for spec, ort_type in SPEC_TO_ORT_TYPE.items():
        if ort_type == tensor_type:
            return spec
    return tensor_type


def _session_options(profile: Profile) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.inter_op_num_threads = 1
    options.intra_op_num_threads = profile.ort_threads
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # A process runs several models one after another (and GL beside them): worker threads that
    # spin after each run would steal the cores from the next model (measured: 2x slower frames).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return options


def _check_providers(profile: Profile, label: str) -> None:
    available = ort.get_available_providers()
    for provider in profile.ort_providers:
        if provider in available:
            continue
        if provider == _CUDA:
            raise OnnxModelError(
                f"Profile {profile.name!r} needs {_CUDA} to run {label}, but this onnxruntime"
                " has none; install onnxruntime-gpu or use the cpu profile.",
                path=label,
            )
        raise OnnxModelError(
            f"Profile {profile.name!r} needs {provider} to run {label}, which this onnxruntime"
            f" does not offer (it has {', '.join(available)}).",
            path=label,
        )


class OnnxModel:
    """An ONNX Runtime session for one model file, called by input name.

    ``run`` on an ORT session is thread-safe, so one ``OnnxModel`` may serve many avatar sessions.
    It trusts its file: ``load_bundle`` hashes and scans a file (external data, op domains)
    before it makes an ``OnnxModel`` of it, so open untrusted files through the loader.

    Args:
        path: the ``.onnx`` file; ORT loads it from this path.
        spec: the manifest contract to check the session against, or None to skip the check.
        profile: providers and thread counts; defaults to the ``cpu`` profile.
        label: the name used in error messages (the path relative to the bundle root);
            defaults to ``path``.

    Raises:
        OnnxModelError: the profile's providers are missing, or ORT cannot load the file.
        ShapeError: ``spec`` is given and the model does not match it.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        spec: ComponentSpec | None = None,
        profile: Profile | None = None,
        *,
        label: str | None = None,
    ) -> None:
        """Create the session; see the class docstring for the arguments."""
        self.path = Path(path)
        self.profile = profile if profile is not None else get_profile("cpu")
        self.label = label if label is not None else str(path)
        _check_providers(self.profile, self.label)
        try:
            self.session = ort.InferenceSession(
                str(self.path),
                sess_options=_session_options(self.profile),
                providers=list(self.profile.ort_providers),
            )
        except Exception as exc:  # ORT raises its own pybind exception types; keep the reason.
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise OnnxModelError(
                f"ONNX Runtime cannot load {self.label}: {reason.rstrip('.')}.", path=self.label
            ) from exc
        # ORT drops a provider it cannot initialise (e.g. CUDA without its libraries) and carries
        # on with the CPU, logging only a warning; a profile's first provider is a requirement.
        wanted = self.profile.ort_providers[0]
        if wanted not in self.session.get_providers():
            hint = "; install onnxruntime-gpu with a working CUDA" if wanted == _CUDA else ""
            raise OnnxModelError(
                f"ONNX Runtime could not start {wanted} for {self.label}{hint}.", path=self.label
            )
        self.inputs: dict[str, TensorInfo] = {a.name: _info(a) for a in self.session.get_inputs()}
        self.outputs: dict[str, TensorInfo] = {a.name: _info(a) for a in self.session.get_outputs()}
        self.output_names: tuple[str, ...] = tuple(self.outputs)
        if spec is not None:
            self.check_against(spec)

    @property
    def metadata(self) -> dict[str, str]:
        """The model's ``metadata_props`` (what the exporter wrote: role, commit, receptive
        fields, ...)."""
        return dict(self.session.get_modelmeta().custom_metadata_map)

    @property
    def providers(self) -> list[str]:
        """The providers the session actually runs on, in priority order."""
        return list(self.session.get_providers())

    def check_against(self, spec: ComponentSpec) -> None:
        """Compare the session's inputs and outputs with a manifest ``ComponentSpec``.

        Names must match exactly; each tensor must have the same dtype and rank; each fixed size
        in the spec must be the same fixed size in the model, and each symbolic size in the spec
        must be symbolic (named or unnamed) in the model.

        Raises:
            ShapeError: the first mismatch, naming the file and the tensor.
        """
        self._check_side("input", spec.inputs, self.inputs)
        self._check_side("output", spec.outputs, self.outputs)

    def _check_side(
        self, side: str, specs: Mapping[str, TensorSpec], infos: Mapping[str, TensorInfo]
    ) -> None:
        missing = sorted(set(specs) - set(infos))
        extra = sorted(set(infos) - set(specs))
        if missing or extra:
            parts = []
            if missing:
                parts.append(f"lacks {side}s {missing} that manifest.json declares")
            if extra:
                parts.append(f"has {side}s {extra} that manifest.json does not declare")
            raise self._shape_error(f"{self.label} {' and '.join(parts)}")
        for name, spec in specs.items():
            info = infos[name]
            where = f"{self.label} {side} {name!r}"
            if info.type != SPEC_TO_ORT_TYPE[spec.dtype]:
                raise self._shape_error(
                    f"{where} has dtype {_spec_dtype(info.type)} in the model but {spec.dtype}"
                    " in manifest.json"
                )
            if info.shape is None or len(info.shape) != len(spec.shape):
                rank = "unknown" if info.shape is None else len(info.shape)
                raise self._shape_error(
                    f"{where} has rank {rank} in the model but {len(spec.shape)} in manifest.json"
                )
            for axis, (want, have) in enumerate(zip(spec.shape, info.shape, strict=True)):
                if isinstance(want, int) and have != want:
                    raise self._shape_error(
                        f"{where} has size {have!r} on axis {axis} in the model but {want}"
                        " in manifest.json"
                    )
                if isinstance(want, str) and isinstance(have, int):
                    raise self._shape_error(
                        f"{where} has fixed size {have} on axis {axis} in the model but symbolic"
                        f" size {want!r} in manifest.json"
                    )

    def _shape_error(self, sentence: str) -> ShapeError:
        return ShapeError(sentence + ".", path=self.label)

    def __call__(self, **inputs: np.ndarray) -> dict[str, np.ndarray]:
        """Run the model on inputs given by name.

        Args:
            **inputs: one numpy array per model input, with exactly the model's dtype.

        Returns:
            The outputs by name.

        Raises:
            ShapeError: an input is missing, unknown, not an ndarray, or has the wrong dtype,
                rank or fixed size.
        """
        missing = sorted(set(self.inputs) - set(inputs))
        if missing:
            raise self._shape_error(f"{self.label} needs input(s) {missing}, which were not given")
        extra = sorted(set(inputs) - set(self.inputs))
        if extra:
            raise self._shape_error(f"{self.label} has no input(s) named {extra}")
        for name, value in inputs.items():
            info = self.inputs[name]
            where = f"{self.label} input {name!r}"
            if not isinstance(value, np.ndarray):
                raise self._shape_error(
                    f"{where} must be a numpy array, not {type(value).__name__}"
                )
            want = ORT_TO_NP_TYPE.get(info.type)
            if want is None or value.dtype != want:
                raise self._shape_error(
                    f"{where} needs dtype {want if want is not None else info.type},"
                    f" got {value.dtype}"
                )
            if info.shape is not None:
                if value.ndim != len(info.shape):
                    raise self._shape_error(
                        f"{where} needs rank {len(info.shape)}, got shape {value.shape}"
                    )
                for axis, size in enumerate(info.shape):
                    if isinstance(size, int) and value.shape[axis] != size:
                        raise self._shape_error(
                            f"{where} needs size {size} on axis {axis}, got shape {value.shape}"
                        )
        results = self.session.run(list(self.output_names), inputs)
        return dict(zip(self.output_names, results, strict=True))

    def __repr__(self) -> str:
        """Show the file and providers."""
        return f"OnnxModel({self.label!r}, providers={self.providers})"
