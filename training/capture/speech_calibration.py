"""Speech takes' parameters brought onto the takes': a ridge map learnt from mirrored takes.

A speech take is seen by one camera (or a few), a take by the whole rig, and the face model
learnt the takes' multi-view encoding. The single-view path (the fit with the shape held, the
crops of one camera, ``speech_stage.encode_speech_take``) gives another encoding of the same
face: on take1 of the default shoot, mirrored through cam1 alone, the encodings of the same
frames sit 0.41 / 0.72 / 0.62 std (median over dimensions, mouth / eyes / pose) from the
multi-view ones, as far as another session's speech takes sit, with a per-dimension
correlation of 0.76 / 0.76 / 0.85. Much of the difference is linear (the latents mix, and the
single-view b is biased), so it can be learnt from pairs:

1. **Mirrors**: every take is encoded again through the speech path, from the speech takes'
   cameras alone (``mirror_name``: ``take1@cam1``), beside its multi-view parameters
   (``face/params.npz``), frame for frame; the animation model's validation frames are left out;
2. **Ridge** from the standardised single-view encoding (and a bias) to the standardised
   multi-view one, with the penalty of each part (mouth, eyes, pose) chosen by its error on held
   out takes (each take held out in turn; a capture of one take holds out each half of it). A
   part whose best held-out error is no better than the raw encoding's keeps the raw encoding
   (too few frames to learn from: the tiny shoot's 100); its penalty is then None;
3. **Applied** to every speech take's parameters before the animation model trains on them.

``Calibration.held_out`` keeps the chosen penalties' held-out RMSE beside the raw one, in the
takes' std, so a build reports how far its speech takes sit from the takes' domain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from training.face_params import POSE, Z_EYES, Z_MOUTH

CALIBRATION = "ridge-mirror-1"
"""The method's name: in the speech stage's fingerprint, so a build made before it reruns."""
LAMBDAS = (1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)
"""Ridge penalties tried, in units of frames (the standardised inputs have unit variance)."""
PARTS = {"mouth": Z_MOUTH, "eyes": Z_EYES, "pose": POSE}


def mirror_name(take: str, cameras: list[str] | tuple[str, ...]) -> str:
    """The mirror of ``take`` through ``cameras``: ``take1@cam1``, ``take1@cam0+cam1``."""
    return f"{take}@{'+'.join(cameras)}"


@dataclass(frozen=True)
class Calibration:
    """The ridge map of one camera set (module docstring)."""

    mean: np.ndarray
    """(518,) the multi-view parameters' mean, which standardises both sides."""
    std: np.ndarray
    """(518,) their std."""
    weights: np.ndarray
    """(519, 518) standardised single-view encoding and a 1 -> standardised multi-view."""
    lambdas: dict[str, float | None]
    """Part -> the chosen penalty; None where the part keeps the raw encoding."""
    held_out: dict[str, dict[str, float]]
    """Part -> ``raw`` and ``calibrated`` RMSE on held-out frames, in the takes' std."""

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(T, 518) single-view parameters -> their estimate in the takes' encoding."""
        z = (np.asarray(x, np.float64) - self.mean) / self.std
        return ((np.c_[z, np.ones(len(z))] @ self.weights) * self.std + self.mean).astype(
            np.float32)


def _ridge(s: np.ndarray, m: np.ndarray, lam: float) -> np.ndarray:
    """(519, k) least squares of ``m`` on ``[s, 1]`` with ``lam`` on every weight but the bias."""
    a = np.c_[s, np.ones(len(s))]
    penalty = np.full(a.shape[1], lam)
    penalty[-1] = 0.0
    return np.linalg.solve(a.T @ a + np.diag(penalty), a.T @ m)


def _mse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean((a - b) ** 2))


def fit_calibration(pairs: list[tuple[np.ndarray, np.ndarray]]) -> Calibration:
    """The ridge map from ``pairs`` of (single-view, multi-view) (T, 518) parameters of the
    same frames, one pair per take (module docstring, step 2)."""
    if not pairs or any(s.shape != m.shape or s.shape[1:] != (518,) for s, m in pairs):
        raise ValueError("calibration pairs must be (T, 518) arrays of equal shape, at least one")
    if len(pairs) == 1:  # one take: each half is held out in turn
        s, m = pairs[0]
        h = len(s) // 2
        pairs = [(s[:h], m[:h]), (s[h:], m[h:])]
    if min(len(s) for s, _ in pairs) < 2:
        raise ValueError("too few frames to calibrate the speech takes on the takes")
    allm = np.concatenate([m for _, m in pairs]).astype(np.float64)
    mean, std = allm.mean(0), allm.std(0) + 1e-6
    folds = [((s - mean) / std, (m - mean) / std) for s, m in pairs]
    err = {p: {lam: 0.0 for lam in LAMBDAS} for p in PARTS}
    raw = {p: 0.0 for p in PARTS}
    n = sum(len(s) for s, _ in folds)
    for k, (s_out, m_out) in enumerate(folds):
        s_in = np.concatenate([s for j, (s, _) in enumerate(folds) if j != k])
        m_in = np.concatenate([m for j, (_, m) in enumerate(folds) if j != k])
        for p, cols in PARTS.items():
            raw[p] += _mse(s_out[:, cols], m_out[:, cols]) * len(s_out) / n
        for lam in LAMBDAS:
            pred = np.c_[s_out, np.ones(len(s_out))] @ _ridge(s_in, m_in, lam)
            for p, cols in PARTS.items():
                err[p][lam] += _mse(pred[:, cols], m_out[:, cols]) * len(s_out) / n
    s_all = np.concatenate([s for s, _ in folds])
    m_all = np.concatenate([m for _, m in folds])
    weights = np.zeros((519, 518))
    lambdas, held = {}, {}
    for p, cols in PARTS.items():
        best = min(LAMBDAS, key=lambda lam, p=p: err[p][lam])
        if err[p][best] < raw[p]:
            lambdas[p] = best
            weights[:, cols] = _ridge(s_all, m_all[:, cols], best)
        else:  # the map does worse than none on held-out frames
            lambdas[p] = None
            at = np.arange(518)[cols]
            weights[at, at] = 1.0  # the identity on this part's columns
        held[p] = {"raw": round(float(np.sqrt(raw[p])), 3),
                   "calibrated": round(float(np.sqrt(min(err[p][best], raw[p]))), 3)}
    return Calibration(mean, std, weights, lambdas, held)
