"""Runtime profiles: the named presets that decide render size, ONNX Runtime providers and threads.

``avatar_runtime`` never reads the environment (STYLE.md section 4): a caller picks a profile by
name and passes the ``Profile`` to ``load_bundle`` / the session. Two profiles exist:

* ``cpu``: 256 x 256 frames, ``CPUExecutionProvider`` only, two intra-op threads, batch 1;
* ``paper``: 512 x 512 frames, CUDA first, one intra-op thread (the GPU does the work), batch 4.

The ``paper`` profile never falls back to the CPU in silence: ``OnnxModel`` raises if onnxruntime
offers no ``CUDAExecutionProvider`` (install ``onnxruntime-gpu``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

HEAVY_ROLES = frozenset({"renderer_unet"})
"""Component roles that get the profile's full ``ort_threads`` (``Profile.for_role``). The light
tier's refiner (``renderer_unet_light``) is not one: on one thread it leaves the other core to
the decoders and rasterizer beside it, and the pipeline gave 30-39 frames/s against 25-29 on two
(three alternating start-up calibrations on an AVX2 EPYC, docs/performance.md; not measured on
an AVX-512 Xeon, where the choice may differ)."""


@dataclass(frozen=True)
class Profile:
    """How the runtime runs a bundle on one kind of machine.

    Raises:
        ValueError: a field is out of range (checked in ``__post_init__``).
    """

    name: str
    """Registry key, e.g. ``"cpu"``."""

    size: int
    """Render size in pixels (square frames), e.g. 256."""

    ort_providers: tuple[str, ...]
    """ONNX Runtime execution providers, in priority order; the first one must be honoured."""

    ort_threads: int
    """``intra_op_num_threads`` of every ORT session (``inter_op`` is always 1)."""

    batch: int
    """Frames per kernel call in the render stages."""

    def __post_init__(self) -> None:
        """Refuse values no session could run with."""
        if not self.name:
            raise ValueError("A profile needs a non-empty name.")
        if self.size < 1:
            raise ValueError(f"Profile {self.name!r} has size {self.size}, which is not positive.")
        if not self.ort_providers:
            raise ValueError(f"Profile {self.name!r} names no ONNX Runtime provider.")
        if self.ort_threads < 1:
            raise ValueError(f"Profile {self.name!r} has ort_threads {self.ort_threads} (< 1).")
        if self.batch < 1:
            raise ValueError(f"Profile {self.name!r} has batch {self.batch} (< 1).")

    def for_role(self, role: str) -> Profile:
        """The profile one component runs with: the renderer gets ``ort_threads``; the small
        models (face decoders, animation net, priors, style decoder) get one thread, which is as
        fast for them (4.6 ms per face decoder either way) and leaves the other core to the
        renderer beside them (docs/performance.md)."""
        if role in HEAVY_ROLES or self.ort_threads == 1:
            return self
        return dataclasses.replace(self, ort_threads=1)

    @property
    def needs_cuda(self) -> bool:
        """Whether this profile asks ONNX Runtime for the CUDA provider."""
        return "CUDAExecutionProvider" in self.ort_providers


PROFILES: dict[str, Profile] = {
    "cpu": Profile("cpu", 256, ("CPUExecutionProvider",), 2, 1),
    "paper": Profile("paper", 512, ("CUDAExecutionProvider", "CPUExecutionProvider"), 1, 4),
}
"""The named profiles; ``get_profile`` looks them up."""


def get_profile(name: str) -> Profile:
    """Return the profile registered under ``name``.

    Args:
        name: a key of ``PROFILES`` (``"cpu"`` or ``"paper"``).

    Returns:
        The frozen ``Profile``.

    Raises:
        ValueError: no profile has that name; the message lists the known ones.
    """
    try:
        return PROFILES[name]
    except KeyError:
        known = ", ".join(sorted(PROFILES))
        raise ValueError(f"Unknown profile {name!r}; choose one of: {known}.") from None


def resolve_profile(profile: Profile | str, *, allow_cpu_fallback: bool = False) -> Profile:
    """The profile to run with on this machine.

    A profile that needs CUDA is returned as is when onnxruntime offers the CUDA provider. When
    it does not, the result is an error, unless ``allow_cpu_fallback`` is set: then the same
    profile on ``CPUExecutionProvider`` (named ``<name>-cpu-fallback``, so logs and benchmarks
    say what ran).

    Raises:
        ValueError: an unknown profile name.
        OnnxModelError: CUDA is needed, missing, and no fallback was allowed.
    """
    import onnxruntime as ort

    from avatar_runtime.errors import OnnxModelError

    p = get_profile(profile) if isinstance(profile, str) else profile
    if not p.needs_cuda or "CUDAExecutionProvider" in ort.get_available_providers():
        return p
    if not allow_cpu_fallback:
        raise OnnxModelError(
            f"Profile {p.name!r} needs CUDAExecutionProvider, but this onnxruntime has none; "
            "install onnxruntime-gpu on a machine with an NVIDIA driver, use the cpu profile, or "
            "allow the CPU fallback explicitly."
        )
    return Profile(f"{p.name}-cpu-fallback", p.size, ("CPUExecutionProvider",), 2, p.batch)
