"""Avatar bundles: the manifest schema, the verifying loader and the ONNX Runtime wrapper.

``load_bundle(path)`` turns a bundle directory or ``.zip`` into a verified ``Bundle``;
``Manifest`` is the schema of its ``manifest.json``; ``OnnxModel`` runs one of its ONNX components
by input name. See ``docs/bundle.md`` for the layout and the checks.
"""

from __future__ import annotations

from avatar_runtime.bundle.loader import Bundle, load_bundle
from avatar_runtime.bundle.manifest import (
    MANIFEST_NAME,
    Camera,
    ComponentSpec,
    FileEntry,
    HeadSpec,
    Manifest,
    Role,
    StyleMapSpec,
    StylePreset,
    TensorSpec,
    UVRect,
)
from avatar_runtime.bundle.onnx_model import OnnxModel

__all__ = [
    "MANIFEST_NAME",
    "Bundle",
    "Camera",
    "ComponentSpec",
    "FileEntry",
    "HeadSpec",
    "Manifest",
    "OnnxModel",
    "Role",
    "StyleMapSpec",
    "StylePreset",
    "TensorSpec",
    "UVRect",
    "load_bundle",
]
