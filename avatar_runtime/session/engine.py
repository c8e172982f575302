"""``Engine``: one bundle loaded for one profile, shared by every session of a process.

It owns what must exist once per bundle (STYLE.md): the ONNX sessions, the one GL thread, the
text frontend, the TTS engine and the idle loops (``avatar_runtime.session.idle``). A frame is
two stages:

* ``prepare(params)``: the face decoders (one ORT thread each: they are no faster on two) and the
  rasterizer;
* ``refine(raster)``: the neural renderer of the engine's quality *tier* (the profile's threads).

``submit(params, deadline)`` runs them on the process's ``FrameScheduler`` (two workers shared by
every engine and session, earliest deadline first), so frame k+1 is decoded and rasterized while
frame k is refined. ``render(params)`` is the same, synchronous: (N, 518) animation parameters
-> (N, H, W, 4) uint8 RGBA with the matte. ``z_style(style)`` turns a preset, vector or 2-D
point into a ``z_style``.

Tiers: ``full`` is the bundle's ``renderer_unet``; a bundle may also carry lighter refiners
(``renderer_unet_light``: the ``light`` tier). ``TIERS`` orders them best first;
``avatar_runtime.session.capacity.calibrate`` measures them at start-up and sets ``tier``.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any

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
from avatar_runtime.session.idle import IdleLoops
from avatar_runtime.session.named_styles import StyleLibrary
from avatar_runtime.session.scheduler import FrameScheduler, acquire_shared, release_shared
from avatar_runtime.session.utterance import StyleValue
from avatar_runtime.text.frontend import TextFrontend
from avatar_runtime.text.sentences import MAX_TEXT_CHARS

MOUTH, EYES, POSE = slice(0, 256), slice(256, 512), slice(512, 518)
TIERS: dict[str, Role] = {"full": Role.RENDERER_UNET, "light": Role.RENDERER_UNET_LIGHT}
"""Quality tiers, best first, and the bundle role of each one's refiner."""
NEUTRAL_PRESET = "neutral"
"""The preset an intensity of 0 goes to, where a bundle has it (``Engine.neutral_z``)."""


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
        scheduler: the render workers; default: the process's shared ``FrameScheduler``.
        tier: the quality tier to start in (default ``full``; ``calibrate`` may change it).

    Raises:
        BundleError: the bundle or one of its files does not verify.
        GLUnavailableError: no headless EGL context (names the packages to install).
    """

    def __init__(self, bundle: Bundle | str | Path, profile: Profile | str = "cpu", *,
                 allow_cpu_fallback: bool = False, tts: TTSEngine | None = None,
                 renderer: str | Path | None = None, size: int | None = None,
                 scheduler: FrameScheduler | None = None, tier: str = "full") -> None:
        self.profile = resolve_profile(profile, allow_cpu_fallback=allow_cpu_fallback)
        self._owns_scheduler = scheduler is None
        self.scheduler = scheduler
        self.refiners: dict[str, Refiner] = {}
        self.capacity: Any = None
        """The last calibration (``avatar_runtime.session.capacity.Capacity``), or None."""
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
            self.tier = tier
        except BaseException:
            self.close()
            raise

    @property
    def tier(self) -> str:
        """The quality tier frames are refined in (a key of ``refiners``)."""
        return self._tier

    @tier.setter
    def tier(self, name: str) -> None:
        if name not in self.refiners:
            raise ParameterError(f"this avatar has no {name!r} quality tier; it has: "
                                 f"{', '.join(self.refiners)}")
        if getattr(self, "_tier", name) != name:
            self.idle.clear()  # loops were drawn by the other tier's refiner
        self._tier = name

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
        self.named_styles = StyleLibrary(
            model(Role.STYLE_ENCODER) if Role.STYLE_ENCODER in b.manifest.components else None,
            set(b.manifest.styles), self.fps)
        """Styles from an example, by name, for this process (``named_styles.py``)."""
        if renderer is None:
            for name, role in TIERS.items():
                if role in b.manifest.components:
                    self.refiners[name] = Refiner(model(role))
        else:
            from avatar_runtime.bundle.onnx_model import OnnxModel

            self.refiners["full"] = Refiner(OnnxModel(
                renderer, profile=p.for_role(Role.RENDERER_UNET), label=Path(renderer).name))
        self.motion = (None if b.manifest.motion_bank is None else
                       MotionBank.load(b.path_of(b.manifest.motion_bank), self.animator.fields))
        for name, refiner in list(self.refiners.items()):
            if self.size[0] % refiner.size_multiple:
                if name == "full":
                    raise ParameterError(f"the renderer takes sizes that are multiples of "
                                         f"{refiner.size_multiple} px, not {self.size[0]}")
                del self.refiners[name]  # a lighter tier that cannot run at this size
        self.raster = RasterThread.from_bundle(b, self.size)
        self.frontend = TextFrontend(fps=self.fps, max_chars=MAX_TEXT_CHARS)
        if self.scheduler is None:
            self.scheduler = acquire_shared(max(1, p.batch))
        self.idle = IdleLoops(self)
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

    @property
    def aligner(self) -> Any:
        """The process's ``speech.Aligner`` (for audio input), made on first use."""
        from avatar_runtime.speech import default_aligner

        return default_aligner()

    @property
    def neutral_z(self) -> np.ndarray:
        """The (128,) ``z_style`` an intensity of 0 gives: the preset named ``neutral`` where
        the bundle has one (the evaluator names presets after the hidden styles), else zeros,
        the style encoder's prior mean (a captured actor's presets have no names)."""
        preset = self.manifest.styles.get(NEUTRAL_PRESET)
        return (np.zeros(128, np.float32) if preset is None
                else np.asarray(preset.z_style, np.float32))  # fmt: skip

    def z_style(self, style: StyleValue | None) -> np.ndarray:
        """The (128,) float32 ``z_style`` of ``style`` (None: the bundle's default preset; for a
        bundle without presets, zeros, the style encoder's prior mean), at its intensity i:
        ``(1 - i) neutral_z + i z``, exact at i = 0 and i = 1.

        Raises:
            ParameterError: an unknown preset, or no style given to a bundle without presets.
        """
        z = self._z_of(style)
        i = 1.0 if style is None else style.intensity
        if i == 1.0:
            return z
        return ((1.0 - i) * self.neutral_z + np.float32(i) * z).astype(np.float32)

    def _z_of(self, style: StyleValue | None) -> np.ndarray:
        if style is None:
            if self.default_style is None:
                return np.zeros(128, np.float32)
            style = StyleValue(preset=self.default_style)
        if style.preset is not None:
            preset = self.manifest.styles.get(style.preset)
            if preset is not None:
                return np.asarray(preset.z_style, np.float32)
            named = self.named_styles.get(style.preset)
            if named is None:
                known = ", ".join([*sorted(self.manifest.styles),
                                   *self.named_styles.names()]) or "none"
                raise ParameterError(f"unknown style preset {style.preset!r}; this avatar has: "
                                     f"{known}")
            return named.z_style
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

    def submit(self, params: np.ndarray, deadline: float | None = None, *,
               fault: BaseException | None = None) -> Future[np.ndarray]:
        """``render(params)`` on the scheduler by ``deadline`` (``time.monotonic`` seconds;
        None: now); returns its future. ``fault`` (a debug hook): the refine stage raises it in
        the render worker instead, as a failing model would, for this job only."""
        assert self.scheduler is not None
        when = time.monotonic() if deadline is None else deadline
        if fault is not None:
            def failing(raster: np.ndarray) -> np.ndarray:
                raise fault

            return self.scheduler.submit(params, (self.prepare, failing), when, key=object())
        return self.scheduler.submit(params, (self.prepare, self.refine), when, key=self)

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
        rgba = self.refiners[self._tier](raster)
        self.times.add("refine", (time.perf_counter() - t0) * 1e3, len(raster))
        return rgba

    def close(self) -> None:
        """Release the scheduler and stop the GL thread; close the bundle if this engine
        loaded it."""
        if getattr(self, "idle", None) is not None:
            self.idle.clear()
        if self.scheduler is not None:
            self.scheduler.cancel(self)  # e.g. idle loops still queued
            if self._owns_scheduler:
                release_shared(self.scheduler)
            self.scheduler = None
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

