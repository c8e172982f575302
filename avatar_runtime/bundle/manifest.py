"""The bundle schema: the one pydantic model of ``manifest.json`` (DESIGN.md section 3).

Everything a bundle holds is described here: the file list with sha256 and size, the ONNX
components with their tensor contracts, the head files and UV rectangles, the backgrounds and the
serving camera, the style presets and the provenance. The loader (``loader.py``) checks the files
on disk against this model; the exporters write it. All models are frozen and forbid unknown keys,
so a typo in a bundle is an error, not a silently ignored field.

Paths inside the manifest are POSIX paths relative to the bundle root. ``check_relpath`` is the one
place that decides whether a path string is safe; it runs at parse time, before any file is opened.
"""

from __future__ import annotations

import json
import re
from enum import StrEnum
from pathlib import PurePosixPath
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    StrictInt,
    StrictStr,
    ValidationError,
    model_validator,
)

from avatar_runtime.errors import ManifestError

MANIFEST_NAME = "manifest.json"
"""File name of the manifest at the bundle root; it is the one file the manifest does not list."""

ALLOWED_EXTENSIONS = frozenset({".onnx", ".json", ".npz", ".png"})
"""File types a bundle may contain (lower case, compared exactly)."""

MAX_PATH_LENGTH = 255
_SEGMENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")
NAME_PATTERN = r"^[a-z0-9][a-z0-9_-]{0,63}$"
_SYMBOL = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

# Attribute docstrings feed the JSON schema (``Manifest.model_json_schema()``).
_CONFIG = ConfigDict(
    extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True
)


def path_problem(path: str, extensions: frozenset[str] | None = ALLOWED_EXTENSIONS) -> str | None:
    """Return why ``path`` is not a safe bundle-relative path (a clause), or None when it is safe.

    ``check_relpath`` documents the rules; this form suits callers that raise their own error.
    """
    if not path:
        return "the path is empty"
    if len(path) > MAX_PATH_LENGTH:
        return f"the path is longer than {MAX_PATH_LENGTH} characters"
    if "\\" in path:
        return f"path {path!r} contains a backslash"
    if path.startswith("/"):
        return f"path {path!r} is absolute"
    for segment in path.split("/"):
        if segment in (".", ".."):
            return f"path {path!r} has a {segment!r} segment"
        if not segment:
            return f"path {path!r} has an empty segment"
        if not _SEGMENT.fullmatch(segment):
            return (
                f"path {path!r} has segment {segment!r}, which is not made of letters, digits,"
                " '.', '_' and '-' starting with a letter, digit or '_'"
            )
    suffix = PurePosixPath(path).suffix
    if extensions is not None and suffix not in extensions:
        allowed = ", ".join(sorted(extensions))
        return f"path {path!r} has extension {suffix or '(none)'!r}, not one of {allowed}"
    return None


def check_relpath(
    path: str, *, extensions: frozenset[str] | None = ALLOWED_EXTENSIONS
) -> PurePosixPath:
    """Check that ``path`` is a safe POSIX path relative to a bundle root.

    Safe means: not empty, at most 255 characters, no backslash, not absolute, no ``.``, ``..`` or
    empty segment, segments made of ``[A-Za-z0-9._-]`` that do not start with ``.`` or ``-``, and
    (unless ``extensions`` is None) an extension from the allowlist. Such a path joined to a root
    can only name something inside that root, unless a symlink on disk says otherwise (the loader
    refuses symlinks).

    Args:
        path: the candidate path string.
        extensions: allowed suffixes, or None to skip the extension check (zip directory members).

    Returns:
        The path as a ``PurePosixPath``.

    Raises:
        ManifestError: the path is not safe; the message quotes it.
    """
    problem = path_problem(path, extensions)
    if problem is not None:
        raise ManifestError(f"{MANIFEST_NAME} names an unsafe path: {problem}.", path=MANIFEST_NAME)
    return PurePosixPath(path)


def _relpath(path: str) -> str:
    problem = path_problem(path, ALLOWED_EXTENSIONS)
    if problem is not None:
        raise ValueError(problem)
    return path


