"""Styles from an example: a reference performance through the bundle's style encoder, kept by
name for the life of the process.

A reference is a parameter sequence ``x`` (T, 518): what a session's sidecar streams per frame
(``x_mouth``, ``z_eyes``, pose), or a take's face parameters (``avatar style-from``). The
bundle's ``style_encoder`` (ONNX: ``x`` (B, T, 518) -> ``z_style`` (B, 128), the mean of
q(z_style | X), paper Sec. 4.2) turns it into one ``z_style``. ``StyleLibrary.add`` keeps that
under a name next to the bundle's presets, so ``say`` and ``set_style`` take it like a preset.

The encoder was trained on windows of 2.5 to 10 s, so a reference must hold at least
``MIN_REFERENCE_S``. Longer ones are fine: the encoder pools over time. ``MAX_REFERENCE_S``
bounds the work of one request. Each avatar keeps at most ``cap`` names, and a name may not
shadow a preset. The library is per process and per avatar: a restart forgets it, and a
client re-posts its references.
"""

from __future__ import annotations

import json
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.errors import ParameterError, StyleLimitError

MIN_REFERENCE_S = 2.5
"""The shortest window the style encoder was trained on (the cpu preset's ``min_s``)."""
MAX_REFERENCE_S = 60.0
"""The longest reference one request may encode (1500 frames at 25 fps)."""
DEFAULT_CAP = 32
"""Named styles per avatar (``Settings.max_named_styles``)."""
NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
PARAMS = 518


@dataclass(frozen=True)
class NamedStyle:
    """A style made from an example: its ``z_style`` and how many frames it came from."""

    name: str
    z_style: np.ndarray
    frames: int

    def summary(self) -> dict[str, Any]:
        return {"name": self.name, "frames": self.frames,
                "z_style": [float(v) for v in self.z_style]}


class StyleLibrary:
    """The named styles of one avatar (module docstring); thread-safe.

    Args:
        encoder: the bundle's ``style_encoder`` model, or None (a bundle exported before it).
        presets: the bundle's preset names, which a named style may not take.
        fps: the bundle's frame rate, for the length bounds.
        cap: the most names kept.
    """

    def __init__(self, encoder: Any, presets: set[str], fps: int, cap: int = DEFAULT_CAP) -> None:
        self.encoder, self.presets, self.fps, self.cap = encoder, set(presets), fps, cap
        self._styles: dict[str, NamedStyle] = {}
        self._lock = threading.Lock()

    @property
    def min_frames(self) -> int:
        return int(np.ceil(MIN_REFERENCE_S * self.fps))

    @property
    def max_frames(self) -> int:
        return int(MAX_REFERENCE_S * self.fps)

    def encode(self, x: Any) -> np.ndarray:
        """The (128,) float32 ``z_style`` of the reference ``x`` (T, 518).

        Raises:
            ParameterError: no encoder in the bundle, or ``x`` is not a finite (T, 518) array
                with T in [``min_frames``, ``max_frames``].
        """
        if self.encoder is None:
            raise ParameterError("this avatar's bundle has no style_encoder (bundles exported "
                                 "before 2026-12-22); re-export it with 'avatar export'")
        try:
            ref = np.asarray(x, np.float32)
        except (TypeError, ValueError):
            raise ParameterError("a reference is a list of frames of 518 numbers each") from None
        if ref.ndim != 2 or ref.shape[1] != PARAMS:
            raise ParameterError(f"a reference is (frames, {PARAMS}) parameters (x_mouth, "
                                 f"z_eyes, pose per frame), not shape {ref.shape}")
        if not np.isfinite(ref).all():
            raise ParameterError("a reference holds a NaN or infinite value")
        t = ref.shape[0]
        if t < self.min_frames:
            raise ParameterError(f"a reference of {t} frames ({t / self.fps:.2f} s) is too short: "
                                 f"the style encoder needs at least {MIN_REFERENCE_S} s "
                                 f"({self.min_frames} frames)")
        if t > self.max_frames:
            raise ParameterError(f"a reference of {t} frames is too long: at most "
                                 f"{MAX_REFERENCE_S:.0f} s ({self.max_frames} frames)")
        return self.encoder(x=ref[None])["z_style"][0].astype(np.float32)

    def add(self, name: str, x: Any) -> NamedStyle:
        """Encode ``x`` and keep it as ``name`` (replacing a named style of that name).

        Raises:
            ParameterError: a bad name, a preset's name, or a bad reference (``encode``).
            StyleLimitError: ``cap`` other names are kept already.
        """
        if not isinstance(name, str) or not NAME.match(name):
            raise ParameterError("a style name is 1-64 letters, digits, '_' or '-'")
        if name in self.presets:
            raise ParameterError(f"{name!r} is one of this avatar's presets; choose another name")
        z = self.encode(x)
        style = NamedStyle(name, z, len(x))
        with self._lock:
            if name not in self._styles and len(self._styles) >= self.cap:
                raise StyleLimitError(f"this avatar keeps {self.cap} named styles already; "
                                      "delete one first (DELETE /v1/avatars/{id}/styles/{name})")
            self._styles[name] = style
        return style

    def get(self, name: str) -> NamedStyle | None:
        with self._lock:
            return self._styles.get(name)

    def remove(self, name: str) -> bool:
        """Forget ``name``; False if it was not kept."""
        with self._lock:
            return self._styles.pop(name, None) is not None

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._styles)

    def styles(self) -> list[NamedStyle]:
        """Every named style, by name."""
        with self._lock:
            return [self._styles[n] for n in sorted(self._styles)]


def load_reference(path: str | Path, take: str | None = None) -> np.ndarray:
    """A reference (T, 518) from a file: ``.npy`` (the array), ``.npz`` (a face-parameters file
    of ``avatar face-artifacts``, its take ``take``; a lone take needs no name) or ``.json``
    (a list of frames: each 518 numbers, or a sidecar ``frame`` message with ``params``).

    Raises:
        ParameterError: the file cannot be read, or holds no such reference.
    """
    path = Path(path)
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False)
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as f:
                takes = [k.removeprefix("x.") for k in f.files if k.startswith("x.")]
                if take is None and len(takes) == 1:
                    take = takes[0]
                if take not in takes:
                    hint = "pick one with --take" if take is None else f"no take {take!r}"
                    raise ParameterError(f"{path} has the takes {', '.join(takes) or 'none'}: "
                                         f"{hint}")
                return f[f"x.{take}"].astype(np.float32)
        if path.suffix == ".json":
            frames = json.loads(path.read_text())
            if isinstance(frames, dict):
                frames = frames.get("params", frames.get("frames"))
            if not isinstance(frames, list):
                raise ParameterError(f"{path} is not a list of frames")
            return np.asarray([f["params"] if isinstance(f, dict) else f for f in frames],
                              np.float32)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, ParameterError):
            raise
        raise ParameterError(f"cannot read a reference from {path}: {exc}") from None
    raise ParameterError(f"{path}: a reference is a .npy, .npz (face parameters) or .json file")
