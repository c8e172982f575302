"""The signal kernels of the aligner: MFCCs and dynamic time warping, in numpy.

Both signals of an alignment are analysed at ``ANALYSIS_HZ`` with 25 ms Hamming windows every
``HOP_S`` (10 ms): a 26-band mel filterbank, log, DCT, coefficients 1-12 (c0, the loudness,
is left out: two voices differ in it most) plus their deltas, normalised per utterance (mean 0,
variance 1 per coefficient), which takes out most of the speaker and channel. ``dtw`` finds the
cheapest monotonic path between two such sequences, with the cost of each cell the cosine
distance; each row is one vectorised pass (its left-to-right dependency is a running minimum).
"""

from __future__ import annotations

import numpy as np

ANALYSIS_HZ = 16000
HOP_S = 0.01
WINDOW_S = 0.025
N_MELS = 26
N_CEPS = 12


def _mel(hz: np.ndarray) -> np.ndarray:
    return 2595.0 * np.log10(1.0 + hz / 700.0)


def _mel_filters(n_fft: int, rate: int, n_mels: int = N_MELS) -> np.ndarray:
    """(n_mels, n_fft // 2 + 1) triangular filters, 60 Hz to 7.6 kHz."""
    edges = 700.0 * (10 ** (np.linspace(_mel(np.float64(60.0)), _mel(np.float64(7600.0)),
                                        n_mels + 2) / 2595.0) - 1.0)
    bins = np.fft.rfftfreq(n_fft, 1.0 / rate)
    lo, mid, hi = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    up = (bins[None] - lo) / (mid - lo)
    down = (hi - bins[None]) / (hi - mid)
    return np.maximum(0.0, np.minimum(up, down)).astype(np.float32)


_DCT: dict[int, np.ndarray] = {}


def _dct(n_mels: int) -> np.ndarray:
    if n_mels not in _DCT:
        k = np.arange(1, N_CEPS + 1)[:, None]
        n = np.arange(n_mels)[None]
        _DCT[n_mels] = np.cos(np.pi * k * (2 * n + 1) / (2 * n_mels)).astype(np.float32)
    return _DCT[n_mels]


def mfcc(pcm: np.ndarray, rate_hz: int = ANALYSIS_HZ) -> np.ndarray:
    """(frames, 24) normalised MFCCs and deltas of int16 or float ``pcm``; frame ``i`` is
    centred at ``i * HOP_S``."""
    x = np.asarray(pcm, np.float32).reshape(-1) / 32768.0
    x = np.append(x[0:1], x[1:] - 0.97 * x[:-1]) if x.size else x  # pre-emphasis
    hop, win = round(rate_hz * HOP_S), round(rate_hz * WINDOW_S)
    n_fft = 1 << (win - 1).bit_length()
    pad = np.pad(x, (win // 2, win))
    n = max(1, (len(x) + hop - 1) // hop)
    idx = np.arange(win)[None] + hop * np.arange(n)[:, None]
    frames = pad[idx] * np.hamming(win).astype(np.float32)
    power = np.abs(np.fft.rfft(frames, n_fft, axis=1)) ** 2
    mel = np.log(power @ _mel_filters(n_fft, rate_hz).T + 1e-8)
    ceps = mel @ _dct(N_MELS).T
    delta = np.gradient(ceps, axis=0) if n > 1 else np.zeros_like(ceps)
    feats = np.concatenate([ceps, delta], axis=1)
    feats -= feats.mean(axis=0)
    feats /= feats.std(axis=0) + 1e-6
    return feats.astype(np.float32)


def cost_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) cosine distances between the rows of ``a`` and ``b``."""
    an = a / (np.linalg.norm(a, axis=1, keepdims=True) + 1e-8)
    bn = b / (np.linalg.norm(b, axis=1, keepdims=True) + 1e-8)
    return (1.0 - an @ bn.T).astype(np.float32)


def dtw(cost: np.ndarray, band: int | None = None) -> np.ndarray:
    """The cheapest path from (0, 0) to (n-1, m-1) through ``cost`` with steps (1, 0), (0, 1)
    and (1, 1); returns (L, 2) int index pairs in order.

    ``band``: only cells within this many columns of the straight diagonal are entered (None:
    all). Back pointers take n x m int8.
    """
    n, m = cost.shape
    if band is None:
        lo, hi = np.zeros(n, np.int64), np.full(n, m)
    else:
        centre = np.arange(n) * ((m - 1) / max(n - 1, 1))
        width = max(int(band), 1)
        lo = np.clip(np.floor(centre - width), 0, m - 1).astype(np.int64)
        hi = np.clip(np.ceil(centre + width) + 1, 1, m).astype(np.int64)
        lo[0], hi[-1] = 0, m
    back = np.full((n, m), 2, np.int8)  # 0 diagonal, 1 from above, 2 from the left
    prev = np.full(m + 1, np.inf)  # prev[j + 1] = D[r - 1, j]; prev[0] is the column left of 0
    prev[1:hi[0] + 1] = np.cumsum(cost[0, :hi[0]], dtype=np.float64)
    for r in range(1, n):
        a0, a1 = lo[r], hi[r]
        row = cost[r, a0:a1].astype(np.float64)
        diag, up = prev[a0:a1], prev[a0 + 1:a1 + 1]
        choice = (up < diag).astype(np.int8)
        a = np.minimum(diag, up) + row
        # D[j] = min(a[j], D[j-1] + row[j]): with S the running sum of the row, D - S is the
        # running minimum of a - S (a vectorised left-to-right pass)
        s = np.cumsum(row)
        d = np.minimum.accumulate(a - s) + s
        choice[d < a - 1e-9] = 2
        back[r, a0:a1] = choice
        prev = np.full(m + 1, np.inf)
        prev[a0 + 1:a1 + 1] = d
    path = [(n - 1, m - 1)]
    i, j = n - 1, m - 1
    while i > 0 or j > 0:
        step = 2 if i == 0 else 1 if j == 0 else back[i, j]
        if step == 0:
            i, j = i - 1, j - 1
        elif step == 1:
            i -= 1
        else:
            j -= 1
        path.append((i, j))
    return np.asarray(path[::-1], np.int64)


def warp_times(path: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """Carry times on the first sequence's axis through ``path`` onto the second's: each
    frame of the first maps to the mean of the frames it is paired with, linearly between."""
    path = np.asarray(path)
    src = path[:, 0]
    n = int(src.max()) + 1
    sums = np.bincount(src, weights=path[:, 1], minlength=n)
    counts = np.bincount(src, minlength=n)
    mapped = sums / np.maximum(counts, 1)
    pos = np.asarray(times_s, np.float64) / HOP_S
    return np.interp(pos, np.arange(n), mapped) * HOP_S