def _suffix_is(*suffixes: str) -> AfterValidator:
    def check(path: str) -> str:
        if PurePosixPath(path).suffix not in suffixes:
            raise ValueError(f"path {path!r} must end with {' or '.join(suffixes)}")
        return path

    return AfterValidator(check)


RelPath = Annotated[str, AfterValidator(_relpath)]
OnnxPath = Annotated[RelPath, _suffix_is(".onnx")]
NpzPath = Annotated[RelPath, _suffix_is(".npz")]
PngPath = Annotated[RelPath, _suffix_is(".png")]
Name = Annotated[str, Field(pattern=NAME_PATTERN)]
Size = Annotated[int, Field(ge=64, le=2048, multiple_of=2)]
Unit = Annotated[float, Field(ge=0.0, le=1.0)]
Vec3 = tuple[float, float, float]


class Role(StrEnum):
    """What an ONNX component does in the pipeline; the keys of ``Manifest.components``."""

    FACE_MOUTH_DECODER = "face_mouth_decoder"
    FACE_EYES_DECODER = "face_eyes_decoder"
    ANIMATION_NET = "animation_net"
    EYES_PRIOR_DECODER = "eyes_prior_decoder"
    POSE_PRIOR_DECODER = "pose_prior_decoder"
    STYLE_DECODER_2D = "style_decoder_2d"
    RENDERER_UNET = "renderer_unet"
    RENDERER_UNET_LIGHT = "renderer_unet_light"
    """Optional: the lighter quality tier's refiner (``Engine.TIERS``), same contract."""
    STYLE_ENCODER = "style_encoder"
    """Optional: ``x`` (B, T, 518) -> ``z_style`` (B, 128), for styles from an example
    (``avatar_runtime/session/named_styles.py``); bundles exported before 2026-12-22 lack it."""


class Dims(BaseModel):
    """Latent and parameter sizes; schema version 1 fixes them to the paper's values.

    mouth 256 (``x_mouth``), eyes 256 (``z_eyes``), pose 6, style 128 (``z_style``) and 6 expression
    blendshapes. Any other value is a schema error: a bundle with other sizes needs a new
    ``schema_version``.
    """

    model_config = _CONFIG

    mouth: Literal[256] = 256
    eyes: Literal[256] = 256
    pose: Literal[6] = 6
    style: Literal[128] = 128
    blendshapes: Literal[6] = 6


class FileEntry(BaseModel):
    """One file of the bundle: where it is, its sha256 (lower-case hex) and its size in bytes."""

    model_config = _CONFIG

    path: RelPath
    """POSIX path relative to the bundle root (see ``check_relpath``)."""
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    """Lower-case hex SHA-256 of the file's bytes."""
    size: Annotated[int, Field(ge=0)]
    """Size in bytes."""


def _dim(dim: int | str) -> int | str:
    if isinstance(dim, int) and dim < 1:
        raise ValueError(f"fixed dimension {dim} must be at least 1")
    if isinstance(dim, str) and not _SYMBOL.fullmatch(dim):
        raise ValueError(f"symbolic dimension {dim!r} is not an identifier")
    return dim


class TensorSpec(BaseModel):
    """Shape and dtype of one ONNX input or output.

    ``shape`` holds ints (fixed sizes, >= 1) and identifiers (symbolic sizes such as ``"B"`` or
    ``"T"``, named as in the exporter's ``dynamic_axes``).
    """

    model_config = _CONFIG

    shape: list[Annotated[StrictInt | StrictStr, AfterValidator(_dim)]] = Field(max_length=8)
    """Sizes per axis: ints >= 1 or identifiers for symbolic sizes."""
    dtype: Literal["float32", "float16", "int64", "int32", "uint8", "bool"]
    """Element type, numpy spelling."""


TensorMap = Annotated[dict[Annotated[str, Field(min_length=1)], TensorSpec], Field(min_length=1)]


