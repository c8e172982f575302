"""Head model invariants: mesh, UVs, parts, expressions, PCA-6, npz round trip, atlas."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from avatar_runtime.errors import HeadModelError
from avatar_runtime.render.head import HeadModel
from training.head import mesh
from training.head.atlas import paint_atlas
from training.head.build import pca_blendshapes
from training.head.expressions import TEXTURE_ONLY

REQUIRED_EXPRESSIONS = {
    "jaw_open", "lip_funnel", "lip_pucker", "lip_stretch_l", "lip_stretch_r", "lip_press",
    "smile_l", "smile_r", "frown_l", "frown_r", "upper_lip_raise", "lower_lip_depress",
    "cheek_puff", "brow_raise", "brow_lower", "blink_l", "blink_r",
}  # fmt: skip


def _areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)


def test_mesh_size_and_indices(head: HeadModel) -> None:
    assert head.n_faces >= 5000
    assert head.faces.max() < head.n_vertices
    used = np.zeros(head.n_vertices, bool)
    used[head.faces.ravel()] = True
    # Unused vertices may only be spare pole copies, which sit on a used vertex.
    key = lambda a: {tuple(p) for p in np.round(a * 1e7).astype(np.int64)}  # noqa: E731
    assert key(head.vertices[~used]) <= key(head.vertices[used])


def test_uvs_in_unit_square(head: HeadModel) -> None:
    assert head.uvs.min() >= 0.0 and head.uvs.max() <= 1.0


def test_no_degenerate_triangles(head: HeadModel) -> None:
    # 0.01 mm^2: far below any real triangle of a head (the smallest here are ~0.2 mm^2).
    assert _areas(head.vertices, head.faces).min() > 1e-8


def test_normals_are_unit(head: HeadModel) -> None:
    np.testing.assert_allclose(np.linalg.norm(head.normals, axis=1), 1.0, atol=1e-5)


def test_parts_present(head: HeadModel) -> None:
    for name in ("cranium", "face", "nose", "ears", "neck", "lips", "eyes", "mouth_cavity",
                 "torso"):
        assert head.part_mask(name).sum() > 10, name


def test_skin_faces_point_outward(head: HeadModel) -> None:
    v, f = head.vertices.astype(np.float64), head.faces
    skin = np.isin(head.part[f[:, 0]], [head.part_names.index(n) for n in ("cranium", "neck")])
    normal = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[skin]
    radial = v[f].mean(1)[skin] - np.array([0.0, 0.0, -0.01])
    assert np.mean(np.sum(normal * radial, 1) > 0) > 0.98


def test_mesh_is_mirror_symmetric(head: HeadModel) -> None:
    v = head.vertices.astype(np.float64)
    mirrored = v * np.array([-1.0, 1.0, 1.0])
    key = lambda a: np.round(a * 1e6).astype(np.int64)  # noqa: E731 - micrometre grid
    have = {tuple(p) for p in key(v)}
    missing = sum(tuple(p) not in have for p in key(mirrored))
    assert missing == 0


def test_expression_set(head: HeadModel) -> None:
    assert len(head.expression_names) >= 16
    assert REQUIRED_EXPRESSIONS <= set(head.expression_names)
    norms = np.linalg.norm(head.expressions.reshape(len(head.expression_names), -1), axis=1)
    geometric = ~np.isin(head.expression_names, TEXTURE_ONLY)
    assert (norms[geometric] > 1e-3).all()  # every expression moves something,
    assert (norms[~geometric] == 0).all()  # but the ones the mouth texture draws


def test_left_right_expressions_mirror(head: HeadModel) -> None:
    v = head.vertices.astype(np.float64)
    key = np.round(v * 1e6).astype(np.int64)
    index = {tuple(p): i for i, p in enumerate(key)}
    mirror = np.array([index[tuple(p)] for p in key * np.array([-1, 1, 1])])
    names = list(head.expression_names)
    for left, right in (("smile_l", "smile_r"), ("blink_l", "blink_r"), ("frown_l", "frown_r")):
        dl = head.expressions[names.index(left)]
        dr = head.expressions[names.index(right)][mirror] * np.array([-1.0, 1.0, 1.0])
        np.testing.assert_allclose(dl, dr, atol=2e-6)


def test_jaw_open_parts_the_lips(head: HeadModel) -> None:
    names = list(head.expression_names)
    jaw = head.expressions[names.index("jaw_open")]
    lips = head.part_mask("lips")
    seam_y = head.vertices[lips, 1]
    # Seam copies coincide at neutral; one copy moves with the jaw, the other stays.
    drop = -jaw[lips, 1]
    assert drop.max() > 0.015
    # The upper lip only lifts a little (the opening is a lens); it never follows the jaw down.
    upper = lips & (head.vertices[:, 1] > -0.045)
    assert np.abs(jaw[upper]).max() < 3e-3 and jaw[upper, 1].min() > -1e-4
    # The mouth corners stay nearly put.
    corners = np.abs(np.abs(head.vertices[:, 0]) - 0.026) < 0.002
    corners &= np.abs(head.vertices[:, 1] - seam_y.mean()) < 0.001
    assert corners.any() and np.abs(jaw[corners, 1]).max() < 2.5e-3


def test_pca_is_exact_for_rank_six_data() -> None:
    rng = np.random.default_rng(1)
    basis = rng.normal(size=(6, 50, 3))
    weights = rng.normal(size=(20, 6))
    deltas = np.einsum("ek,kvc->evc", weights, basis)
    shapes, expr_to_b, report = pca_blendshapes(deltas, tuple(f"e{i}" for i in range(20)))
    recon = np.einsum("ek,kvc->evc", expr_to_b, shapes)
    np.testing.assert_allclose(recon, deltas, atol=1e-9)
    assert report.rel_error < 1e-9 and abs(report.energy - 1.0) < 1e-12


def test_pca_of_head(head: HeadModel, head_build) -> None:
    report = head_build[2]
    assert head.blendshapes.shape == (6, head.n_vertices, 3)
    assert 0.5 < report.energy < 1.0  # 22 shapes do not fit in 6 exactly; see docs/head.md
    geometric = ~np.isin(head.expression_names, TEXTURE_ONLY)
    rms = np.sqrt(np.mean(head.expr_to_b[geometric].astype(np.float64) ** 2, axis=0))
    np.testing.assert_allclose(rms, 1.0, rtol=1e-4)  # over the shapes the PCA saw
    assert np.all(head.expr_to_b[~geometric] == 0)
    # The projection reproduces the reconstruction it reports.
    w = np.eye(len(head.expression_names))[0]
    b = head.expression_to_b(w)
    full = head.vertices + head.expressions[0]
    err = np.linalg.norm(head.deform(b) - full, axis=1).max() * 1000
    assert err == pytest.approx(report.max_vertex_error_mm[head.expression_names[0]], abs=0.01)
    np.testing.assert_array_equal(head.deform(np.zeros(6)), head.vertices)


def test_npz_round_trip(head: HeadModel, tmp_path) -> None:
    path = tmp_path / "mesh.npz"
    head.save_npz(path)
    back = HeadModel.load_npz(path)
    for name in ("vertices", "uvs", "faces", "blendshapes", "expr_to_b", "part"):
        np.testing.assert_array_equal(getattr(back, name), getattr(head, name))
    assert back.expression_names == head.expression_names
    assert back.mouth_rect.as_tuple() == head.mouth_rect.as_tuple()


def test_npz_with_pickled_objects_is_refused(tmp_path) -> None:
    path = tmp_path / "evil.npz"
    np.savez(path, format=np.array(1), vertices=np.array([object()], dtype=object))
    with pytest.raises(HeadModelError, match="evil.npz"):
        HeadModel.load_npz(path)


def test_npz_missing_arrays_is_refused(head: HeadModel, tmp_path) -> None:
    path = tmp_path / "partial.npz"
    np.savez(path, format=np.array(1), vertices=head.vertices)
    with pytest.raises(HeadModelError, match="partial.npz lacks the arrays"):
        HeadModel.load_npz(path)


def test_atlas_regions(head: HeadModel, atlas: np.ndarray) -> None:
    assert atlas.shape == (1024, 1024, 4) and atlas.dtype == np.uint8
    x, y, w, h = head.mouth_rect.pixels(*head.atlas_size)
    mouth = atlas[y : y + h, x : x + w, :3].astype(int)
    reddish = (mouth[..., 0] > mouth[..., 1] + 50).mean()
    assert reddish > 0.05  # lips and mouth interior
    x, y, w, h = head.eyes_rect.pixels(*head.atlas_size)
    eyes = atlas[y : y + h, x : x + w, :3].astype(int)
    assert (eyes.min(-1) > 215).sum() > 50  # sclera
    assert (eyes.max(-1) < 40).sum() > 20  # pupils and lashes


def test_atlas_is_deterministic_and_eye_closure_changes_only_eyes(head, atlas) -> None:
    again = paint_atlas(1024)
    assert hashlib.sha256(again).digest() == hashlib.sha256(atlas).digest()
    closed = paint_atlas(1024, eye_closure=1.0)
    changed = np.any(closed != atlas, axis=-1)
    x, y, w, h = head.eyes_rect.pixels(*head.atlas_size)
    inside = np.zeros_like(changed)
    inside[y : y + h, x : x + w] = True
    assert changed.sum() > 500 and not (changed & ~inside).any()


def test_uv_band_inverse() -> None:
    t = np.linspace(0.0, 1.0, 101)
    back, band = mesh.t_of_v(mesh.v_of_t(t))
    off_seam = np.abs(t - 0.6) > 1e-9
    np.testing.assert_allclose(back[off_seam], t[off_seam], atol=1e-12)
    assert (band[off_seam] == -1).all()


def test_the_shirt_stays_and_the_neck_bends(head: HeadModel) -> None:
    torso, face = head.part_mask("torso"), head.part_mask("face")
    assert torso.sum() > 500 and np.all(head.follow[torso] == 0) and np.all(head.follow[face] == 1)
    neck = head.part_mask("neck")
    y, f = head.vertices[neck, 1], head.follow[neck]
    order = np.argsort(y)
    assert np.all(np.diff(f[order]) >= -1e-6) and f.min() == 0 and f.max() == 1  # bends
    assert np.all(head.blendshapes[:, torso] == 0)  # no expression moves the shirt
    v, faces = head.vertices.astype(np.float64), head.faces
    shirt = torso[faces[:, 0]]
    normal = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])[shirt]
    axis = v[faces].mean(1)[shirt] * np.array([1.0, 0.0, 1.0])  # out from the body's axis
    assert np.mean(np.sum(normal * axis, 1) > 0) > 0.98


def test_posed_blends_the_pose_by_follow(head: HeadModel) -> None:
    from avatar_runtime.render.camera import rotation_matrix

    pose = np.array([0.1, -0.2, 0.05, 0.003, -0.002, 0.004])
    world, normals = head.posed(head.vertices, pose, head.normals)
    rigid = head.vertices @ rotation_matrix(pose[:3]).T + pose[3:]
    on, off = head.follow == 1, head.follow == 0
    np.testing.assert_allclose(world[on], rigid[on], atol=1e-6)
    np.testing.assert_allclose(world[off], head.vertices[off], atol=1e-7)
    np.testing.assert_allclose(normals[off], head.normals[off], atol=1e-7)
    assert head.posed(head.vertices, pose)[1] is None


def test_a_head_without_follow_follows_fully(head: HeadModel, tmp_path) -> None:
    path = tmp_path / "old.npz"
    head.save_npz(path)
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "follow"}
    np.savez(path, **arrays)  # a head written before bodies had their own pose
    back = HeadModel.load_npz(path)
    assert back.follow.dtype == np.float32 and np.all(back.follow == 1)
    head.save_npz(tmp_path / "new.npz")  # and a head written with it keeps it
    np.testing.assert_array_equal(HeadModel.load_npz(tmp_path / "new.npz").follow, head.follow)


def test_follow_outside_zero_one_is_refused(head: HeadModel) -> None:
    from dataclasses import replace

    with pytest.raises(HeadModelError, match="follow"):
        replace(head, follow=np.full(head.n_vertices, 1.5, np.float32))
    with pytest.raises(HeadModelError, match="follow"):
        replace(head, follow=np.ones(3, np.float32))
