"""The avatar bundle writer (``avatar export``): trained checkpoints -> a verified bundle directory.

It exports the seven ONNX components (each proved against torch by its exporter), writes the
head mesh and atlas, the serving camera's background plate, the motion bank
(``training/motion_bank.py``), the style presets and a freshly rendered style map, then the
manifest with every file's sha256 and size and the provenance (configs, data hashes, metrics).
The bundle is staged in ``<out>.partial`` and moved into place only after it has been loaded
back through ``avatar_runtime`` and has rendered one utterance (``prove_bundle``), so a failed
build never leaves a half-written bundle where a server would look for one.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from avatar_runtime.bundle.manifest import MANIFEST_NAME, Manifest, Role
from avatar_runtime.render.camera import PinholeCamera
from avatar_runtime.render.head import HeadModel
from exporters.onnx_export import tensor_specs

PROVE_TEXT = "Hello, I am your assistant."
"""The utterance every new bundle must render before it is moved into place."""
STYLE_MAP_GRID, STYLE_MAP_CELL, STYLE_MAP_STRIP = 5, 96, 3
"""The bundle's style map: 5 x 5 cells, each a strip of 3 faces of 96 px."""


@dataclass
class BundleSources:
    """Everything a bundle is made from (``load_sources`` reads the committed artifacts).

    Attributes:
        face: region -> trained ``FaceVAE`` (``mouth``, ``eyes``); ``face_meta`` their metas.
        animation: the animation models (``training.animation_infer``); ``animation_meta``.
        renderer: the trained ``NeuralRenderer``; ``renderer_meta``.
        renderer_light: the lighter quality tier (``training/distill_renderer.py``) or None;
            ``renderer_light_meta``.
        params: the face model's per-frame parameters (motion bank and style-map windows).
        presets: name -> {"z_style", "point_2d", "description"}.
        head, atlas: the head model and its (H, W, 4) uint8 atlas.
        background: (H, W, 3) uint8 plate of the serving camera.
        camera: the serving camera.
        size: output frame size (square).
    """

    face: dict[str, Any]
    face_meta: dict[str, dict]
    animation: dict[str, Any]
    animation_meta: dict
    renderer: Any
    renderer_meta: dict
    params: Any
    presets: dict[str, dict]
    head: HeadModel
    atlas: np.ndarray
    background: np.ndarray
    camera: PinholeCamera
    size: int
    default_style: str | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    renderer_light: Any = None
    renderer_light_meta: dict = field(default_factory=dict)
    bank_window: int | None = None
    """Frames per motion-bank window (None: ``training.motion_bank.BANK_WINDOW``); a short
    capture's longest training segment may hold fewer."""


def load_sources(face: str | Path = "artifacts/face", animation: str | Path = "artifacts/animation",
                 renderer: str | Path = "artifacts/renderer", *, size: int | None = None,
                 background: str | Path | None = None,
                 renderer_light: str | Path | None = "artifacts/renderer_light",
                 head: tuple[HeadModel, np.ndarray] | None = None,
                 camera: PinholeCamera | None = None,
                 presets: str | Path | None = None) -> BundleSources:
    """The committed artifacts of the default avatar, as ``BundleSources`` (with the light
    quality tier when ``renderer_light`` holds one).

    ``head`` is (head model, atlas), by default the synthetic actor's (``training.head.build``);
    ``camera`` the serving camera, by default the synthetic rig's frontal one at ``size``;
    ``background`` is a plate PNG for a real capture, else the synthetic rig's frontal plate of
    the cpu dataset (seed 2026). ``presets`` is the presets JSON, by default the animation
    folder's ``presets.json``.
    """
    from training.animation_infer import load_animation_models
    from training.data.rig import background_plate, frontal_camera
    from training.face_params import load_params
    from training.head.build import build_head
    from training.models.face_vae import REGIONS
    from training.train_face import load_face_model
    from training.train_renderer import load_renderer

    face_models, face_meta = {}, {}
    for region in REGIONS:
        face_models[region], face_meta[region] = load_face_model(face, region)
    anim, anim_meta = load_animation_models(animation, "animation")
    net, net_meta = load_renderer(renderer, "renderer")
    light, light_meta = (load_renderer(renderer_light, "renderer")
                         if renderer_light is not None
                         and (Path(renderer_light) / "renderer.json").is_file() else (None, {}))
    size = size or int(net_meta.get("size", 256))
    head, atlas = head if head is not None else build_head()[:2]
    front, default_camera = frontal_camera(size)
    camera = camera or default_camera
    plate = (np.asarray(Image.open(background).convert("RGB")) if background is not None
             else background_plate(front, size, 2026))
    presets = json.loads(Path(presets or Path(animation) / "presets.json").read_text())
    metrics = {name: json.loads((Path(d) / "eval.json").read_text())
               for name, d in (("animation", animation), ("renderer", renderer))
               if (Path(d) / "eval.json").is_file()}
    metrics["face"] = {r: m.get("metrics", {}) for r, m in face_meta.items()}
    return BundleSources(
        face=face_models, face_meta=face_meta, animation=anim, animation_meta=anim_meta,
        renderer=net, renderer_meta=net_meta, params=load_params(Path(face) / "params.npz"),
        presets=presets, head=head, atlas=atlas, background=plate, camera=camera,
        size=size, default_style="neutral" if "neutral" in presets else None, metrics=metrics,
        renderer_light=light, renderer_light_meta=light_meta)


