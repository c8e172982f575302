"""The head model: mesh, UVs, the 6 PCA expression blendshapes and the texture regions.

This is the numpy data that training (synthetic actor, renderer training) and the runtime
(rasterizer) share, so both see exactly the same geometry. The generator that builds it lives in
``training/head/``; a real capture would write the same arrays.

Conventions (also in ``docs/head.md``):

* Head coordinates are metres, right-handed: +x toward the actor's left (the viewer's right when
  facing the head), +y up, +z out of the face. The origin is the head pivot, between the ear canals;
  a pose rotates about it.
* ``uvs`` are (u, v) with v measured from the *top* row of the atlas image, the same convention as
  the manifest's UV rectangles. The texture is uploaded top row first, so GL samples it directly.
* Blendshapes are differential: ``vertices(b) = neutral + sum_k b[k] * blendshapes[k]``. They
  are the first 6 right-singular vectors of the (uncentred) stack of expression deltas, scaled so
  that the weights of the full expression set have unit RMS; b = 0 is the neutral face.
* ``follow`` says how much of the head pose each vertex takes: 1 on the head, 0 on a body that
  stays put (shoulders), between on the neck. A posed vertex is
  ``follow * (R p + t) + (1 - follow) * p`` (``posed``; the rasterizer does the same). A head
  written without it follows fully.

Files: ``save_npz``/``load_npz`` read and write plain arrays only (``allow_pickle=False``), so
loading a bundle's head never unpickles.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from avatar_runtime.bundle.manifest import UVRect
from avatar_runtime.errors import HeadModelError
from avatar_runtime.render.camera import rotation_matrix

if TYPE_CHECKING:
    from avatar_runtime.bundle.loader import Bundle

#: Number of PCA blendshapes the runtime animates (paper Sec. 5: "six expression shapes").
N_BLENDSHAPES = 6

#: Format tag stored in the npz, bumped when the arrays change meaning.
HEAD_FORMAT = 1


@dataclass(frozen=True, eq=False)
class HeadModel:
    """A procedural or captured head: neutral mesh, blendshapes and texture regions.

    Attributes:
        vertices: (V, 3) float32, neutral positions in metres.
        normals: (V, 3) float32, unit normals of the neutral mesh.
        uvs: (V, 2) float32, texture coordinates in [0, 1], v from the top.
        faces: (F, 3) uint32, counter-clockwise seen from outside.
        blendshapes: (6, V, 3) float32, PCA expression shapes (position deltas per unit weight).
        blendshape_normals: (6, V, 3) float32, first-order normal deltas per unit weight.
        part: (V,) uint8, index into ``part_names`` (cranium, face, neck, ears, ...).
        part_names: names of the parts.
        expression_names: names of the full expression set the PCA was computed from.
        expressions: (E, V, 3) float32, the full set of expression deltas (the synthetic actor
            animates these; the runtime only needs the 6 blendshapes).
        expr_to_b: (E, 6) float32, least-squares projection of full expression weights w onto the
            blendshape weights: ``b = w @ expr_to_b``.
        mouth_rect: UV rectangle of the mouth region (lips, teeth, tongue, cavity).
        eyes_rect: UV rectangle of the eye region (both eyes, lids, brows).
        atlas_size: (width, height) of the texture atlas in pixels the rects are snapped to.
        follow: (V,) float32 in [0, 1], the share of the head pose each vertex takes (module
            docstring); None means 1 everywhere.
    """

    vertices: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    blendshapes: np.ndarray
    blendshape_normals: np.ndarray
    part: np.ndarray
    part_names: tuple[str, ...]
    expression_names: tuple[str, ...]
    expressions: np.ndarray
    expr_to_b: np.ndarray
    mouth_rect: UVRect
    eyes_rect: UVRect
    atlas_size: tuple[int, int]
    follow: np.ndarray | None = None

    def __post_init__(self) -> None:
        v = self.vertices.shape[0]
        if self.follow is None:
            object.__setattr__(self, "follow", np.ones(v, np.float32))
        e = len(self.expression_names)
        expected = {
            "vertices": (v, 3),
            "normals": (v, 3),
            "uvs": (v, 2),
            "blendshapes": (N_BLENDSHAPES, v, 3),
            "blendshape_normals": (N_BLENDSHAPES, v, 3),
            "part": (v,),
            "expressions": (e, v, 3),
            "expr_to_b": (e, N_BLENDSHAPES),
            "follow": (v,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise HeadModelError(f"head array {name!r} has shape {got}, expected {shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise HeadModelError(
                f"head array 'faces' has shape {self.faces.shape}, expected (F, 3)"
            )
        if self.faces.size and int(self.faces.max()) >= v:
            raise HeadModelError("head array 'faces' indexes a vertex that does not exist")
        if int(self.part.max(initial=0)) >= len(self.part_names):
            raise HeadModelError("head array 'part' names a part that is not in 'part_names'")
        if not np.all((self.follow >= 0.0) & (self.follow <= 1.0)):
            raise HeadModelError("head array 'follow' has values outside [0, 1]")

    @property
    def n_vertices(self) -> int:
        """Number of vertices."""
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of triangles."""
        return int(self.faces.shape[0])

    def part_mask(self, name: str) -> np.ndarray:
        """Return a (V,) bool mask of the vertices of part ``name``."""
        if name not in self.part_names:
            raise KeyError(f"unknown head part {name!r}; known: {', '.join(self.part_names)}")
        return self.part == self.part_names.index(name)

    def deform(self, b: np.ndarray) -> np.ndarray:
        """Return the (V, 3) vertex positions for blendshape weights ``b`` (6,), on the CPU.

        The rasterizer does the same blend in its vertex shader; this is for tests and training.
        """
        b = np.asarray(b, dtype=np.float32).reshape(N_BLENDSHAPES)
        return self.vertices + np.tensordot(b, self.blendshapes, axes=1)

    def posed(self, points: np.ndarray, pose: np.ndarray,
              normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """World positions (V, 3) of this head's vertices at ``points`` (V, 3) under the 6-D
        ``pose``, each taking its ``follow`` share of it; with ``normals`` (V, 3), theirs too
        (blended the same way, not renormalised)."""
        pose = np.asarray(pose, np.float64).reshape(6)
        rot, f = rotation_matrix(pose[:3]), self.follow.astype(np.float64)[:, None]
        p = np.asarray(points, np.float64)
        world = p + f * (p @ rot.T + pose[3:] - p)
        if normals is None:
            return world, None
        n = np.asarray(normals, np.float64)
        return world, n + f * (n @ rot.T - n)

    def expression_to_b(self, w: np.ndarray) -> np.ndarray:
        """Project full expression weights ``w`` (..., E) onto blendshape weights (..., 6)."""
        return np.asarray(w, dtype=np.float32) @ self.expr_to_b

    def save_npz(self, path: str | Path) -> None:
        """Write the head as a compressed npz of plain arrays (no pickled objects)."""
        arrays: dict[str, np.ndarray] = {"format": np.array(HEAD_FORMAT, dtype=np.int32)}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, UVRect):
                arrays[f.name] = np.array(value.as_tuple(), dtype=np.float64)
            elif isinstance(value, tuple) and value and isinstance(value[0], str):
                arrays[f.name] = np.array(value, dtype=np.str_)
            else:
                arrays[f.name] = np.asarray(value)
        np.savez_compressed(path, **arrays)

    @classmethod
    def load_npz(cls, path: str | Path) -> HeadModel:
        """Read a head written by ``save_npz``.

        Raises:
            HeadModelError: the file is not a readable npz, has object arrays, or lacks arrays.
        """
        name = Path(path).name
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise HeadModelError(
                f"{name} is not a readable npz of plain arrays: {exc}", path
            ) from exc
        fmt = int(arrays.pop("format", -1))
        if fmt != HEAD_FORMAT:
            raise HeadModelError(f"{name} has head format {fmt}, expected {HEAD_FORMAT}", path)
        missing = [f.name for f in fields(cls) if f.name not in arrays and f.name != "follow"]
        if missing:
            raise HeadModelError(f"{name} lacks the arrays {', '.join(missing)}", path)
        kwargs: dict[str, object] = {}
        float_arrays = ("vertices", "normals", "uvs", "blendshapes", "blendshape_normals")
        for f in fields(cls):
            if f.name not in arrays:
                continue  # "follow": a head written before bodies follows fully
            a = arrays[f.name]
            if f.name in ("mouth_rect", "eyes_rect"):
                kwargs[f.name] = UVRect(
                    **dict(zip(("u0", "v0", "u1", "v1"), map(float, a), strict=True))
                )
            elif f.name in ("part_names", "expression_names"):
                kwargs[f.name] = tuple(str(s) for s in a)
            elif f.name == "atlas_size":
                kwargs[f.name] = (int(a[0]), int(a[1]))
            elif f.name == "faces":
                kwargs[f.name] = a.astype(np.uint32)
            elif f.name == "part":
                kwargs[f.name] = a.astype(np.uint8)
            elif f.name in float_arrays or f.name in ("expressions", "expr_to_b", "follow"):
                kwargs[f.name] = np.ascontiguousarray(a, dtype=np.float32)
        try:
            return cls(**kwargs)  # type: ignore[arg-type]
        except HeadModelError as exc:
            raise HeadModelError(f"{name}: {exc}", path) from exc


