"""Plots of learning runs: steps per episode, mean and spread over seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def running_mean(data: np.ndarray, window: int) -> np.ndarray:
    """The mean of each row over the last ``window`` episodes (fewer at the start).

    Args:
        data: (seeds, episodes) values.
        window: episodes averaged (1: the data itself).

    Returns:
        (seeds, episodes): entry ``[s, e]`` is the mean of ``data[s, max(0, e - window + 1):e + 1]``.
    """
    d = np.asarray(data, dtype=float)
    c = np.cumsum(np.pad(d, ((0, 0), (1, 0))), axis=1)
    hi = np.arange(1, d.shape[1] + 1)
    lo = np.maximum(hi - window, 0)
    return (c[:, hi] - c[:, lo]) / (hi - lo)


def plot_steps(path: Path, series: dict[str, np.ndarray], title: str, cap: int) -> None:
    """Steps per episode, as the paper's figure: the mean over seeds and their spread.

    Each seed's curve is first a running mean over ``episodes // 100`` episodes (at least 1):
    single episodes jump between a handful of steps and the cap, which would fill the plot.
    The band is the min-max over seeds of those curves.

    Args:
        path: the PNG to write.
        series: a label to (seeds, episodes) or (episodes,) steps.
        title: the plot's title.
        cap: the step limit of an episode (a dotted line).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    window = 1
    for label, data in series.items():
        d = np.atleast_2d(np.asarray(data, dtype=float))
        window = max(1, d.shape[1] // 100)
        sm = running_mean(d, window)
        x = np.arange(d.shape[1])
        (line,) = ax.plot(
            x, sm.mean(axis=0), lw=1.2, label=f"{label} (mean of {len(d)})" if len(d) > 1 else label
        )
        if len(d) > 1:
            ax.fill_between(x, sm.min(axis=0), sm.max(axis=0), color=line.get_color(), alpha=0.15)
    ax.axhline(cap, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("episode")
    ylabel = "steps to full coverage without overlap"
    ax.set_ylabel(ylabel if window == 1 else f"{ylabel}\n(running mean of {window} episodes)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
