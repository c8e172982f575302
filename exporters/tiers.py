"""Add a quality tier to an existing bundle: export its refiner and rewrite the manifest.

``python -m exporters tier --bundle avatars/default --artifacts artifacts/renderer_light``
exports the light tier's renderer (``training/distill_renderer.py``) to
``models/renderer_unet_light.onnx`` with the exporter's parity check, lists it in the manifest
(file sha256, component contract, provenance with the tier's evaluation), validates the new
manifest, and proves the bundle renders in that tier before it replaces the old manifest. The
other files are untouched, so the full tier stays bit-identical. A full rebuild
(``avatar export``) picks the tier up from ``artifacts/renderer_light`` by itself.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from avatar_runtime.bundle.manifest import MANIFEST_NAME, Manifest, Role
from exporters.bundle import component_entry, file_entry
from exporters.renderer import export_renderer


def _write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def add_light_tier(bundle: str | Path, artifacts: str | Path) -> dict[str, Any]:
    """Export ``artifacts``' renderer as the bundle's ``renderer_unet_light``; returns a report.

    Raises:
        ExportError / ParityError: the export or its parity check failed.
        AvatarError: the bundle does not load or render in the new tier (manifest unchanged).
    """
    from avatar_runtime.session.engine import Engine
    from training.train_renderer import load_renderer

    root = Path(bundle)
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    role = Role.RENDERER_UNET_LIGHT.value
    model, meta = load_renderer(artifacts, "renderer")
    size = int(manifest["output_size"][0])
    path, report = export_renderer(model, root / "models", size=size, meta=meta,
                                   name=f"{role}.onnx")
    entry = file_entry(root, path)
    manifest["files"] = sorted([f for f in manifest["files"] if f["path"] != entry["path"]]
                               + [entry], key=lambda f: f["path"])
    manifest["components"][role] = component_entry(path, Role.RENDERER_UNET_LIGHT)
    prov = manifest.setdefault("provenance", {})
    prov.setdefault("training", {})["renderer_light"] = meta.get("config")
    prov.setdefault("data", {})["renderer_light"] = meta.get("data_hash")
    metrics = prov.setdefault("metrics", {})
    metrics["renderer_light"] = meta.get("evaluation", {})
    metrics.setdefault("onnx_parity_max_abs_error", {})[role] = report.max_abs_error
    old = (root / MANIFEST_NAME).read_bytes()  # the loader refuses unlisted files: keep it here
    _write(root / MANIFEST_NAME, Manifest.model_validate(manifest).to_json().encode())
    try:
        with Engine(root, "cpu", size=size, tier="light") as engine:
            frame = engine.render(np.zeros((1, 518), np.float32))
        if frame.shape != (1, size, size, 4):
            raise AssertionError(f"the light tier rendered {frame.shape}")
    except BaseException:
        _write(root / MANIFEST_NAME, old)
        raise
    return {"path": str(path), "bytes": entry["size"], "parity": report.max_abs_error,
            "evaluation": meta.get("evaluation", {})}
