"""Replay of a recorded bag (lab or testbed): filters, open-loop re-simulation, decision checks.

Used by ``testbed replay``; each step is a function over :class:`mocap.bags.recorded.Recorded`::

    with open_bag(path) as bag:
        rec = read_recorded(bag, load_topic_map(map_path))
    tracks = run_filters(scenario, rec)                 # Kalman filters over the mocap poses
    resim = resimulate(scenario, rec)                   # PyBullet, recorded commands, open loop
    checks = check_decisions(scenario, rec.decisions)   # coverage and GR recomputed

Re-simulation: each drone starts at its recorded state at the first event, a take-off request
or a command (ground truth if recorded, else the first mocap pose; position, heading and, when
flying, velocity as the world's per-drone ``DroneStart``): on the floor if its own first event
is a take-off, else hovering. Then
the recorded ardrone_autonomy requests (take-off, land, reset) and commands are handed to the
link at their stamps (commands zero-order hold). The simulated
position is compared with the recorded one (ground truth, else mocap) at the recorded times.
"""

from __future__ import annotations

import dataclasses
import logging
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mocap.bags import BodyRecord, Recorded
from mocap.filters import FilterBank
from mocap.frames import FrameBatch, yaw_from_quaternion
from scenarios import InputError, Scenario, load_scenario, scenario_from_dict
from testbed.drone import DroneStart, LabWorld, Mode
from testbed.progress import bar
from testbed.runs import atomic_path

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
DEFAULT_SCENARIO = "lab_2drone"


