"""Plots of a tuning run (PNG): predicted against flown steps, Bode with margins, the sweep map."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from controllers import Design, loop_transfer
from controllers.plant import Array, Axis
from controllers.runtime import COL_CLIMB, COL_FORWARD
from testbed.tuning.flights import FlownStep

COMMAND_COLUMN = {"xy": COL_FORWARD, "z": COL_CLIMB}
TITLES = {"xy": "lateral (x, 1 m east)", "z": "vertical (0.5 m up)", "yaw": "yaw"}


def _fixed_layout(fig: Figure, wspace: float = 0.25) -> None:
    """Set margins fitting these figures' sizes and labels.

    Set directly: ``tight_layout`` would draw every figure an extra time to measure its text
    (about half of a plot's cost).
    """
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.09, top=0.94, hspace=0.3, wspace=wspace)


def plot_steps(path: Path, design: Design, flown: dict[Axis, FlownStep]) -> None:
    """Position and command of each flown axis: linear prediction against the PyBullet loop."""
    axes = list(flown)
    fig, ax = plt.subplots(2, len(axes), figsize=(5.5 * len(axes), 6), squeeze=False)
    for j, axis in enumerate(axes):
        d, fl = design.axes[axis], flown[axis]
        p = d.prediction
        step = fl.flight.step
        top, bottom = ax[0, j], ax[1, j]
        top.plot(p.t, p.y, label="predicted (python-control)")
        top.plot(fl.t, fl.y, "--", label="simulated (PyBullet, mocap, filter)")
        top.axhspan(step * 0.98, step * 1.02, color="0.85", label="2 % band")
        top.axhline(
            step * (1 + d.spec.overshoot_pct / 100),
            color="r",
            lw=0.8,
            ls=":",
            label=f"spec overshoot {d.spec.overshoot_pct:g} %",
        )
        top.axvline(d.spec.settling_s, color="k", lw=0.8, ls=":", label="spec settling")
        top.set_title(f"{TITLES[axis]}: kp {d.gains.kp:.3g}, kd {d.gains.kd:.3g}")
        top.set_ylabel("position change (m)")
        top.legend(fontsize=7)
        bottom.plot(p.t, p.u, label="predicted")
        if fl.command.size:
            bottom.plot(fl.t, fl.command[:, COMMAND_COLUMN[axis]], "--", label="simulated")
        bottom.set_xlabel("time after the step (s)")
        bottom.set_ylabel("command (fraction)")
        bottom.legend(fontsize=7)
    _fixed_layout(fig)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_bode(path: Path, design: Design) -> None:
    """Bode plot of each axis's loop (broken at the plant input), crossover and margins marked."""
    axes = list(design.axes)
    fig, ax = plt.subplots(2, len(axes), figsize=(5 * len(axes), 6), squeeze=False)
    for j, axis in enumerate(axes):
        d = design.axes[axis]
        p = d.plant
        loop = loop_transfer(p, d.gains)
        omega = np.logspace(-2, math.log10(math.pi / p.dt * 0.999), 600)
        resp = np.asarray(loop(np.exp(1j * omega * p.dt))).reshape(-1)
        mag_db = 20 * np.log10(np.abs(resp))
        phase = np.degrees(np.unwrap(np.angle(resp)))
        m = d.prediction.margins
        ax[0, j].semilogx(omega, mag_db)
        ax[0, j].axhline(0, color="k", lw=0.6)
        ax[0, j].set_title(
            f"{axis}: PM {m['phase_margin_deg']:.1f} deg, GM {m['gain_margin_db']:.1f} dB"
        )
        ax[0, j].set_ylabel("|L| (dB)")
        ax[1, j].semilogx(omega, phase)
        ax[1, j].axhline(-180, color="k", lw=0.6)
        ax[1, j].set_ylabel("phase L (deg)")
        ax[1, j].set_xlabel("frequency (rad/s)")
        for a, name in ((ax[0, j], "gain_crossover_rad_s"), (ax[1, j], "gain_crossover_rad_s")):
            if math.isfinite(m[name]):
                a.axvline(m[name], color="g", ls=":", lw=0.8)
        if math.isfinite(m["phase_crossover_rad_s"]):
            ax[0, j].axvline(m["phase_crossover_rad_s"], color="r", ls=":", lw=0.8)
            ax[1, j].axvline(m["phase_crossover_rad_s"], color="r", ls=":", lw=0.8)
    _fixed_layout(fig)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sweep(path: Path, rows: list[dict[str, Any]], design: Design, factors: Array) -> None:
    """Per flown axis, maps of the simulated settling time and overshoot over (kp, kd) factors."""
    axes = sorted({r["axis"] for r in rows}, key=["xy", "z", "yaw"].index)
    k = len(factors)
    fig, ax = plt.subplots(len(axes), 2, figsize=(10, 4 * len(axes)), squeeze=False)
    for i, axis in enumerate(axes):
        sel = [r for r in rows if r["axis"] == axis]
        ts = np.array([r["simulated"]["settling_s"] for r in sel], dtype=float).reshape(k, k)
        os_ = np.array([r["simulated"]["overshoot_pct"] for r in sel], dtype=float).reshape(k, k)
        d = design.axes[axis]
        for a, data, label in (
            (ax[i, 0], ts, "settling time (s)"),
            (ax[i, 1], os_, "overshoot (%)"),
        ):
            im = a.imshow(data.T, origin="lower", aspect="auto", cmap="viridis")
            a.set_xticks(range(k), [f"{d.gains.kp * f:.3g}" for f in factors], fontsize=7)
            a.set_yticks(range(k), [f"{d.gains.kd * f:.3g}" for f in factors], fontsize=7)
            a.set_xlabel("kp")
            a.set_ylabel("kd")
            a.set_title(f"{axis}: simulated {label}")
            centre = int(np.argmin(np.abs(np.log(factors))))
            a.plot([centre], [centre], "r+", ms=12, mew=2)
            for (x, y), v in np.ndenumerate(data):
                if np.isfinite(v):
                    a.text(x, y, f"{v:.3g}", ha="center", va="center", fontsize=6, color="w")
            fig.colorbar(im, ax=a)
    _fixed_layout(fig, wspace=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