def _export_models(src: BundleSources, models_dir: Path) -> dict[str, float]:
    """All seven ONNX components into ``models_dir``; returns role -> parity max abs error."""
    from exporters.animation import export_animation
    from exporters.face import export_face_decoder
    from exporters.renderer import export_renderer

    parity = {}
    for region, model in src.face.items():
        path, report = export_face_decoder(model, region, models_dir,
                                           data_hash=src.face_meta[region].get("data_hash", "?"))
        parity[path.stem] = report.max_abs_error
    for role, (_, report) in export_animation(
            src.animation, models_dir,
            data_hash=src.animation_meta.get("data_hash", "unknown")).items():
        parity[role] = report.max_abs_error
    path, report = export_renderer(src.renderer, models_dir, size=src.size,
                                   meta=src.renderer_meta)
    parity[path.stem] = report.max_abs_error
    if src.renderer_light is not None:
        role = Role.RENDERER_UNET_LIGHT.value
        path, report = export_renderer(src.renderer_light, models_dir, size=src.size,
                                       meta=src.renderer_light_meta, name=f"{role}.onnx")
        parity[role] = report.max_abs_error
    return parity


def _style_map(src: BundleSources, path: Path) -> dict[str, Any]:
    """Render the style map over the training windows' 2D range; returns its manifest entry."""
    from training.animation_infer import style_of, style_to_2d
    from training.style_map import style_map_over
    from training.style_presets import training_windows

    z = style_of(src.animation, [src.params.x[t][a:b] for t, a, b in
                                 training_windows(src.params)])
    image, extent, box = style_map_over(
        src.animation, src.face["mouth"], src.face["eyes"], src.head, src.atlas,
        style_to_2d(src.animation, z),
        {n: np.array(p["point_2d"]) for n, p in src.presets.items()},
        grid=STYLE_MAP_GRID, cell=STYLE_MAP_CELL, strip=STYLE_MAP_STRIP)
    image.save(path, optimize=True)
    return {"image": path.name, "extent": extent, "box": box}


def component_entry(path: Path, role: Role) -> dict[str, Any]:
    """The manifest's component entry of an exported model."""
    inputs, outputs = tensor_specs(path)
    return {"path": f"models/{role.value}.onnx", "inputs": inputs, "outputs": outputs}


def file_entry(root: Path, path: Path) -> dict[str, Any]:
    data = path.read_bytes()
    return {"path": path.relative_to(root).as_posix(), "sha256": hashlib.sha256(data).hexdigest(),
            "size": len(data)}


def _package_version() -> str:
    try:
        return version("style-avatar")
    except PackageNotFoundError:
        return "0+unknown"