class ComponentSpec(BaseModel):
    """One ONNX model: its file, its input/output contract and, optionally, its default opset."""

    model_config = _CONFIG

    path: OnnxPath
    """The ``.onnx`` file (listed in ``files``)."""
    inputs: TensorMap
    """Input name -> spec; the session's inputs must be exactly these."""
    outputs: TensorMap
    """Output name -> spec; the session's outputs must be exactly these."""
    opset: Annotated[int, Field(ge=1)] | None = None
    """Default-domain opset the file must import, when given."""


class UVRect(BaseModel):
    """A rectangle of the texture atlas in UV units, all in [0, 1], ``u0 < u1`` and ``v0 < v1``.

    ``v`` is measured from the TOP of the atlas image (image row order), so ``v0`` is the top edge:
    the same convention as the head mesh UVs (``avatar_runtime.render.head``).
    """

    model_config = _CONFIG

    u0: Unit
    v0: Unit
    u1: Unit
    v1: Unit

    @model_validator(mode="after")
    def _ordered(self) -> UVRect:
        if not (self.u0 < self.u1 and self.v0 < self.v1):
            raise ValueError("a UV rectangle needs u0 < u1 and v0 < v1")
        return self

    def pixels(self, width: int, height: int) -> tuple[int, int, int, int]:
        """Return ``(x, y, w, h)`` of the rectangle on a width x height image (y from the top)."""
        x0, y0 = round(self.u0 * width), round(self.v0 * height)
        x1, y1 = round(self.u1 * width), round(self.v1 * height)
        return x0, y0, x1 - x0, y1 - y0

    def as_tuple(self) -> tuple[float, float, float, float]:
        """Return ``(u0, v0, u1, v1)``."""
        return (self.u0, self.v0, self.u1, self.v1)


class HeadSpec(BaseModel):
    """The head files and the atlas regions the mouth and eyes decoders paint."""

    model_config = _CONFIG

    mesh: NpzPath
    """npz with vertices, UVs and the expression blendshapes (loaded with allow_pickle=False)."""
    atlas: PngPath
    """The static texture atlas."""
    mouth_rect: UVRect
    """Where the mouth decoder's texture goes in the atlas."""
    eyes_rect: UVRect
    """Where the eyes decoder's texture goes in the atlas."""


class Camera(BaseModel):
    """A pinhole camera in the OpenCV convention (x right, y down, z forward), world -> camera.

    A world point ``p`` (metres) maps to ``R @ p + t`` in camera coordinates and to pixel
    ``(fx * x / z + cx, fy * y / z + cy)`` on the ``width`` x ``height`` grid the intrinsics refer
    to. ``rotation`` must be orthonormal with determinant +1 (within 1e-5).
    """

    model_config = _CONFIG

    width: Annotated[int, Field(ge=1, le=16384)]
    """Width in pixels of the grid the intrinsics refer to."""
    height: Annotated[int, Field(ge=1, le=16384)]
    """Height in pixels of the grid the intrinsics refer to."""
    fx: Annotated[float, Field(gt=0.0)]
    """Focal length along x, pixels."""
    fy: Annotated[float, Field(gt=0.0)]
    """Focal length along y, pixels."""
    cx: float
    """Principal point x, pixels from the left edge."""
    cy: float
    """Principal point y, pixels from the top edge."""
    rotation: tuple[Vec3, Vec3, Vec3]
    """World -> camera rotation ``R``, row-major."""
    translation: Vec3
    """World -> camera translation ``t``, metres."""
    near: Annotated[float, Field(gt=0.0)] = 0.05
    """Near clip distance, metres."""
    far: float = 10.0
    """Far clip distance, metres (> near)."""

    @model_validator(mode="after")
    def _check(self) -> Camera:
        if not self.near < self.far:
            raise ValueError(f"near {self.near} must be smaller than far {self.far}")
        r = self.rotation
        for i in range(3):
            for j in range(3):
                dot = sum(r[i][k] * r[j][k] for k in range(3))
                if abs(dot - (1.0 if i == j else 0.0)) > 1e-5:
                    raise ValueError("rotation is not orthonormal (R @ R.T != I within 1e-5)")
        det = (
            r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
        )
        if abs(det - 1.0) > 1e-5:
            raise ValueError(f"rotation has determinant {det:.6g}, not +1 (a reflection)")
        return self