def load_atlas(path: str | Path) -> np.ndarray:
    """Read a texture atlas PNG as an (H, W, 4) uint8 RGBA array.

    Raises:
        HeadModelError: the file is not a readable image.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGBA"), dtype=np.uint8).copy()
    except (OSError, UnidentifiedImageError) as exc:
        raise HeadModelError(f"{Path(path).name} is not a readable PNG image: {exc}", path) from exc


def load_head(bundle: Bundle) -> tuple[HeadModel, np.ndarray]:
    """Read a verified bundle's head mesh and atlas and check they agree with its manifest.

    Returns:
        ``(head, atlas)``, the atlas as (H, W, 4) uint8.

    Raises:
        HeadModelError: unreadable files, or rectangles / atlas size that differ from the manifest.
    """
    spec = bundle.manifest.head
    head = HeadModel.load_npz(bundle.path_of(spec.mesh))
    atlas = load_atlas(bundle.path_of(spec.atlas))
    for name, rect in (("mouth_rect", spec.mouth_rect), ("eyes_rect", spec.eyes_rect)):
        if not np.allclose(getattr(head, name).as_tuple(), rect.as_tuple(), atol=1e-9):
            raise HeadModelError(
                f"{spec.mesh} has {name} {getattr(head, name).as_tuple()} but manifest.json says "
                f"{rect.as_tuple()}",
                spec.mesh,
            )
    if (atlas.shape[1], atlas.shape[0]) != tuple(head.atlas_size):
        raise HeadModelError(
            f"{spec.atlas} is {atlas.shape[1]}x{atlas.shape[0]} but {spec.mesh} was made for a "
            f"{head.atlas_size[0]}x{head.atlas_size[1]} atlas",
            spec.atlas,
        )
    return head, atlas


def vertex_normals(
    vertices: np.ndarray, faces: np.ndarray, weld: np.ndarray | None = None
) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        weld: optional (V,) group ids; vertices of one group (UV-seam copies of one point) get the
            same normal, so seams do not show in the shading.

    Returns:
        (V, 3) float32 unit normals (zero-area neighbourhoods get +z).
    """
    v = vertices.astype(np.float64)
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), length = 2 * area
    groups = np.arange(len(v)) if weld is None else weld
    n_groups = int(groups.max()) + 1
    acc = np.zeros((n_groups, 3))
    for k in range(3):
        np.add.at(acc, groups[faces[:, k]], fn)
    n = acc[groups]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(length > 1e-20, n / np.maximum(length, 1e-20), np.array([0.0, 0.0, 1.0]))
    return n.astype(np.float32)
