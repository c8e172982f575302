"""Loss-curve pictures for the trainers (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path


def plot_history(history: dict[str, list[float]], path: Path, title: str) -> Path:
    """Every logged term of ``history`` (``{"step": [...], term: [...]}``) against the step,
    on a log scale unless a term is non-positive; ``val_*`` terms (dashed) are drawn against
    ``val_step``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    terms = [k for k in history if k not in ("step", "val_step") and history[k]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k in terms:
        val = k.startswith("val_")
        ax.plot(history["val_step" if val else "step"], history[k], label=k,
                linestyle="--" if val else "-")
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
