"""The avatars a server holds: each bundle of the bundle directory, verified, loaded and warmed.

A sub-directory of ``Settings.bundles`` with a ``manifest.json`` is one avatar; its directory
name is the avatar id (a bundle directory itself may be given, then it is the only avatar).
Loading runs the runtime's full verification (checksums, paths, ONNX policy), one warm-up
render and the calibration (``avatar_runtime.session.capacity``: the quality tier this machine
holds in real time and how many sessions), off the event loop. The choice is logged and
exported (``/readyz``, ``/metrics``). A bundle that fails is reported by ``/readyz`` with its
reason and is not served; the others are. Readiness needs at least one avatar.
"""

from __future__ import annotations

import asyncio
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.errors import AvatarError
from avatar_runtime.session import Engine
from avatar_runtime.session.capacity import Capacity, calibrate
from server.errors import NotFound, Unavailable
from server.metrics import Metrics
from server.protocol import VIDEO_FORMATS
from server.settings import Settings

log = logging.getLogger("server")
AVATAR_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


@dataclass
class Avatar:
    """One loaded avatar: its id, engine and the summary ``GET /v1/avatars/{id}`` returns."""

    id: str
    path: Path
    engine: Engine
    warmup_ms: float

    @property
    def capacity(self) -> Capacity:
        """The engine's start-up calibration."""
        return self.engine.capacity

    def summary(self) -> dict[str, Any]:
        m = self.engine.manifest
        styles = [{"name": name, "point": None if p.point_2d is None else list(p.point_2d),
                   "description": p.description} for name, p in m.styles.items()]
        out: dict[str, Any] = {"id": self.id, "name": m.name, "fps": m.fps,
                               "width": self.engine.size[0], "height": self.engine.size[1],
                               "default_style": self.engine.default_style, "styles": styles,
                               "named_styles": self.engine.named_styles.names(),
                               "styles_from_examples": self.engine.named_styles.encoder
                               is not None,
                               "formats": list(VIDEO_FORMATS), "tier": self.engine.tier}
        sm = m.style_map
        out |= {
            "dims": m.dims.model_dump(),
            "viseme_set": m.viseme_set,
            "profile": self.engine.profile.name,
            "style_map": None if sm is None else {
                "url": f"/v1/avatars/{self.id}/style-map.png", "extent": list(sm.extent),
                "box": list(sm.box)},
        }
        return out

    def style_map_png(self) -> bytes:
        sm = self.engine.manifest.style_map
        if sm is None:
            raise NotFound(f"avatar {self.id!r} has no style map")
        return self.engine.bundle.path_of(sm.image).read_bytes()


def bundle_dirs(root: Path) -> list[Path]:
    """The bundle directories under ``root`` (``root`` itself if it is one), by name."""
    if (root / "manifest.json").is_file():
        return [root]
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and (p / "manifest.json").is_file()
                  and AVATAR_ID.match(p.name))


def load_avatar(path: Path, settings: Settings, metrics: Metrics) -> Avatar:
    """Verify, load and warm one bundle (blocking; seconds)."""
    import time

    from avatar_runtime.bundle.manifest import Manifest

    manifest = Manifest.load_json((path / "manifest.json").read_bytes())
    engine = Engine(path, settings.profile, allow_cpu_fallback=settings.allow_cpu_fallback,
                    size=manifest.output_size[0])
    try:
        engine.frontend.max_chars = settings.max_text_chars
        t0 = time.perf_counter()
        frames = engine.render(np.zeros((1, 518), np.float32))
        if frames.shape[-1] != 4:
            raise AvatarError(f"warm-up of {path.name} gave frames of shape {frames.shape}")
        warmup_ms = (time.perf_counter() - t0) * 1e3
        engine.idle.enabled = settings.idle_loops
        engine.named_styles.cap = settings.max_named_styles
        capacity = calibrate_avatar(engine, settings)
        log.info("avatar %s: %s", path.name, capacity.describe())
        if not capacity.realtime:
            log.warning("avatar %s cannot be served in real time on this machine: %s",
                        path.name, capacity.describe())
        engine.times.reset()
        engine.times.listeners.append(metrics.observe_stage)
        return Avatar(path.name, path, engine, warmup_ms)
    except BaseException:
        engine.close()
        raise


def calibrate_avatar(engine: Engine, settings: Settings) -> Capacity:
    """Measure the tiers and set the engine's; a forced ``settings.tier`` is measured alone."""
    tiers = None if settings.tier == "auto" else [settings.tier]
    if tiers and settings.tier not in engine.refiners:
        raise AvatarError(f"AVATAR_TIER={settings.tier} but this bundle has the tiers "
                          f"{', '.join(engine.refiners)}")
    engine.capacity = calibrate(engine, seconds=settings.calibrate_s,
                                duty=settings.capacity_duty, tiers=tiers)
    return engine.capacity


class Avatars:
    """Every avatar of the bundle directory, and the load failures (``/readyz``)."""

    def __init__(self, settings: Settings, metrics: Metrics) -> None:
        self.settings, self.metrics = settings, metrics
        self.loaded: dict[str, Avatar] = {}
        self.failed: dict[str, str] = {}
        self.done = False

    async def load(self) -> None:
        """Load every bundle, one after another, off the event loop."""
        dirs = bundle_dirs(self.settings.bundles)
        if not dirs:
            self.failed["*"] = f"no avatar bundle (a directory with manifest.json) in " \
                               f"{self.settings.bundles}"
            self.metrics.bundle_failures.inc()
        for path in dirs:
            try:
                avatar = await asyncio.to_thread(load_avatar, path, self.settings, self.metrics)
            except (AvatarError, OSError, ValueError) as exc:
                self.failed[path.name] = str(exc)
                self.metrics.bundle_failures.inc()
                log.error("avatar %s not served: %s", path.name, exc)
                continue
            self.loaded[avatar.id] = avatar
            log.info("avatar %s ready (%d px, warm-up %.0f ms)", avatar.id,
                     avatar.engine.size[0], avatar.warmup_ms)
        self.done = True

    def get(self, avatar_id: str) -> Avatar:
        """The avatar; 503 while none is loaded (still loading, or every bundle failed)."""
        if not self.loaded:
            raise Unavailable("no avatar is loaded: " + ("; ".join(
                f"{a}: {why}" for a, why in self.failed.items()) if self.done else "loading")[:400],
                code="bundle_invalid" if self.done else "loading", retry_after_s=5)
        avatar = self.loaded.get(avatar_id)
        if avatar is None:
            known = ", ".join(sorted(self.loaded)) or "none"
            raise NotFound(f"no avatar {avatar_id[:64]!r}; this server has: {known}")
        return avatar

    def max_sessions(self) -> int:
        """The session limit in force: the setting, or (``auto``) what the most expensive
        avatar's calibration holds; 1 before any avatar is loaded."""
        calibrated = min((a.capacity.max_sessions for a in self.loaded.values()), default=1)
        if self.settings.max_sessions == "auto":
            return calibrated
        if self.loaded and self.settings.max_sessions > calibrated:
            log.warning("AVATAR_MAX_SESSIONS=%d exceeds the %d sessions this machine was "
                        "measured to hold at %.0f%% speaking duty", self.settings.max_sessions,
                        calibrated, 100 * self.settings.capacity_duty)
        return self.settings.max_sessions

    @property
    def default_id(self) -> str | None:
        if "default" in self.loaded:
            return "default"
        return next(iter(self.loaded), None)

    def close(self) -> None:
        for avatar in self.loaded.values():
            avatar.engine.close()
        self.loaded.clear()
