"""Plots of learning runs: steps per episode, mean and spread over seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_steps(path: Path, series: dict[str, np.ndarray], title: str, cap: int) -> None:
    """Steps per episode; ``series`` maps a label to (seeds, episodes) or (episodes,)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, data in series.items():
        d = np.atleast_2d(np.asarray(data, dtype=float))
        x = np.arange(d.shape[1])
        mean = d.mean(axis=0)
        (line,) = ax.plot(
            x, mean, lw=1.2, label=f"{label} (mean of {d.shape[0]})" if len(d) > 1 else label
        )
        if len(d) > 1:
            ax.fill_between(x, d.min(axis=0), d.max(axis=0), color=line.get_color(), alpha=0.2)
    ax.axhline(cap, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("episode")
    ax.set_ylabel("steps to full coverage without overlap")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
