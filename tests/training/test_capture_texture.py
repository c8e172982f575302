"""Texture extraction: the view labelling solver, and every visible triangle getting a texture."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from training.capture.labelling import alpha_expansion, edges_of_faces, energy


def _brute_force(data, edges, lam):
    n, k = data.shape
    return min(energy(data, edges, lam, np.array(f)) for f in itertools.product(range(k), repeat=n))


@pytest.mark.parametrize("seed", range(6))
def test_alpha_expansion_reaches_the_optimum_of_small_problems(seed):
    rng = np.random.default_rng(seed)
    n, k = 9, 3
    data = rng.uniform(0, 1, (n, k))
    data[rng.uniform(size=(n, k)) < 0.2] = np.inf
    data[np.isinf(data).all(axis=1), 0] = 0.5  # every node keeps an allowed label
    edges = np.array([(i, j) for i in range(n) for j in range(i + 1, n) if rng.uniform() < 0.35])
    lam = 0.4
    labels = alpha_expansion(data, edges, lam)
    best = _brute_force(data, edges, lam)
    got = energy(data, edges, lam, labels)
    assert np.isfinite(got)
    assert got <= 2 * best + 1e-9  # the expansion bound for Potts ...
    assert got <= energy(data, edges, lam, np.argmin(data, axis=1)) + 1e-9  # ... never worse
    assert got == pytest.approx(best, abs=1e-6)  # and on problems this small, the optimum


def test_a_strong_seam_cost_makes_one_region_and_forbidden_labels_stay_out():
    data = np.array([[0.0, 0.6], [0.6, 0.0], [0.0, 0.6], [np.inf, 0.0]])
    chain = np.array([[0, 1], [1, 2], [2, 3]])
    assert alpha_expansion(data, chain, 0.0).tolist() == [0, 1, 0, 1]
    assert alpha_expansion(data, chain, 10.0).tolist() == [1, 1, 1, 1]  # node 3 forbids 0
    with pytest.raises(ValueError, match="allowed label"):
        alpha_expansion(np.full((2, 2), np.inf), chain[:1], 1.0)


def test_edges_of_faces_pairs_triangles_that_share_an_edge():
    faces = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 5]])
    assert edges_of_faces(faces).tolist() == [[0, 1]]


def test_every_visible_triangle_gets_a_texture_close_to_the_truth(shoot):
    """On the tiny shoot with the true geometry and cameras, every triangle some camera sees
    gets a label and every one of its texels a colour, and the mouth crop is near the painted
    truth."""
    from avatar_runtime.render.head import HeadModel
    from training.capture.format import CameraCalibration, CaptureFolder
    from training.capture.texture import TextureExtractor, View

    capture, truth, _ = shoot
    take = CaptureFolder(capture).takes["take1"]
    params = dict(np.load(truth / "takes" / "take1" / "params.npz"))
    head = HeadModel.load_npz(truth / "head" / "mesh.npz")
    cams = {n: CameraCalibration.model_validate(c) for n, c in
            json.loads((truth / "cameras.json").read_text())["cameras"].items()}
    ex = TextureExtractor(head)
    i = 40
    views = [View(cal.camera(), np.asarray(cal.dist), take.frames(c)[i])
             for c, cal in cams.items()]  # fmt: skip
    key = ex.keyframe(params["b"][i], params["pose"][i], views)
    labels = key.labels
    every = np.arange(len(ex.texels.tri))
    colour, weight = ex.extract(params["b"][i], params["pose"][i], views, key, every)
    assert np.isfinite(colour).all() and (colour >= 0).all() and (colour <= 1).all()
    per_view, _ = ex.observe(params["b"][i], params["pose"][i], views, every)
    seen_any = np.zeros(len(every), bool)
    for vis, _, _ in per_view:
        seen_any |= vis
    # a texel any view sees gets a colour, and every labelled triangle has its texels coloured
    assert (weight[seen_any] > 0).all()
    tri = ex.texels.tri
    labelled = labels[tri] >= 0
    assert labelled.sum() > 0.3 * len(tri)
    assert (weight[labelled & seen_any] > 0).all()
    x, y, w, h = head.mouth_rect.pixels(*head.atlas_size)
    idx = ex.texels.select((x, y, w, h))
    truth_mouth = np.load(truth / "takes" / "take1" / "mouth.npy")[i] / 255.0
    got = colour[idx][weight[idx] > 0]
    want = truth_mouth[ex.texels.ys[idx] - y, ex.texels.xs[idx] - x][weight[idx] > 0]
    psnr = 10 * np.log10(1 / np.mean((got - want) ** 2))
    assert psnr > 15.0, psnr  # 96 px frames: the mouth is some 15 px wide in them
