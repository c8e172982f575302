"""``Engine``: one bundle loaded for one profile, shared by every session of a process.

It owns what must exist once per process (STYLE.md): the ONNX sessions, the one GL thread, the
text frontend and the TTS engine, and two compute workers that every session's frames go
through in turn, a two-stage pipeline:

* ``prepare(params)``: the face decoders (one ORT thread each: they are no faster on two) and the
  rasterizer, on the *prepare* worker;
* ``refine(raster)``: the neural renderer (the profile's threads), on the *refine* worker.

``submit(params)`` chains the two, so frame k+1 is decoded and rasterized while frame k is
refined: on two cores that raises the cpu profile from about 20 frames per second (the stages one
after another) to 26 (docs/performance.md). More workers would only oversubscribe the cores.
``render(params)`` is the same, synchronous: (N, 518) animation parameters -> (N, H, W, 4) uint8
RGBA with the matte. ``z_style(style)`` turns a preset, vector or 2-D point into a ``z_style``.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from avatar_runtime.animation.animator import Animator
from avatar_runtime.animation.motion import MotionBank
from avatar_runtime.audio.tts import EspeakTTS, TTSEngine
from avatar_runtime.bundle.loader import Bundle, load_bundle
from avatar_runtime.bundle.manifest import Role
from avatar_runtime.errors import ParameterError
from avatar_runtime.profiles import Profile, resolve_profile
from avatar_runtime.render.raster import RasterThread
from avatar_runtime.render.refine import Refiner
from avatar_runtime.session.utterance import StyleValue
from avatar_runtime.text.frontend import TextFrontend

MOUTH, EYES, POSE = slice(0, 256), slice(256, 512), slice(512, 518)


class StageTimes:
    """Milliseconds spent per stage and frames per stage, summed (thread-safe).

    ``listeners`` are called with ``(stage, ms, frames)`` for every batch (e.g. the server's
    metrics); they run on the worker thread and must be quick."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.ms: dict[str, float] = defaultdict(float)
        self.frames: dict[str, int] = defaultdict(int)
        self.listeners: list[Callable[[str, float, int], None]] = []

    def add(self, stage: str, ms: float, frames: int) -> None:
        with self._lock:
            self.ms[stage] += ms
            self.frames[stage] += frames
        for listener in self.listeners:
            listener(stage, ms, frames)

    def per_frame(self) -> dict[str, float]:
        """Stage -> mean ms per frame."""
        with self._lock:
            return {k: self.ms[k] / max(self.frames[k], 1) for k in self.ms}

    def reset(self) -> None:
        with self._lock:
            self.ms.clear()
            self.frames.clear()


