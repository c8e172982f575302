"""The 2D style space coloured by the hidden labels: do the styles separate without labels?

Each dot is one evaluation window (``animation_eval.style_windows``) at the 2D style VAE's
encoding of its z_style; colours are the hidden styles (read here, in evaluation only), crosses
the presets. It reads the hidden labels, which is why it lives in ``training/evaluate``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.evaluate.synth_pictures import STYLE_COLOURS


def plot_style_space(points: np.ndarray, labels: np.ndarray, styles: list[str],
                     presets: dict[str, np.ndarray], out: str | Path) -> Path:
    """Scatter (N, 2) ``points`` coloured by ``labels``; ``presets`` name -> 2D point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5.4), dpi=100)
    for k, name in enumerate(styles):
        sel = labels == k
        ax.scatter(points[sel, 0], points[sel, 1], s=14, c=STYLE_COLOURS[k], label=name,
                   alpha=0.8, edgecolors="none")
    for name, p in presets.items():
        ax.scatter([p[0]], [p[1]], marker="X", s=120, c="black")
        ax.annotate(f"preset {name}", (p[0], p[1]), textcoords="offset points", xytext=(6, 6))
    ax.set_xlabel("style 2D, x")
    ax.set_ylabel("style 2D, y")
    ax.set_title("z_style of 4 s windows in the 2D style space\n(colour: hidden style label)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
