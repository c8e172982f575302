"""Actors: the default one is unchanged byte for byte, and a seed draws another face and look."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from avatar_runtime.render.head import HeadModel
from training.data.textures import TexturePainter
from training.head.build import build_head
from training.head.identity import DEFAULT_IDENTITY, DEV_ACTOR, Identity

DEFAULT_BUNDLE = Path(__file__).resolve().parents[2] / "avatars" / "default"


@pytest.fixture(scope="module")
def actor1():
    return build_head(Identity.from_seed(DEV_ACTOR))


def test_the_default_actor_is_the_shipped_bundles_head(head, atlas) -> None:
    """Geometry and paint byte for byte; what comes out of the SVD (LAPACK picks its kernels
    by the CPU, docs/dataset.md) to float32 rounding."""
    shipped = HeadModel.load_npz(DEFAULT_BUNDLE / "head" / "mesh.npz")
    for name in ("vertices", "normals", "uvs", "faces", "part", "expressions"):
        assert np.array_equal(getattr(head, name), getattr(shipped, name)), name
    for name in ("blendshapes", "blendshape_normals", "expr_to_b"):
        assert np.allclose(getattr(head, name), getattr(shipped, name), rtol=1e-5, atol=1e-6), name
    png = np.asarray(Image.open(DEFAULT_BUNDLE / "textures" / "atlas.png").convert("RGBA"))
    assert np.array_equal(atlas, png)
    assert DEFAULT_IDENTITY.is_default and Identity().is_default


def test_a_seed_draws_a_deterministic_identity() -> None:
    a, b = Identity.from_seed(DEV_ACTOR), Identity.from_seed(DEV_ACTOR)
    assert a == b and not a.is_default and a != Identity.from_seed(3)
    assert Identity.from_seed(0) != DEFAULT_IDENTITY  # only None is the default actor
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="actor seed"):
            Identity.from_seed(bad)  # type: ignore[arg-type]
    d = a.describe()
    assert set(d["names"]) == {"skin", "iris", "hair"} and len(d["palette"]["skin"]) == 3


def test_another_actor_has_another_face_on_the_same_mesh_and_blendshapes(head, actor1) -> None:
    other, atlas2, _ = actor1
    for name in ("faces", "uvs", "part", "blendshapes", "expressions", "expr_to_b"):
        assert np.array_equal(getattr(head, name), getattr(other, name)), name
    moved_mm = np.linalg.norm(other.vertices - head.vertices, axis=1) * 1000
    assert 1.0 < moved_mm.max() < 20.0 and np.isfinite(other.normals).all()
    # the split mouth stays closed at b = 0: vertices that are one point stay one point
    _, inv, counts = np.unique(head.vertices, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    dup = counts[inv] > 1
    first = np.empty(len(counts), np.int64)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    assert dup.sum() > 20
    assert np.array_equal(other.vertices[dup], other.vertices[first[inv[dup]]])


def test_another_actor_is_painted_in_its_own_colours_and_its_textures_match(actor1) -> None:
    other, atlas2, _ = actor1
    ident = Identity.from_seed(DEV_ACTOR)
    painter = TexturePainter(other, atlas2, ident.palette)  # its neutral repaint is the atlas
    w = np.zeros((1, len(other.expression_names)), np.float32)
    mouth, eyes = painter.paint_batch(w, np.zeros((1, 2), np.float32))
    x, y, wd, h = other.mouth_rect.pixels(*other.atlas_size)
    assert np.abs(mouth[0, ..., :3].astype(int) - atlas2[y : y + h, x : x + wd, :3]).max() <= 2
    with pytest.raises(ValueError, match="not the procedural atlas"):
        TexturePainter(other, atlas2)  # the default palette does not paint this actor
