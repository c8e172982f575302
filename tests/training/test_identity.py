"""Actors: the default one keeps the shipped bundle's face; a seed draws another face and look."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from avatar_runtime.render.head import HeadModel
from training.data.textures import TexturePainter
from training.head.build import build_head
from training.head.identity import DEFAULT_IDENTITY, DEV_ACTOR, Identity

DEFAULT_BUNDLE = Path(__file__).resolve().parents[2] / "avatars" / "default"


@pytest.fixture(scope="module")
def actor1():
    return build_head(Identity.from_seed(DEV_ACTOR))


def test_the_default_actor_keeps_the_shipped_bundles_face(head) -> None:
    """The shipped bundle was built before the actor had shoulders and its present hair
    (issue 24; its rebuild is pending): the new head starts with the shipped one's vertices,
    in order, with the same triangles and UVs, so the landmark correspondence holds; only the
    scalp moved (the hair), and the blendshapes, and so the meaning of b that the committed
    artifacts learned, agree to float rounding (the SVD's kernels vary by CPU,
    docs/dataset.md)."""
    shipped = HeadModel.load_npz(DEFAULT_BUNDLE / "head" / "mesh.npz")
    v, f = shipped.n_vertices, shipped.n_faces
    assert head.n_vertices > v and np.array_equal(head.faces[:f], shipped.faces)
    assert np.array_equal(head.uvs[:v], shipped.uvs)
    moved = np.linalg.norm(head.vertices[:v] - shipped.vertices, axis=1) > 1e-7
    names = np.asarray(head.part_names)[head.part[:v]]
    assert set(names[moved]) <= {"cranium", "face"}
    x, y, z = head.vertices[:v][moved].T
    features = (np.abs(x) < 0.05) & (y > -0.12) & (y < 0.045) & (z > 0.03)
    assert not features.any()  # brows, eyes, nose, mouth and chin are where they were
    shared = [head.expression_names.index(n) for n in shipped.expression_names]
    assert shared == list(range(len(shared)))  # new expressions come after the shipped ones
    np.testing.assert_allclose(head.expr_to_b[shared], shipped.expr_to_b, atol=1e-4)
    np.testing.assert_allclose(head.blendshapes[:, :v], shipped.blendshapes, atol=1e-4)
    assert np.all(head.blendshapes[:, v:] == 0)  # the shirt has no expressions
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
