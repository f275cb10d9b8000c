"""Predicted behaviour of one designed loop, from python-control.

``step_info`` on the sampled closed loop (latency included), ``stability_margins`` on the
loop broken at the plant input, and the closed-loop bandwidth (-3 dB). python-control's
``bandwidth`` searches beyond Nyquist for sampled systems, so the discrete bandwidth is read
off the frequency response up to Nyquist instead.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from controllers.loop import Gains, closed_loop, loop_transfer
from controllers.plant import Array, DiscretePlant


@dataclass(frozen=True)
class Prediction:
    """What the linear model predicts for one axis.

    ``step`` is ``control.step_info`` of the set-point step (times in s, overshoot in %),
    scaled to the step size; ``margins`` holds gain margin (ratio and dB), phase margin
    (deg), their crossover frequencies (rad/s) and the stability margin; ``bandwidth_rad_s``
    the -3 dB closed-loop bandwidth. ``t`` (N,) s, ``y`` (N,) position and ``u`` (N,) command
    are the predicted step response.
    """

    step: dict[str, float]
    margins: dict[str, float]
    bandwidth_rad_s: float
    t: Array
    y: Array
    u: Array

    def as_dict(self) -> dict[str, Any]:
        """Figures only (no arrays), for ``summary.json``."""
        return {
            "overshoot_pct": self.step["Overshoot"],
            "settling_s": self.step["SettlingTime"],
            "rise_s": self.step["RiseTime"],
            "peak_time_s": self.step["PeakTime"],
            "peak_command": float(np.abs(self.u).max()),
            **self.margins,
            "bandwidth_rad_s": self.bandwidth_rad_s,
        }


def margins(p: DiscretePlant, g: Gains) -> dict[str, float]:
    """``control.stability_margins`` of the loop, named.

    Computed on the loop's frequency response on a dense log grid up to Nyquist: for sampled
    loops python-control's default falls back to its own coarser grid, which can miss a
    gain crossover (a margin of inf for a loop that has one).
    """
    omega = np.logspace(-3, math.log10(math.pi / p.dt * 0.9999), 4000)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="stability_margins")
        gm, pm, sm, wpc, wgc, _wms = control.stability_margins(
            control.frd(loop_transfer(p, g), omega)
        )
    gm = float(gm)
    return {
        "gain_margin": gm,
        "gain_margin_db": 20 * math.log10(gm) if gm > 0 and math.isfinite(gm) else math.inf,
        "phase_margin_deg": float(pm),
        "stability_margin": float(sm),
        "phase_crossover_rad_s": float(wpc),
        "gain_crossover_rad_s": float(wgc),
    }


def discrete_bandwidth(sys: control.StateSpace, dbdrop: float = -3.0) -> float:
    """First frequency (rad/s) below Nyquist where |T| drops ``dbdrop`` dB under its DC gain."""
    dt = float(sys.dt)
    omega = np.logspace(-3, math.log10(math.pi / dt * 0.999), 2000)
    resp = sys(np.exp(1j * omega * dt))
    mag = np.abs(np.asarray(resp).reshape(-1))
    dc = abs(complex(np.asarray(sys.dcgain()).reshape(-1)[0]))
    below = np.nonzero(mag < dc * 10 ** (dbdrop / 20))[0]
    return float(omega[below[0]]) if below.size else math.inf


def predict(p: DiscretePlant, g: Gains, step: float, duration_s: float) -> Prediction:
    """Step response, step metrics, margins and bandwidth of the sampled, delayed loop."""
    cl = closed_loop(p, g)
    t: Array = np.arange(round(duration_s / p.dt) + 1, dtype=np.float64) * p.dt
    resp = control.step_response(cl, t, squeeze=False)
    out = np.asarray(resp.outputs)  # (outputs, inputs, N)
    y = out[0, 0] * step
    u = out[1, 0] * step
    info = control.step_info(y, timepts=t, final_output=step)
    scaled = {k: float(v) for k, v in info.items()}
    return Prediction(
        step=scaled,
        margins=margins(p, g),
        bandwidth_rad_s=discrete_bandwidth(cl[0, 0]),
        t=t,
        y=y,
        u=u,
    )