class Engine:
    """A bundle's models, ready to animate and render.

    Args:
        bundle: a verified ``Bundle``, or a bundle path to load (and own).
        profile: a ``Profile`` or its name (``cpu``, ``paper``).
        allow_cpu_fallback: let a CUDA profile run on the CPU when CUDA is missing (else that is
            an error, ``resolve_profile``).
        tts: a TTS engine; None: espeak-ng, created on first use.
        renderer: another ``renderer_unet`` ONNX file to refine with (the benchmark's reference
            path); default: the bundle's.
        size: frame width and height in pixels; default: the profile's (``cpu`` 256, ``paper``
            512). The models are fully convolutional; a bundle made for another size (e.g. the
            128 px tiny test bundle) is best run at its ``output_size``.

    Raises:
        BundleError: the bundle or one of its files does not verify.
        GLUnavailableError: no headless EGL context (names the packages to install).
    """

    def __init__(self, bundle: Bundle | str | Path, profile: Profile | str = "cpu", *,
                 allow_cpu_fallback: bool = False, tts: TTSEngine | None = None,
                 renderer: str | Path | None = None, size: int | None = None) -> None:
        self.profile = resolve_profile(profile, allow_cpu_fallback=allow_cpu_fallback)
        self._owns_bundle = not isinstance(bundle, Bundle)
        self.bundle = load_bundle(bundle, self.profile) if self._owns_bundle else bundle
        self.times = StageTimes()
        self._tts = tts
        self._tts_lock = threading.Lock()
        self.raster: RasterThread | None = None
        if size is not None and size < 16:
            raise ParameterError(f"a frame size of {size} px is too small")
        self.size = (size or self.profile.size,) * 2
        try:
            self._load(renderer)
        except BaseException:
            self.close()
            raise

    def _load(self, renderer: str | Path | None) -> None:
        b, p = self.bundle, self.profile
        model = lambda role: b.model(role, p)  # noqa: E731 (threads per role: Profile.for_role)
        self.manifest = b.manifest
        self.fps = b.manifest.fps
        self.animator = Animator(model(Role.ANIMATION_NET), model(Role.EYES_PRIOR_DECODER),
                                 model(Role.POSE_PRIOR_DECODER))
        self.mouth = model(Role.FACE_MOUTH_DECODER)
        self.eyes = model(Role.FACE_EYES_DECODER)
        self.style_2d = model(Role.STYLE_DECODER_2D)
        if renderer is None:
            self.refiner = Refiner(model(Role.RENDERER_UNET))
        else:
            from avatar_runtime.bundle.onnx_model import OnnxModel

            self.refiner = Refiner(OnnxModel(renderer, profile=p.for_role(Role.RENDERER_UNET),
                                             label=Path(renderer).name))
        self.motion = (None if b.manifest.motion_bank is None else
                       MotionBank.load(b.path_of(b.manifest.motion_bank), self.animator.fields))
        if self.size[0] % self.refiner.size_multiple:
            raise ParameterError(f"the renderer takes sizes that are multiples of "
                                 f"{self.refiner.size_multiple} px, not {self.size[0]}")
        self.raster = RasterThread.from_bundle(b, self.size)
        self.frontend = TextFrontend(fps=self.fps)
        self._prepare_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prepare")
        self._refine_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="refine")
        styles = b.manifest.styles
        self.default_style = b.manifest.default_style or next(iter(styles), None)

    @property
    def tts(self) -> TTSEngine:
        """The TTS engine (espeak-ng unless one was given), created on first use.

        Raises:
            TTSUnavailableError: libespeak-ng is missing (names the package).
        """
        with self._tts_lock:
            if self._tts is None:
                self._tts = EspeakTTS(max_chars=self.frontend.max_chars)
            return self._tts

    def z_style(self, style: StyleValue | None) -> np.ndarray:
        """The (128,) float32 ``z_style`` of ``style`` (None: the bundle's default preset; for a
        bundle without presets, zeros, the style encoder's prior mean).

        Raises:
            ParameterError: an unknown preset, or no style given to a bundle without presets.
        """
        if style is None:
            if self.default_style is None:
                return np.zeros(128, np.float32)
            style = StyleValue(preset=self.default_style)
        if style.preset is not None:
            preset = self.manifest.styles.get(style.preset)
            if preset is None:
                known = ", ".join(sorted(self.manifest.styles)) or "none"
                raise ParameterError(f"unknown style preset {style.preset!r}; this avatar has: "
                                     f"{known}")
            return np.asarray(preset.z_style, np.float32)
        if style.z_style is not None:
            return np.asarray(style.z_style, np.float32)
        point = np.asarray([style.point], np.float32)
        return self.style_2d(style_2d=point)["z_style"][0].astype(np.float32)

    def render(self, params: np.ndarray) -> np.ndarray:
        """(N, 518) parameters -> (N, H, W, 4) uint8 RGBA; alpha is the renderer's matte.

        Raises:
            ParameterError: ``params`` is not (N, 518) finite.
        """
        return self.refine(self.prepare(params))

    def submit(self, params: np.ndarray) -> Future[np.ndarray]:
        """``render(params)`` through the two workers; returns its future."""
        prepared = self._prepare_pool.submit(self.prepare, params)
        return self._refine_pool.submit(lambda: self.refine(prepared.result()))

    def prepare(self, params: np.ndarray) -> np.ndarray:
        """(N, 518) parameters -> (N, H, W, 4) uint8 raster frames (I_orig + binary mask)."""
        x = np.asarray(params, np.float32)
        if x.ndim != 2 or x.shape[1] != 518 or len(x) == 0 or not np.isfinite(x).all():
            raise ParameterError(f"params must be (N >= 1, 518) finite values, got {x.shape}")
        n = len(x)
        t0 = time.perf_counter()
        m = self.mouth(z_mouth=np.ascontiguousarray(x[:, MOUTH]))
        e = self.eyes(z_eyes=np.ascontiguousarray(x[:, EYES]))
        b = m["b_mouth"] + e["b_eyes"]
        tex_m, tex_e = _u8(m["tex_mouth"]), _u8(e["tex_eyes"])
        t1 = time.perf_counter()
        assert self.raster is not None
        raster = self.raster.render_batch(b, x[:, POSE], mouth=tex_m, eyes=tex_e).rgba
        t2 = time.perf_counter()
        self.times.add("decode", (t1 - t0) * 1e3, n)
        self.times.add("raster", (t2 - t1) * 1e3, n)
        return raster

    def refine(self, raster: np.ndarray) -> np.ndarray:
        """(N, H, W, 4) uint8 raster frames -> refined RGBA with the matte."""
        t0 = time.perf_counter()
        rgba = self.refiner(raster)
        self.times.add("refine", (time.perf_counter() - t0) * 1e3, len(raster))
        return rgba

    def close(self) -> None:
        """Stop the workers and the GL thread; close the bundle if this engine loaded it."""
        for pool in (getattr(self, "_prepare_pool", None), getattr(self, "_refine_pool", None)):
            if pool is not None:
                pool.shutdown(wait=True)
        if self.raster is not None:
            self.raster.close()
            self.raster = None
        if self._owns_bundle:
            self.bundle.close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _u8(tex: np.ndarray) -> np.ndarray:
    """Float [0, 1] textures -> uint8, rounded (as the face trainer's ``decode_params``)."""
    return (np.clip(tex, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)