def resolve_scenario(rec: Recorded, name_or_path: str | None, bag: Path) -> tuple[Scenario, str]:
    """The scenario to replay with: ``--scenario``, else the bag's own, else ``lab_2drone``."""
    if name_or_path is not None:
        scenario = load_scenario(name_or_path)
        _say_mismatch(scenario, rec, str(name_or_path))
        return scenario, str(name_or_path)
    if rec.scenario_text is not None:
        try:
            data = tomllib.loads(rec.scenario_text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{bag}: /testbed/scenario: not valid TOML ({exc})") from None
        return scenario_from_dict(data, f"{bag}:/testbed/scenario"), "bag"
    return load_scenario(DEFAULT_SCENARIO), DEFAULT_SCENARIO


def uav_mismatch(scenario: Scenario, rec: Recorded) -> str | None:
    """How the scenario's UAVs differ from the bag's bodies (None when they are the same)."""
    uavs = sorted(u.name for u in scenario.uavs)
    bodies = sorted(rec.names)
    if uavs == bodies:
        return None
    return (
        f"{scenario.name} flies {len(uavs)} UAVs {uavs}; the bag records {len(bodies)} bodies "
        f"{bodies}: the bodies fly with its [drone] and filters"
    )


def _say_mismatch(scenario: Scenario, rec: Recorded, source: str) -> None:
    mismatch = uav_mismatch(scenario, rec)
    if mismatch is not None:
        log.warning("--scenario %s: %s", source, mismatch)


# -- frame checks ----------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameChecks:
    """What was wrong with one body's recorded frames.

    Attributes:
        invalid: frames with a non-finite position or orientation, or a zero quaternion
            (dropped before the filters, as a mocap driver drops an untracked body's frame).
        backwards: frames whose capture stamp is earlier than the previous frame's
            (arrival order): a clock that jumped back, or frames replayed twice.
    """

    invalid: int
    backwards: int


def invalid_frame_mask(frames: FrameBatch) -> NDArray[np.bool_]:
    """(m,) True for frames whose pose cannot be used: any NaN or infinity, or |q| = 0."""
    finite = np.isfinite(frames.position_m).all(axis=1) & np.isfinite(frames.quaternion_xyzw).all(
        axis=1
    )
    norm = np.linalg.norm(
        np.where(np.isfinite(frames.quaternion_xyzw), frames.quaternion_xyzw, 0), axis=1
    )
    return ~finite | (norm < 1e-9)


def backwards_stamps(capture_time_s: FloatArray) -> int:
    """How many frames (in arrival order) carry a capture stamp before the previous one's."""
    t = np.asarray(capture_time_s, dtype=np.float64)
    return int((np.diff(t) < 0).sum()) if len(t) > 1 else 0


def checked_frames(rec: Recorded) -> tuple[Recorded, dict[str, FrameChecks]]:
    """``rec`` without its invalid frames, and per body what the checks found."""
    checks: dict[str, FrameChecks] = {}
    bodies = []
    for b in rec.bodies:
        f = b.frames
        bad = invalid_frame_mask(f)
        checks[b.body] = FrameChecks(int(bad.sum()), backwards_stamps(f.capture_time_s))
        if bad.any():
            b = dataclasses.replace(b, frames=f.select(np.flatnonzero(~bad)))
        bodies.append(b)
    return dataclasses.replace(rec, bodies=tuple(bodies)), checks


# -- filters ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class FilterTrack:
    """One body's filtered track at its frames' arrival times.

    ``t_s`` (k,), ``position_m`` (k, 3) estimates (latency compensated to arrival);
    ``frames``, ``lost``, ``rejected``: the filter's counters at the end.
    """

    t_s: FloatArray
    position_m: FloatArray
    frames: int
    lost: int
    rejected: int


def run_filters(scenario: Scenario, rec: Recorded, quiet: bool = True) -> dict[str, FilterTrack]:
    """The scenario's Kalman filters over the recorded frames, in arrival order."""
    names = rec.names
    bank = FilterBank.from_scenario(scenario, names)
    merged = FrameBatch.concatenate(names, [b.frames for b in rec.bodies])
    order = np.argsort(merged.arrival_time_s, kind="stable")
    batch = merged.select(order)
    t_out: dict[str, list[float]] = {b: [] for b in names}
    p_out: dict[str, list[FloatArray]] = {b: [] for b in names}
    progress = bar(len(batch), "filters", quiet)
    for k in range(len(batch)):
        one = batch.select(np.array([k]))
        bank.update(one)
        t = float(batch.arrival_time_s[k])
        i = int(batch.body_index[k])
        est = bank.estimate(t)
        if est.valid[i]:
            t_out[names[i]].append(t)
            p_out[names[i]].append(est.position_m[i].copy())
        progress.update(1)
    progress.close()
    final = bank.estimate(float(batch.arrival_time_s[-1]) if len(batch) else 0.0)
    return {
        b: FilterTrack(
            np.array(t_out[b]),
            np.array(p_out[b]).reshape(-1, 3),
            int(final.frames[i]),
            int(final.lost[i]),
            int(final.rejected[i]),
        )
        for i, b in enumerate(names)
    }


def stream_gaps(capture_time_s: FloatArray) -> tuple[float, int]:
    """(nominal rate in Hz, frames lost) of one body's stream, from its own capture times.

    The nominal period is the median interval (a lab's stream need not run at the scenario's
    rate); a gap of k periods counts k - 1 lost frames. Intervals are taken in arrival order
    and only forward ones count: a stamp that jumps back (:func:`backwards_stamps`) is not a
    gap, nor is the stretch it repeats.
    """
    t = np.asarray(capture_time_s, dtype=np.float64)
    if len(t) < 2:
        return 0.0, 0
    # Forward intervals from the latest stamp seen so far (a jump back repeats a span).
    latest = np.maximum.accumulate(t)
    dt = np.diff(latest)
    dt = dt[dt > 0]
    if not len(dt):
        return 0.0, 0
    period = float(np.median(dt))
    if period <= 0:
        return 0.0, 0
    lost = int(np.maximum(np.rint(dt / period) - 1, 0).sum())
    return 1.0 / period, lost


# -- re-simulation -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Resim:
    """Simulated against recorded positions of one drone at the recorded times.

    ``t_s`` (k,), ``recorded_m`` and ``simulated_m`` (k, 3); ``rmse_m`` (3,) per axis (x, y, z);
    ``reference`` says what was recorded: ``ground_truth`` or ``mocap``.
    """

    t_s: FloatArray
    recorded_m: FloatArray
    simulated_m: FloatArray
    rmse_m: FloatArray
    reference: str


def _reference(b: BodyRecord) -> tuple[FloatArray, FloatArray, FloatArray, str]:
    """(t (k,), positions (k, 3), rows with quaternion and velocity (k, 10) or None, name)."""
    if len(b.ground_truth):
        v = b.ground_truth.values
        return b.ground_truth.t_s, v[:, 0:3], v, "ground_truth"
    f = b.frames
    order = np.argsort(f.capture_time_s, kind="stable")
    rows = np.zeros((len(f), 10))
    rows[:, 0:3] = f.position_m[order]
    rows[:, 3:7] = f.quaternion_xyzw[order]
    return f.capture_time_s[order], f.position_m[order], rows, "mocap"


def _initial_rows(t0: float, t: FloatArray, rows: FloatArray) -> FloatArray:
    """The recorded state at ``t0``: the row at or just before it (else the first)."""
    k = int(np.searchsorted(t, t0 + 1e-9, side="right")) - 1
    return rows[max(k, 0)]


@dataclass(frozen=True)
class RequestSchedule:
    """The recorded requests of the re-flown drones, in ticks after the first event.

    ``ticks`` (k,) int64 in order; ``kinds`` (k,) ``takeoff``/``land``/``reset``;
    ``body`` (k,) int64 index of the drone each request went to.
    """

    ticks: NDArray[np.int64]
    kinds: tuple[str, ...]
    body: NDArray[np.int64]

    @classmethod
    def of(cls, bodies: list[BodyRecord], t0: float, dt: float) -> RequestSchedule:
        """The bodies' requests from ``t0`` on, as ticks of ``dt``, in time order."""
        rows = [
            (round((t - t0) / dt), i, kind)
            for i, b in enumerate(bodies)
            for t, kind in zip(b.requests.t_s.tolist(), b.requests.kinds, strict=True)
            if t >= t0 - 0.5 * dt
        ]
        rows.sort(key=lambda r: r[0])  # stable: same-tick requests keep each body's order
        return cls(
            np.array([r[0] for r in rows], dtype=np.int64),
            tuple(r[2] for r in rows),
            np.array([r[1] for r in rows], dtype=np.int64),
        )


def _takeoff_times_s(b: BodyRecord) -> list[float]:
    req = b.requests
    return [t for t, k in zip(req.t_s.tolist(), req.kinds, strict=True) if k == "takeoff"]


def first_event_s(b: BodyRecord) -> float:
    """A body's first event, s: its first take-off request or first command (inf if neither)."""
    t = [float(b.commands.t_s[0])] if len(b.commands) else []
    return min(t + _takeoff_times_s(b), default=float("inf"))


def starts_landed(b: BodyRecord) -> bool:
    """Whether a body's first event is a take-off request (it then starts on the floor)."""
    takeoffs = _takeoff_times_s(b)
    if not takeoffs:
        return False
    return not len(b.commands) or takeoffs[0] <= float(b.commands.t_s[0])


def _send_requests(world: LabWorld, kinds: tuple[str, ...], body: NDArray[np.int64]) -> None:
    """Hand one tick's requests to the world, grouped by kind, in the order recorded.

    ``reset`` is ardrone_autonomy's emergency toggle: emergency for a drone not in emergency,
    back to landed for one that is.
    """
    n = world.n
    for kind in dict.fromkeys(kinds):
        mask = np.zeros(n, dtype=bool)
        mask[body[[k == kind for k in kinds]]] = True
        if kind == "takeoff":
            world.takeoff(mask)
        elif kind == "land":
            world.land(mask)
        else:
            in_emergency = world.state().mode == int(Mode.EMERGENCY)
            if (mask & ~in_emergency).any():
                world.emergency(mask & ~in_emergency)
            if (mask & in_emergency).any():
                world.reset(mask & in_emergency)


def resimulate(scenario: Scenario, rec: Recorded, quiet: bool = True) -> dict[str, Resim]:
    """Re-fly every body that has commands or requests, open loop, in one PyBullet world.

    Each drone starts at its recorded state at the first event (its first take-off request or
    command, whichever is earlier over all drones): on the floor if its own first event is a
    take-off, else hovering. Commands (zero-order hold) and take-off/land/reset requests are
    handed to the link at their ticks, requests first. Returns per body the comparison over
    the recorded span after the first event.
    """
    bodies = [b for b in rec.bodies if len(b.commands) or len(b.requests)]
    bodies = [b for b in bodies if np.isfinite(first_event_s(b))]
    if not bodies:
        return {}
    names = tuple(b.body for b in bodies)
    refs = {b.body: _reference(b) for b in bodies}
    t0 = min(first_event_s(b) for b in bodies)
    t_end = max(float(refs[b.body][0][-1]) for b in bodies)
    init = np.array([_initial_rows(t0, refs[b.body][0], refs[b.body][2]) for b in bodies])
    landed = np.array([starts_landed(b) for b in bodies])
    world = LabWorld.create(scenario, names, start=_start_states(init, landed), geofence=False)
    sim_t: list[float] = []
    sim_p: list[FloatArray] = []
    try:
        dt = world.clock.dt_s()
        n_ticks = max(1, round((t_end - t0) / dt))
        # Per body: command stamps relative to t0 in ticks, and the next one to send.
        cmd_ticks = [np.rint((b.commands.t_s - t0) / dt).astype(np.int64) for b in bodies]
        nxt = [0] * len(bodies)
        current = np.zeros((len(bodies), 4))
        requests = RequestSchedule.of(bodies, t0, dt)
        r_next = 0
        progress = bar(n_ticks, "resimulate", quiet)
        for tick in range(n_ticks + 1):
            if r_next < len(requests.ticks) and requests.ticks[r_next] <= tick:
                r_end = int(np.searchsorted(requests.ticks, tick, side="right"))
                _send_requests(world, requests.kinds[r_next:r_end], requests.body[r_next:r_end])
                r_next = r_end
            changed = False
            for i, b in enumerate(bodies):
                ticks = cmd_ticks[i]
                while nxt[i] < len(ticks) and ticks[nxt[i]] <= tick:
                    current[i] = b.commands.values[nxt[i]]
                    nxt[i] += 1
                    changed = True
            if changed:
                world.send_command(current)
            sim_t.append(t0 + world.t_s)
            sim_p.append(world.state().position_m.copy())
            if tick < n_ticks:
                world.step()
                progress.update(1)
        progress.close()
    finally:
        world.close()
    ts = np.array(sim_t)
    ps = np.array(sim_p)  # (ticks, n, 3)
    out: dict[str, Resim] = {}
    for i, b in enumerate(bodies):
        t_ref, p_ref, _rows, kind = refs[b.body]
        keep = (t_ref >= t0) & (t_ref <= ts[-1])
        t_k = t_ref[keep]
        sim = np.stack([np.interp(t_k, ts, ps[:, i, a]) for a in range(3)], axis=1)
        err = sim - p_ref[keep]
        rmse = np.sqrt(np.mean(err**2, axis=0)) if len(t_k) else np.full(3, np.nan)
        out[b.body] = Resim(t_k, p_ref[keep], sim, rmse, kind)
    return out


def _start_states(rows: FloatArray, landed: NDArray[np.bool_]) -> list[DroneStart]:
    """Each re-flown drone's initial state from its recorded state at the first event.

    Args:
        rows: (n, 10) recorded states: position (m), quaternion ``(x, y, z, w)`` (all zero
            when none was recorded), world velocity (m/s).
        landed: (n,) True for a drone whose own first event is a take-off request.

    Returns:
        Per drone its recorded position and heading (only the heading of the attitude: the
        drone starts level); a flying drone hovers with its recorded velocity, a landed one
        stands on the floor at rest.
    """
    yaw = yaw_from_quaternion(rows[:, 3:7])  # 0 for the all-zero rows of no attitude
    return [
        DroneStart(
            (r[0], r[1], r[2]),
            yaw_rad=float(y),
            velocity_m_s=(0.0, 0.0, 0.0) if down else (r[7], r[8], r[9]),
            airborne=not down,
        )
        for r, y, down in zip(rows, yaw, landed.tolist(), strict=True)
    ]


# -- decisions -----------------------------------------------------------------------------------
def check_decisions(scenario: Scenario, decisions: tuple[Any, ...]) -> dict[str, Any]:
    """Recompute coverage, overlap and GR of each decision's state reached; count mismatches."""
    if not decisions:
        return {}
    from learner.game import CoverageGame

    game = CoverageGame(scenario)
    bad: list[int] = []
    for d in decisions:
        state = np.asarray(d.next_state, dtype=np.int64)
        if state.shape[0] != game.m:
            bad.append(int(d.step))
            continue
        f, o = game.counts(state)
        gr = game.global_reward(state)
        if int(f.sum()) != d.coverage or int(o.sum()) != d.overlap or not np.isclose(gr, d.reward):
            bad.append(int(d.step))
    return {
        "count": len(decisions),
        "mismatches": len(bad),
        "mismatched_steps": bad[:20],
        "total_reward": float(sum(d.reward for d in decisions)),
    }


# -- plots ---------------------------------------------------------------------------------------
def lost_spans(capture_time_s: FloatArray) -> FloatArray:
    """(g, 2) ``[start, end]`` capture times (s) of the gaps where frames were lost.

    A gap is a forward interval of at least 1.5 nominal periods (the median interval, as
    :func:`stream_gaps` counts them).
    """
    t = np.maximum.accumulate(np.asarray(capture_time_s, dtype=np.float64))
    if len(t) < 3:
        return np.zeros((0, 2))
    dt = np.diff(t)
    forward = dt[dt > 0]
    if not len(forward):
        return np.zeros((0, 2))
    gap = dt >= 1.5 * float(np.median(forward))
    return np.stack([t[:-1][gap], t[1:][gap]], axis=1)


def plot_tracks(path: Path, rec: Recorded, tracks: dict[str, FilterTrack]) -> None:
    """Tracks per body, raw mocap and filtered: the floor plane, and altitude over time (PNG).

    The altitude panel's time axis is seconds from the bag's start (:attr:`Recorded.start_s`);
    the gaps where mocap frames were lost are shaded in the body's colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = rec.start_s
    fig, (ax, az) = plt.subplots(2, 1, figsize=(7, 8), gridspec_kw={"height_ratios": [3, 1.4]})
    for b in rec.bodies:
        (dots,) = ax.plot(
            b.frames.position_m[:, 0], b.frames.position_m[:, 1], ".", ms=2, label=f"{b.body} mocap"
        )
        colour = dots.get_color()
        tc = b.frames.capture_time_s - t0
        az.plot(tc, b.frames.position_m[:, 2], ".", ms=2, color=colour, label=f"{b.body} mocap")
        tr = tracks.get(b.body)
        if tr is not None and len(tr.t_s):
            ax.plot(tr.position_m[:, 0], tr.position_m[:, 1], "-", lw=1, label=f"{b.body} filtered")
            az.plot(tr.t_s - t0, tr.position_m[:, 2], "-", lw=1, color=colour)
        spans = lost_spans(b.frames.capture_time_s)
        for k, (s0, s1) in enumerate(spans.tolist()):
            az.axvspan(
                s0 - t0, s1 - t0, color=colour, alpha=0.25, lw=0,
                label=f"{b.body} lost frames ({len(spans)} gaps)" if k == 0 else None,
            )  # fmt: skip
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    ax.set_title("recorded mocap and filtered tracks")
    az.set_xlabel("time from the bag's start (s)")
    az.set_ylabel("z altitude (m)")
    az.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def plot_resim(path: Path, resim: dict[str, Resim], start_s: float = 0.0) -> None:
    """Per axis and drone: recorded against re-simulated position over time (PNG).

    Time on the axis is seconds from ``start_s`` (the bag's start, :attr:`Recorded.start_s`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for body, r in resim.items():
        for a, name in enumerate("xyz"):
            (line,) = axes[a].plot(
                r.t_s - start_s, r.recorded_m[:, a], "-", lw=1.2, label=f"{body} {r.reference}"
            )
            axes[a].plot(
                r.t_s - start_s,
                r.simulated_m[:, a],
                "--",
                lw=1,
                color=line.get_color(),
                label=f"{body} resim",
            )
            axes[a].set_ylabel(f"{name} (m)")
    axes[-1].set_xlabel("time from the bag's start (s)")
    axes[0].legend(fontsize=7, ncol=2)
    axes[0].set_title("re-simulated (open loop) against recorded")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