class StylePreset(BaseModel):
    """A named style: its ``z_style`` vector, optionally its point in the 2-D style space."""

    model_config = _CONFIG

    z_style: list[float]
    """The style vector; its length must equal ``dims.style``; finite values only."""
    point_2d: tuple[float, float] | None = None
    """The preset's point in the 2-D style space of ``style_decoder_2d``, if it has one."""
    description: str = ""
    """Free text for people."""


class StyleMapSpec(BaseModel):
    """The style-map picture (paper Fig. 2D map) and where the 2-D style space lies on it.

    ``box`` is the pixel rectangle ``(left, top, width, height)`` of the image that ``extent``
    ``(x0, x1, y0, y1)`` covers: x0 at the left edge, x1 at the right, y1 at the top, y0 at the
    bottom; a click at pixel (px, py) inside it is the point
    ``(x0 + (px - left) / width * (x1 - x0), y1 - (py - top) / height * (y1 - y0))``.
    """

    model_config = _CONFIG

    image: PngPath
    """The picture (listed in ``files``)."""
    extent: tuple[float, float, float, float]
    """``(x0, x1, y0, y1)`` of the 2-D style space shown, x0 < x1 and y0 < y1."""
    box: tuple[StrictInt, StrictInt, StrictInt, StrictInt]
    """``(left, top, width, height)`` in pixels of the part of the image that ``extent`` spans."""

    @model_validator(mode="after")
    def _ordered(self) -> StyleMapSpec:
        x0, x1, y0, y1 = self.extent
        if not (x0 < x1 and y0 < y1):
            raise ValueError("a style map extent needs x0 < x1 and y0 < y1")
        if min(self.box) < 0 or self.box[2] < 1 or self.box[3] < 1:
            raise ValueError("a style map box needs left, top >= 0 and width, height >= 1")
        return self


class Provenance(BaseModel):
    """Who made the bundle, from what, and how well it scored; ``created_at`` needs a timezone."""

    model_config = _CONFIG

    producer: Annotated[str, Field(min_length=1)]
    """The tool that wrote the bundle, e.g. ``"exporters.bundle_writer"``."""
    version: Annotated[str, Field(min_length=1)]
    """The producer's package version."""
    git_commit: str | None
    """Commit of the code that trained and exported, when known."""
    created_at: AwareDatetime
    """When the bundle was written, with a timezone."""
    training: dict[str, Any] = {}
    """Resolved training configs."""
    data: dict[str, Any] = {}
    """Data set description and hashes."""
    metrics: dict[str, Any] = {}
    """Evaluation results."""


