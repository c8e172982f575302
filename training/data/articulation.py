"""Human articulation for the synthetic actor: how far the mouth opens, and that it shuts.

The actor's viseme targets (``motion``) and style channels (``styles``) are weights of the
expression set; what a viewer (or a face model trained on real people) sees is the inner-lip
opening they make. The references, and what they set here:

* **Open vowels.** The lower incisor drops 2.5 mm (sibilants) to 11.7 mm (/h/) below the
  intercuspal position over the English consonants in running speech, more beside an open vowel
  (Burnett 1999, *Int. J. Prosthodontics* 12(3):263-271, 30 adults). The inner-lip opening of
  open vowels in conversational speech is about 10-15 mm. With the outer eye corners
  about 90 mm apart (biocular width ex-ex: Farkas 1994, *Anthropometry of the Head and Face*,
  2nd ed.; about 91 mm in men, 88 mm in women), the inner-lip aperture over that width is about
  0.12-0.17 on open vowels (``benchmarks/eval_realism.py`` reads it with MediaPipe).
* **Bilabial closures.** At /p b m/ the lips meet and keep pressing: in magnetometer records of
  /aCV/ the lower lip goes on rising after contact, so the target is a *negative* lip aperture
  (JASA, doi:10.1121/1.415541), and the jaw and both lips share the work of a closure (Hardcastle
  and Hewlett, eds., *Coarticulation: Theory, Data and Techniques*, CUP 1999, "Lip and jaw
  coarticulation"). A smile or an open-vowel neighbour does not leave the lips apart.

The actor is rendered with the PCA-6 compression of its weights (``training.head.build``), in
which ``lip_press`` keeps only a tenth of its 3 mm (the table of ``midline_gap``), so a press
alone cannot shut a jaw that coarticulation leaves a few millimetres open. ``seal_closures``
does what the jaw does in people: at a closure it rises until the midline gap is shut.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from avatar_runtime.render.head import HeadModel
from training.head import surface as sf

#: ``lip_press`` at which a closure begins to be sealed, and is sealed fully (the coarticulated
#: press peaks at 0.56-0.74 in the middle of a /p b m/ and ramps on its approach and release).
SEAL_FROM, SEAL_FULL = 0.15, 0.4


def midline_gap(head: HeadModel) -> np.ndarray:
    """(E,) metres the mouth opens on its midline per unit weight of each expression, in the
    geometry the actor is rendered with (the PCA-6 blendshapes of ``w @ expr_to_b``).

    The midline is the pairs of lip-seam vertices within 4 mm of the centre: one copy on the
    upper lip, one on the lower, at one position in the neutral face (the mouth is closed at
    b = 0); the lower copy is the one ``jaw_open`` lowers.

    Raises:
        ValueError: the head has no such pairs (not a head of ``training.head``).
    """
    v = head.vertices.astype(np.float64)
    part = np.asarray(head.part_names)[head.part]
    near = np.flatnonzero((part == "lips") & (np.abs(v[:, 0]) < 0.004)
                          & (np.abs(v[:, 1] - sf.Y_SEAM) < 0.006) & (v[:, 2] > 0.0))  # fmt: skip
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i in near:
        groups[tuple(np.round(v[i], 6))].append(int(i))
    pairs = np.array([g for g in groups.values() if len(g) == 2])
    if len(pairs) == 0 or "jaw_open" not in head.expression_names:
        raise ValueError("the head has no split lip seam at the mouth's midline")
    basis = head.blendshapes.astype(np.float64)[:, :, 1]  # (6, V) vertical motion per b
    jaw = head.expr_to_b[head.expression_names.index("jaw_open")] @ basis  # (V,)
    flip = jaw[pairs[:, 0]] < jaw[pairs[:, 1]]  # column 0: the copy that moves down less
    pairs[flip] = pairs[flip][:, ::-1]
    per_b = (basis[:, pairs[:, 0]] - basis[:, pairs[:, 1]]).mean(axis=1)  # (6,)
    return head.expr_to_b.astype(np.float64) @ per_b


def seal_closures(w: np.ndarray, names: tuple[str, ...], gap: np.ndarray) -> np.ndarray:
    """Raise the jaw at bilabial closures until the lips meet (module docstring).

    Args:
        w: (T, E) expression weights, clipped to their ranges.
        names: the expressions of ``w``'s columns.
        gap: (E,) ``midline_gap`` of the head.

    Returns:
        A copy of ``w`` whose ``jaw_open`` is lowered by ``s * gap(w) / gap_jaw`` where the
        midline gap is open, ``s`` rising from 0 to 1 as ``lip_press`` goes from ``SEAL_FROM``
        to ``SEAL_FULL``: a full closure shuts (gap <= 0, or the jaw at rest), its approach and
        release partly.
    """
    jaw, press = names.index("jaw_open"), names.index("lip_press")
    s = np.clip((w[:, press] - SEAL_FROM) / (SEAL_FULL - SEAL_FROM), 0.0, 1.0)
    open_m = np.maximum(w.astype(np.float64) @ gap, 0.0)  # (T,)
    out = w.copy()
    out[:, jaw] = np.maximum(w[:, jaw] - s * open_m / gap[jaw], 0.0)
    return out
