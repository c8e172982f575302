"""Discrete labelling by alpha-expansion: which camera each triangle's texture comes from.

The texture stage (``texture.py``) gives every triangle a source view by minimising

    E(f) = sum_t D[t, f_t] + lam * sum_{(s, t) adjacent} [f_s != f_t]

over labellings ``f`` (a data term per triangle and view, and a Potts smoothness term between
triangles that share an edge, so that a seam between views costs what its length costs). This is
the labelling problem of Lempitsky and Ivanov's seamless mosaicing of image-based texture maps,
which the paper's view selection follows (Sec. 3). It is solved by alpha-expansion (Boykov,
Veksler and Zabih 2001): for each label alpha in turn, every node may switch to alpha or keep its
label, an exact binary problem solved as a minimum cut (``scipy.sparse.csgraph.maximum_flow``);
sweeps repeat until no expansion lowers E. With a Potts term each expansion is submodular, and
the result is within a factor 2 of the optimum.

Costs are scaled to integers for the max-flow (``SCALE``); ``np.inf`` in ``D`` forbids a label.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import breadth_first_order, maximum_flow

#: Costs are multiplied by this and rounded for the integer max-flow.
SCALE = 1000
#: The capacity of a forbidden assignment (far above any sum of finite costs).
HARD = 1 << 28


def edges_of_faces(faces: np.ndarray) -> np.ndarray:
    """(M, 2) pairs of triangles that share an edge (each pair once, s < t)."""
    faces = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    tri = np.tile(np.arange(len(faces)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, tri = e[order], tri[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    pairs = np.stack([tri[:-1][same], tri[1:][same]], axis=1)
    pairs.sort(axis=1)
    return np.unique(pairs, axis=0)


def energy(data: np.ndarray, edges: np.ndarray, lam: float, labels: np.ndarray) -> float:
    """E(labels) of the module docstring."""
    d = data[np.arange(len(labels)), labels].sum()
    return float(d + lam * np.count_nonzero(labels[edges[:, 0]] != labels[edges[:, 1]]))


def _cap(x: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(x), np.rint(np.minimum(x, HARD / SCALE) * SCALE), HARD)


def _expand(data: np.ndarray, edges: np.ndarray, lam: float, labels: np.ndarray,
            alpha: int) -> np.ndarray:  # fmt: skip
    """One alpha-expansion move: the labelling with every node at alpha or its own label that
    minimises E (a node's variable is 1, on the sink side, where it takes alpha)."""
    n = len(labels)
    src, snk = n, n + 1
    keep = data[np.arange(n), labels]
    take = data[:, alpha]
    # unary: x=1 (take alpha) pays `take` through source->p, x=0 pays `keep` through p->sink
    cs, ct = _cap(take), np.where(labels == alpha, 0, _cap(keep))
    cs = np.where(labels == alpha, 0, cs)
    ct = np.where(labels == alpha, HARD, ct)  # already alpha: it stays (source side = alpha too)
    fp, fq = labels[edges[:, 0]], labels[edges[:, 1]]
    a = lam * (fp != fq)  # E(0, 0)
    b = lam * (fp != alpha)  # E(0, 1)
    c = lam * (fq != alpha)  # E(1, 0)
    # E(xp, xq) = A + (C - A) xp + (0 - C) xq + (B + C - A) (1 - xp) xq   (D = E(1, 1) = 0)
    lin_p, lin_q, pair = c - a, -c, b + c - a
    for nodes, lin in ((edges[:, 0], lin_p), (edges[:, 1], lin_q)):
        np.add.at(cs, nodes, _cap(np.maximum(lin, 0)))
        np.add.at(ct, nodes, _cap(np.maximum(-lin, 0)))
    # an edge p -> q, cut when p is on the source side (x=0) and q on the sink side (x=1)
    pc = _cap(pair)
    common = np.minimum(cs, ct)  # a node's two t-links share a constant: drop it
    cs, ct = cs - common, ct - common
    nodes = np.arange(n)
    rows = np.concatenate([np.full(n, src), nodes, edges[:, 0], edges[:, 1]])
    cols = np.concatenate([nodes, np.full(n, snk), edges[:, 1], edges[:, 0]])
    vals = np.concatenate([cs, ct, pc, np.zeros(len(pc))]).astype(np.int64)
    graph = coo_matrix((vals, (rows, cols)), shape=(n + 2, n + 2)).tocsr()
    graph.sum_duplicates()
    graph = csr_matrix((graph.data.astype(np.int32), graph.indices, graph.indptr),
                       shape=graph.shape)  # fmt: skip
    flow = maximum_flow(graph, src, snk).flow
    residual = (graph - flow).tocsr()
    residual.data = (residual.data > 0).astype(np.int8)
    residual.eliminate_zeros()
    reach = breadth_first_order(residual, src, directed=True, return_predecessors=False)
    source_side = np.zeros(n + 2, bool)
    source_side[reach] = True
    return np.where(source_side[:n], labels, alpha)


def alpha_expansion(data: np.ndarray, edges: np.ndarray, lam: float, *,
                    init: np.ndarray | None = None, sweeps: int = 5) -> np.ndarray:  # fmt: skip
    """Labels (N,) minimising E (module docstring) for ``data`` (N, L) and ``edges`` (M, 2).

    Every node needs at least one finite cost. Starts from ``init`` (default: each node's
    cheapest label) and stops after a sweep that changes nothing, or after ``sweeps``.
    """
    data = np.asarray(data, dtype=np.float64)
    if not np.isfinite(data).any(axis=1).all():
        raise ValueError("every node needs at least one allowed label (a finite cost)")
    labels = np.argmin(data, axis=1) if init is None else np.asarray(init, dtype=np.int64).copy()
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    best = energy(data, edges, lam, labels)
    for _ in range(sweeps):
        changed = False
        for alpha in range(data.shape[1]):
            trial = _expand(data, edges, lam, labels, alpha)
            e = energy(data, edges, lam, trial)
            if e < best - 1e-9:
                labels, best, changed = trial, e, True
        if not changed:
            break
    return labels