def write_bundle(src: BundleSources, out: str | Path, *, name: str = "default",
                 prove: bool = True) -> dict[str, Any]:
    """Build the bundle in ``<out>.partial``, prove it, then replace ``out`` with it.

    Returns:
        A report: ``{"path", "files", "bytes", "parity", "seconds", "proof"}``.

    Raises:
        ExportError / ParityError: an export or its parity check failed.
        AvatarError: the bundle did not load or render (it stays in ``<out>.partial``).
    """
    from training.motion_bank import build_motion_bank, write_motion_bank
    from training.provenance import git_commit

    t0 = time.perf_counter()
    out = Path(out)
    stage = out.with_name(out.name + ".partial")
    shutil.rmtree(stage, ignore_errors=True)
    for sub in ("models", "head", "textures", "backgrounds", "animation", "styles"):
        (stage / sub).mkdir(parents=True)
    parity = _export_models(src, stage / "models")
    src.head.save_npz(stage / "head" / "mesh.npz")
    Image.fromarray(src.atlas, "RGBA").save(stage / "textures" / "atlas.png")
    Image.fromarray(src.background, "RGB").save(stage / "backgrounds" / "front.png")
    write_motion_bank(stage / "animation" / "motion_bank.npz",
                      build_motion_bank(src.animation, src.params,
                                        **({} if src.bank_window is None
                                           else {"window": src.bank_window})))
    style_map = _style_map(src, stage / "styles" / "style_map.png")
    style_map["image"] = "styles/" + style_map["image"]
    files = sorted((p for p in stage.rglob("*") if p.is_file()), key=lambda p: p.as_posix())
    components = {}
    for role in Role:
        path = stage / "models" / f"{role.value}.onnx"
        if role == Role.RENDERER_UNET_LIGHT and not path.is_file():
            continue  # the one optional component
        components[role.value] = component_entry(path, role)
    rect = lambda r: dict(zip(("u0", "v0", "u1", "v1"), r.as_tuple(), strict=True))  # noqa: E731
    manifest = {
        "schema_version": 1, "name": name, "fps": 25, "output_size": [src.size, src.size],
        "viseme_set": "ovr15", "files": [file_entry(stage, p) for p in files],
        "components": components,
        "head": {"mesh": "head/mesh.npz", "atlas": "textures/atlas.png",
                 "mouth_rect": rect(src.head.mouth_rect), "eyes_rect": rect(src.head.eyes_rect)},
        "backgrounds": {"front": "backgrounds/front.png"},
        "camera": src.camera.as_dict(),
        "styles": {n: {"z_style": [float(v) for v in p["z_style"]],
                       "point_2d": p.get("point_2d"), "description": p.get("description", "")}
                   for n, p in src.presets.items()},
        "default_style": src.default_style,
        "motion_bank": "animation/motion_bank.npz",
        "style_map": style_map,
        "provenance": {
            "producer": "exporters.bundle", "version": _package_version(),
            "git_commit": git_commit(), "created_at": datetime.now(UTC).isoformat(),
            "training": {"face": {r: m.get("config") for r, m in src.face_meta.items()},
                         "animation": src.animation_meta.get("config"),
                         "renderer": src.renderer_meta.get("config")},
            "data": {"face": {r: m.get("data_hash") for r, m in src.face_meta.items()},
                     "animation": src.animation_meta.get("data_hash"),
                     "renderer": src.renderer_meta.get("data_hash")},
            "metrics": {**src.metrics, "onnx_parity_max_abs_error": parity},
        },
    }  # fmt: skip
    (stage / MANIFEST_NAME).write_text(Manifest.model_validate(manifest).to_json())
    proof = prove_bundle(stage) if prove else None
    if out.exists():
        shutil.rmtree(out)
    stage.rename(out)
    total = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"path": str(out), "files": len(files) + 1, "bytes": total, "parity": parity,
            "seconds": time.perf_counter() - t0, "proof": proof}


def prove_bundle(root: str | Path, text: str = PROVE_TEXT) -> dict[str, Any]:
    """Load ``root`` through the runtime (every check of ``load_bundle``) and render ``text``
    offline; returns ``{"frames", "expected", "seconds"}``.

    Raises:
        BundleError: the bundle does not verify.
        RenderError: rendering failed, or the frame count is not the utterance's.
    """
    from avatar_runtime.errors import RenderError
    from avatar_runtime.session import render_offline

    t0 = time.perf_counter()
    size = Manifest.load_json((Path(root) / MANIFEST_NAME).read_bytes()).output_size[0]
    result = render_offline(root, text, size=size)  # at the size the bundle was made for
    n, expected = len(result.frames), result.expected_frames
    if abs(n - expected) > 1 or n == 0:
        raise RenderError(f"{root}: the proof render gave {n} frames for {expected} expected")
    alpha = result.frames[..., 3]
    if not (alpha.max() == 255 and alpha.min() == 0):
        edge = np.concatenate([alpha[:, :8].ravel(), alpha[:, -8:].ravel(),
                               alpha[:, :, :8].ravel(), alpha[:, :, -8:].ravel()])  # fmt: skip
        raise RenderError(f"{root}: the proof render's matte is not a head on a clear "
                          f"background: its alpha runs {alpha.min()} to {alpha.max()} of 255, "
                          f"{float(np.median(edge)):.0f} at the median of the frame's 8 px "
                          "border; it must reach 0 on the background and 255 on the head "
                          "(the renderer's matte leaves a haze, or never fills the head)")
    return {"frames": n, "expected": expected, "seconds": round(time.perf_counter() - t0, 2)}
