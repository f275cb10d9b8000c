"""The trial's plots: FOV footprints over the field, 3-D trajectories, tracking error over time.

- ``footprints.png``: the last episode at up to four steps spread over it (like the paper's
  lab figure at k = 1, 10, 22, 35): grid, each UAV's square FOV footprint on the floor from
  its estimated pose (half-width ``z tan(theta)``, eq. 1), and the field markers coloured
  by the UAV that covers them (black: nobody, red cross: more than one), with each UAV's
  count f_i in the legend.
- ``trajectories.png``: true 3-D paths of every drone, waypoints, the field on the floor.
- ``tracking_error.png``: per drone, the true distance to the controllers' reference (the
  moving point each move follows, then the waypoint) over the mission (in flight; the
  take-off and landing, the firmware's own manoeuvres, are shaded and not drawn), the
  distance to the waypoint where each step was scored (settled, dots), and the filter's
  position error over simulation time.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle

from learner.game import coverage_counts
from testbed.trial.flight import FlightLoop
from testbed.trial.run import EpisodeRecord, TrialResult

PANELS = 4
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def footprint_steps(n_steps: int, panels: int = PANELS) -> list[int]:
    """Up to ``panels`` step indices 1..n spread over an episode, first and last included."""
    if n_steps <= 0:
        return []
    return sorted({round(float(v)) for v in np.linspace(1, n_steps, min(panels, n_steps))})


def _marker_points(loop: FlightLoop) -> np.ndarray:
    """(P, 2) m: the field markers (field cell centres) on the floor."""
    g = loop.s.grid
    cells = np.array(loop.s.field_cells(), dtype=float).reshape(-1, 2)
    return np.asarray(g.origin_m) + (cells + 0.5) * g.cell_size_m


def _field(ax: plt.Axes, loop: FlightLoop, cover: np.ndarray | None = None) -> None:
    """Grid and markers; ``cover`` (m, P) bool colours each marker by the UAV covering it."""
    g = loop.s.grid
    x0, y0 = g.origin_m
    c = g.cell_size_m
    for i in range(g.nx + 1):
        ax.plot([x0 + i * c] * 2, [y0, y0 + g.ny * c], color="0.85", lw=0.6)
    for j in range(g.ny + 1):
        ax.plot([x0, x0 + g.nx * c], [y0 + j * c] * 2, color="0.85", lw=0.6)
    pts = _marker_points(loop)
    if cover is None:
        cover = np.zeros((0, len(pts)), dtype=bool)
    n_cov = cover.sum(axis=0) if len(cover) else np.zeros(len(pts), dtype=int)
    for p, (cx, cy) in enumerate(pts):
        if n_cov[p] == 0:
            ax.plot(cx, cy, "ks", ms=5)
        elif n_cov[p] == 1:
            col = COLOURS[int(np.flatnonzero(cover[:, p])[0]) % len(COLOURS)]
            ax.plot(cx, cy, "s", color=col, mec="k", ms=6)
        else:
            ax.plot(cx, cy, "x", color="red", ms=8, mew=2)


def plot_footprints(path: Path, loop: FlightLoop, episode: EpisodeRecord) -> None:
    """``footprints.png``: the FOV footprints of some steps of ``episode``."""
    s = loop.s
    tan = np.tan(np.radians(np.asarray(s.fov.half_angle_deg)))
    ks = footprint_steps(len(episode.steps))
    fig, axes = plt.subplots(1, max(len(ks), 1), figsize=(4 * max(len(ks), 1), 4.2), squeeze=False)
    lo = np.asarray(s.world.capture_volume.min_m)
    hi = np.asarray(s.world.capture_volume.max_m)
    for ax, k in zip(axes[0], ks or [0], strict=False):
        if not k:
            _field(ax, loop)
        else:
            st = episode.steps[k - 1]
            _, _, cover = coverage_counts(st.estimate_m, _marker_points(loop), tan)
            _field(ax, loop, cover)
            for i, name in enumerate(loop.names):
                x, y, z = st.estimate_m[i]
                hx, hy = max(z, 0.0) * tan
                col = COLOURS[i % len(COLOURS)]
                ax.add_patch(
                    Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, fc=col, alpha=0.25, ec=col, lw=1.5)
                )
                ax.plot(x, y, "o", color=col, label=f"{name} z={z:.2f} m: {cover[i].sum()} pts")
            ax.set_title(f"k = {k}: coverage {st.coverage}, overlap {st.overlap}")
            ax.legend(fontsize=7, loc="upper right")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
    axes[0][0].set_ylabel("y north (m)")
    fig.suptitle(f"{s.name}: FOV footprints from the estimates, episode {episode.episode}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectories(path: Path, loop: FlightLoop) -> None:
    """``trajectories.png``: the true 3-D paths over the field."""
    t, true, _, wp = loop.log.arrays()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    s = loop.s
    g = s.grid
    cells = np.array(s.field_cells(), dtype=float)
    if len(cells):
        fx = g.origin_m[0] + (cells[:, 0] + 0.5) * g.cell_size_m
        fy = g.origin_m[1] + (cells[:, 1] + 0.5) * g.cell_size_m
        ax.scatter(fx, fy, np.zeros_like(fx), c="k", marker="s", s=12, label="field markers")
    for i, name in enumerate(loop.names):
        if not len(t):
            break
        col = COLOURS[i % len(COLOURS)]
        ax.plot(true[:, i, 0], true[:, i, 1], true[:, i, 2], color=col, lw=1.0, label=name)
        # The waypoints: where the reference rests (it moves along a path between them).
        still = np.all(np.abs(np.diff(wp[:, i], axis=0)) < 1e-9, axis=1)
        uniq = np.unique(np.round(wp[1:, i][still], 3), axis=0).reshape(-1, 3)
        ax.scatter(uniq[:, 0], uniq[:, 1], uniq[:, 2], color=col, marker="x", s=14)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(f"{s.name}: true trajectories (x: waypoints)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tracking(path: Path, loop: FlightLoop, result: TrialResult | None = None) -> None:
    """``tracking_error.png``: each drone's distance to its reference and estimate error."""
    t, true, est, wp = loop.log.arrays()
    span = loop.mission
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    inside = span.mask(t) if len(t) else np.zeros(0, dtype=bool)
    steps = [st for e in (result.episodes if result else []) for st in e.steps]
    for i, name in enumerate(loop.names):
        if not len(t):
            break
        col = COLOURS[i % len(COLOURS)]
        flight = np.where(inside, np.linalg.norm(true[:, i] - wp[:, i], axis=1), np.nan)
        a1.plot(t, flight, color=col, lw=0.8, label=f"{name} in flight")
        if steps:
            # Where each step was scored: the true distance to its waypoint then.
            ts = np.array([st.t_s for st in steps])
            k = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 1)
            a1.plot(ts, flight[k], "o", color=col, ms=3, label=f"{name} settled (scored)")
        err = np.linalg.norm(est[:, i] - true[:, i], axis=1)
        a2.semilogy(t, np.where(np.isfinite(err), np.maximum(err, 1e-5), np.nan), color=col, lw=0.6)
    if len(t):
        for lo, hi, what in ((t[0], span.start_s, "take-off"), (span.end_s, t[-1], "landing")):
            if np.isfinite(lo) and np.isfinite(hi) and hi > lo:
                for ax in (a1, a2):
                    ax.axvspan(lo, hi, color="0.9", lw=0)
                a1.text(0.5 * (lo + hi), 0.5, what, transform=a1.get_xaxis_transform(),
                        ha="center", va="center", rotation=90, fontsize=7, color="0.4")  # fmt: skip
    a1.axhline(loop.s.trial.settle_position_tol_m, color="grey", ls=":", lw=0.8)
    a1.set_ylabel("|true - reference| (m)")
    a1.legend(fontsize=7, ncol=2)
    a2.set_ylabel("|estimate - true| (m)")
    a2.set_xlabel("simulation time (s)")
    a1.set_title(
        f"{loop.s.name}: tracking error in flight (dots: settled, where scored; dotted: settle "
        "tolerance)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_all(folder: Path, loop: FlightLoop, result: TrialResult) -> list[Path]:
    """Every plot of a trial into ``folder``; returns the files written."""
    written = []
    if result.episodes:
        p = folder / "footprints.png"
        plot_footprints(p, loop, result.episodes[-1])
        written.append(p)
    p = folder / "trajectories.png"
    plot_trajectories(p, loop)
    written.append(p)
    p = folder / "tracking_error.png"
    plot_tracking(p, loop, result)
    written.append(p)
    return written
