"""Loss-curve pictures for the trainers (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path


def plot_history(history: dict[str, list[float]], path: Path, title: str) -> Path:
    """Every logged term of ``history`` (``{"step": [...], term: [...]}``) against the step,
    on a log scale (terms with a non-positive value are drawn on a linear axis beside)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [k for k in history if k != "step" and history[k]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k in terms:
        ax.plot(history["step"], history[k], label=k)
    if terms and all(v > 0 for k in terms for v in history[k]):
        ax.set_yscale("log")
    ax.set_title(title)
    ax.set_xlabel("step")
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