class Manifest(BaseModel):
    """The schema of ``manifest.json`` (schema version 1).

    Every file of the bundle except the manifest is listed exactly once in ``files``; components,
    head files and backgrounds refer to files by that path, and each such path must be listed.
    """

    model_config = _CONFIG

    schema_version: Literal[1]
    """Bumped whenever a field changes meaning."""
    name: Name
    """Bundle name: lower-case letters, digits, '_' and '-', at most 64 characters."""
    fps: Literal[25]
    """Frame rate the models were trained at; ``pts`` counts frames at this rate."""
    output_size: tuple[Size, Size]
    """(width, height) of the rendered frames; each even and in 64..2048."""
    viseme_set: Annotated[str, Field(pattern=r"^[a-z0-9_]{1,32}$")]
    """Name of the viseme inventory the animation net expects, e.g. ``"ovr15"``."""
    dims: Dims = Dims()
    """Latent sizes (fixed by schema version 1)."""
    files: list[FileEntry]
    """Every file of the bundle except manifest.json, each exactly once."""
    components: dict[Role, ComponentSpec] = {}
    """ONNX models by role; a bundle may ship any subset."""
    head: HeadSpec
    """Head mesh, texture atlas and the atlas rectangles the decoders paint."""
    backgrounds: Annotated[dict[Name, PngPath], Field(min_length=1)]
    """Camera name -> background plate (at least one)."""
    camera: Camera
    """The serving camera."""
    cameras: dict[Name, Camera] = {}
    """Extra named capture cameras."""
    styles: dict[Name, StylePreset] = {}
    """Named style presets."""
    default_style: Name | None = None
    """The preset a session starts in (a key of ``styles``); None: the first preset."""
    motion_bank: NpzPath | None = None
    """Eye and head motion of the training performances in the priors' latent space, which the
    runtime replays over the animation net (``avatar_runtime/animation/motion.py``); without it
    the head only moves as much as the net predicts."""
    style_map: StyleMapSpec | None = None
    """The style-map picture and its axes, for a client that picks styles by clicking."""
    provenance: Provenance
    """Producer, training config, data and metrics."""

    @model_validator(mode="after")
    def _cross_check(self) -> Manifest:
        seen: set[str] = set()
        for entry in self.files:
            if entry.path == MANIFEST_NAME:
                raise ValueError(f"files must not list {MANIFEST_NAME} itself")
            # Case-folded, so a bundle unpacked on a case-insensitive file system stays the same.
            key = entry.path.casefold()
            if key in seen:
                raise ValueError(f"file {entry.path!r} is listed more than once")
            seen.add(key)
        listed = {entry.path for entry in self.files}
        for where, path in self.referenced_paths():
            if path not in listed:
                raise ValueError(f"{where} refers to {path!r}, which files does not list")
        if self.default_style is not None and self.default_style not in self.styles:
            raise ValueError(f"default_style {self.default_style!r} is not a key of styles")
        for name, style in self.styles.items():
            if len(style.z_style) != self.dims.style:
                raise ValueError(
                    f"style {name!r} has {len(style.z_style)} values, not dims.style"
                    f" = {self.dims.style}"
                )
        return self

    def referenced_paths(self) -> list[tuple[str, str]]:
        """Return ``(field, path)`` for every path the manifest refers to outside ``files``."""
        refs = [(f"components.{role.value}.path", c.path) for role, c in self.components.items()]
        refs += [("head.mesh", self.head.mesh), ("head.atlas", self.head.atlas)]
        refs += [(f"backgrounds.{name}", path) for name, path in self.backgrounds.items()]
        if self.motion_bank is not None:
            refs.append(("motion_bank", self.motion_bank))
        if self.style_map is not None:
            refs.append(("style_map.image", self.style_map.image))
        return refs

    def entry(self, path: str) -> FileEntry:
        """Return the ``files`` entry for ``path``.

        Raises:
            ManifestError: ``files`` does not list ``path``.
        """
        for entry in self.files:
            if entry.path == path:
                return entry
        raise ManifestError(f"{MANIFEST_NAME} does not list {path!r}.", path=MANIFEST_NAME)

    @classmethod
    def load_json(cls, data: str | bytes, path: str = MANIFEST_NAME) -> Manifest:
        """Parse and validate manifest JSON.

        Args:
            data: the JSON text or bytes.
            path: the file name to put in error messages.

        Returns:
            The validated manifest.

        Raises:
            ManifestError: the text is not JSON or does not match the schema; the one-sentence
                message gives the location and reason of the first problem.
        """
        try:
            return cls.model_validate_json(data)
        except ValidationError as exc:
            raise ManifestError(_summary(exc, path), path=path) from None

    def to_json(self) -> str:
        """Return the manifest as JSON with sorted keys and an indent of 2, newline-terminated."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, indent=2) + "\n"


def _summary(exc: ValidationError, path: str) -> str:
    """Make one sentence from the first error of a pydantic ``ValidationError``."""
    errors = exc.errors(include_url=False, include_input=False)
    first = errors[0]
    message = str(first["msg"]).removeprefix("Value error, ").rstrip(".")
    if first["type"] == "json_invalid":
        return f"{path} is not valid JSON: {message}."
    loc = ".".join(str(part) for part in first["loc"])
    more = len(errors) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{path} is invalid{f' at {loc}' if loc else ''}: {message}{tail}."
