"""``testbed bench learner``: learner steps per second and CE solve times, side by side.

Figures (one run, same machine, same games):

- ``steps_per_s_lab_2drone``: training steps per second on ``lab_2drone`` with FSR and the
  shared reward (all Q_i coincide, so the closed form is used: detected, not assumed).
- ``steps_per_s_paper_sim_3uav``: the same on ``paper_sim_3uav`` (3 UAVs, 216 joint actions).
- ``steps_per_s_paper_sim_3uav_lp`` (``..._cvxpy``, ``steps_per_s_lab_2drone_lp``): 3 UAVs
  with a CE LP deciding every step (``ce_solver`` forced to highspy / cvxpy), exploration
  off, each UAV learning from its own reward (general sum), so the agents' Q, and the stage
  game, change at every step: a fresh LP per step, solved once for the agents of this
  process (``Team(share_lp=True)``, the default); ``lps_per_step_*`` beside each counts the
  LPs actually solved per step (about 1; answers of the shared memo not counted).
  ``..._lp_each_agent``: every agent solves its own LP (about m per step), as each agent of
  a distributed team does on its own core. ``..._lp_cached``: thetas frozen, so states met
  again repeat their stage game and the memo answers them (fewer LPs than steps).
- ``ce_us_closed_form``, ``ce_us_highspy``, ``ce_us_cvxpy``, ``ce_us_osqp``: median
  microseconds per stage game for 3 UAVs (``_lab`` suffix: 2 UAVs); closed form on a shared
  Q, the LPs on random general-sum games; ``ratio_*`` between them.
- ``ce_us_simplex_fresh`` / ``ce_us_highspy_fresh``: one uCE LP on a fresh random general-sum
  game per call, by the compiled dual simplex with its proof of optimality (the ``auto``
  path) and by HiGHS warm-started from the previous call's basis (as a learning run's
  consecutive steps would); ``ce_simplex_fresh_failures``: answers the simplex could not
  prove (HiGHS answered them). ``steps_per_s_paper_sim_3uav_lp_auto``: the fresh-LP case on
  the ``auto`` path.
- ``steps_per_s_lab_2drone_compiled``, ``steps_per_s_paper_sim_3uav_compiled``: the same
  training (same seeds, same episodes bit for bit) by the compiled team
  (:mod:`learner.compiled`), median of 5 fresh teams; ``speedup_compiled_*``: over the agent
  objects' rate measured in the same run (``cpu_*``: per CPU second of this process, steadier
  on a shared machine); ``compiled_load_s``: loading the cached kernels (or
  compiling them, on a fresh install) in this process, not included in the rates.
- ``theta_bytes_per_agent_*``: memory of one agent's theta (``..._rbf_paper``: the paper's
  RBF, 144 weights for 3 UAVs).
- ``cpu_steps_per_s_*``: the training rates per CPU second of this process.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from learner.agents import Team
from learner.ce import CeSolver, HighsLp, SimplexLp
from learner.compiled import compiled_team, warm_up
from learner.game import CoverageGame
from learner.train import random_start, train
from scenarios import load_scenario, with_overrides

NAME = "learner"
HELP = "learner steps/s (closed form vs highspy vs cvxpy) and CE solve times"


def _train_rate(
    scenario: str, approx: str, episodes: int, seed: int = 1
) -> tuple[float, float, int]:
    """Training steps per wall second and per CPU second.

    Training steps per wall second and per CPU second (steadier on a shared machine) over
    ``episodes`` episodes of at most 300 steps.
    """
    s = load_scenario(scenario)
    g = CoverageGame(s)
    team = Team(g, approx, seed)
    train(g, team, 2, seed=seed, max_steps=300)  # warm-up
    c0 = time.process_time()
    res = train(g, team, episodes, seed=seed + 1, first_episode=2, max_steps=300)
    cpu = time.process_time() - c0
    return res.steps_per_s, res.total_steps / max(cpu, 1e-9), team.agents[0].theta.nbytes


def _compiled_rate(
    scenario: str, episodes: int, reps: int, seed: int = 1
) -> tuple[float, float, float]:
    """The compiled team's training rate on the same episodes as :func:`_train_rate`.

    The same seeds, warm-up and step cap as the agents' measurement (so the same episodes,
    bit for bit); a fresh team per repetition, the median of ``reps`` rates.

    Returns:
        (steps per wall second, steps per CPU second of this process, seconds to load or
        compile the kernels in this process).
    """
    s = load_scenario(scenario)
    g = CoverageGame(s)
    t0 = time.perf_counter()
    warm_up(g, ("fsr",))
    load_s = time.perf_counter() - t0
    rates = []
    cpu_rates = []
    for _ in range(reps):
        team = compiled_team(Team(g, "fsr", seed))
        assert team is not None, "the compiled team must apply to FSR with the shared reward"
        train(g, team, 2, seed=seed, max_steps=300)  # the agents' warm-up episodes
        c0 = time.process_time()
        res = train(g, team, episodes, seed=seed + 1, first_episode=2, max_steps=300)
        cpu = time.process_time() - c0
        rates.append(res.steps_per_s)
        cpu_rates.append(res.total_steps / max(cpu, 1e-9))
    return float(np.median(rates)), float(np.median(cpu_rates)), load_s


def _lps_solved(team: Team) -> int:
    """LPs the team's agents actually solved (memo answers of a shared LP not counted)."""
    total = 0
    for a in team.agents:
        solver = getattr(a, "solver", None)
        if solver is not None:
            c = solver.counts
            total += sum(v for k, v in c.items() if k not in ("closed", "memo")) - c.get("memo", 0)
    return total


def _lp_rate(
    scenario: str, solver: str, steps: int, share: bool = True, fresh: bool = True
) -> tuple[float, float]:
    """(steps per second, LPs solved per step) with a CE LP deciding every step.

    Small random thetas make the stage games general-sum; exploration is off, so every step
    decides through the CE. ``fresh``: the agents learn from their own rewards (general sum),
    so their Q, and the stage game, change at every step: each step solves a new LP (shared
    by the agents of this process when ``share``). Not ``fresh`` (the cached case): thetas
    frozen, so a state met again repeats its stage game and the shared memo answers it.
    """
    s = with_overrides(load_scenario(scenario), {"learner.ce_solver": solver})
    g = CoverageGame(s)
    team = Team(g, "fsr", 1, share_lp=share)
    rng = np.random.default_rng(5)
    for a in team.agents:
        a.theta[:] = rng.normal(scale=0.01, size=a.theta.shape)
    team.set_learning(fresh)
    done = 0
    t0 = time.perf_counter()
    while done < steps:
        state = random_start(g, rng)
        for _ in range(min(50, steps - done)):
            actions = team.act(state, 0.0)
            nxt = g.step_cells(state, actions)
            flats = [g.flat(c) for c in nxt.tolist()]
            goal = g.success_flat(flats)
            team.observe(g.rewards(nxt, goal, own=fresh), goal)
            state = nxt
            done += 1
            if goal:
                break
        else:
            team.finish(state)
    rate = done / (time.perf_counter() - t0)
    return rate, _lps_solved(team) / done


def _ce_times(m: int, reps: int) -> dict[str, float]:
    rng = np.random.default_rng(11)
    n = 6**m
    general = [rng.normal(size=(m, n)) for _ in range(reps)]
    common = [np.repeat(rng.normal(size=(1, n)), m, axis=0) for _ in range(reps)]
    out = {}
    for path, games in (
        ("closed_form", common),
        ("highspy", general),
        ("cvxpy", general),
        ("osqp", general),
    ):
        solver = CeSolver(m, "uCE", "auto" if path == "closed_form" else path)
        k = max(3, reps // 5) if path in ("cvxpy", "osqp") else reps
        with contextlib.suppress(RuntimeError):
            solver.solve(games[0])  # compile / warm
        ts = []
        failed = 0
        for qs in games[:k]:
            t = time.perf_counter()
            try:
                if path == "closed_form":
                    solver.solve_rows(list(qs))
                else:
                    solver.solve(qs)
            except RuntimeError:
                failed += 1
            ts.append((time.perf_counter() - t) * 1e6)
        out[path] = float(np.median(ts))
        out[f"{path}_failures"] = failed
    out.update(_fresh_lp_times(general))
    return out


def _fresh_lp_times(games: list[np.ndarray]) -> dict[str, float]:
    """Median us of one uCE LP on a fresh general-sum game per call, side by side.

    ``simplex_fresh``: the compiled dual simplex with its proof (``auto``'s general-sum path);
    ``highspy_fresh``: HiGHS warm-started from the previous call's basis, as consecutive
    steps of a learning run would reuse it.
    """
    simplex = SimplexLp()
    warm = HighsLp(warm_start=True)
    c0 = games[0].sum(axis=0)
    simplex.solve_q(games[0], c0)  # compiled code loaded
    warm.solve_q(games[0], c0)
    ts: dict[str, list[float]] = {"simplex_fresh": [], "highspy_fresh": []}
    for qs in games[1:]:
        c = qs.sum(axis=0)
        for key, lp in (("simplex_fresh", simplex), ("highspy_fresh", warm)):
            t = time.perf_counter()
            lp.solve_q(qs, c)
            ts[key].append((time.perf_counter() - t) * 1e6)
    out = {k: float(np.median(v)) for k, v in ts.items()}
    out["simplex_fresh_failures"] = simplex.fallbacks  # not proved: HiGHS answered
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add this benchmark's options to the ``testbed bench`` parser."""
    pass


def run(args: argparse.Namespace) -> dict[str, float | int]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    fig: dict[str, float | int] = {}
    lab_rate, lab_cpu, lab_bytes = _train_rate("lab_2drone", "fsr", 60 if quick else 300)
    fig["steps_per_s_lab_2drone"] = lab_rate
    fig["cpu_steps_per_s_lab_2drone"] = lab_cpu
    p_rate, p_cpu, p_bytes = _train_rate("paper_sim_3uav", "fsr", 10 if quick else 60)
    fig["steps_per_s_paper_sim_3uav"] = p_rate
    fig["cpu_steps_per_s_paper_sim_3uav"] = p_cpu
    reps = 2 if quick else 5
    lab_fast, lab_fast_cpu, load_s = _compiled_rate("lab_2drone", 60 if quick else 300, reps)
    fig["steps_per_s_lab_2drone_compiled"] = lab_fast
    fig["cpu_steps_per_s_lab_2drone_compiled"] = lab_fast_cpu
    fig["speedup_compiled_lab_2drone"] = lab_fast / lab_rate
    fig["cpu_speedup_compiled_lab_2drone"] = lab_fast_cpu / lab_cpu
    p_fast, p_fast_cpu, _ = _compiled_rate("paper_sim_3uav", 10 if quick else 60, reps)
    fig["steps_per_s_paper_sim_3uav_compiled"] = p_fast
    fig["cpu_steps_per_s_paper_sim_3uav_compiled"] = p_fast_cpu
    fig["speedup_compiled_paper_sim_3uav"] = p_fast / p_rate
    fig["cpu_speedup_compiled_paper_sim_3uav"] = p_fast_cpu / p_cpu
    fig["compiled_load_s"] = load_s
    steps = 60 if quick else 400
    for key, scen, solver, n, share, fresh in (
        ("paper_sim_3uav_lp", "paper_sim_3uav", "highspy", steps, True, True),
        ("paper_sim_3uav_lp_cached", "paper_sim_3uav", "highspy", steps, True, False),
        ("paper_sim_3uav_lp_each_agent", "paper_sim_3uav", "highspy", steps, False, True),
        ("paper_sim_3uav_cvxpy", "paper_sim_3uav", "cvxpy", 20 if quick else 60, True, True),
        ("lab_2drone_lp", "lab_2drone", "highspy", steps, True, True),
        ("paper_sim_3uav_lp_auto", "paper_sim_3uav", "auto", steps, True, True),
    ):
        rate, lps = _lp_rate(scen, solver, n, share=share, fresh=fresh)
        fig[f"steps_per_s_{key}"] = rate
        fig[f"lps_per_step_{key}"] = lps
    for m, suffix in ((3, ""), (2, "_lab")):
        t = _ce_times(m, 20 if quick else 100)
        for path, us in t.items():
            if path.endswith("_failures"):
                fig[f"ce_{path}{suffix}"] = int(us)
            else:
                fig[f"ce_us_{path}{suffix}"] = us
        fig[f"ratio_highspy_over_closed_form{suffix}"] = t["highspy"] / t["closed_form"]
        fig[f"ratio_highspy_over_simplex_fresh{suffix}"] = t["highspy"] / t["simplex_fresh"]
        fig[f"ratio_cvxpy_over_highspy{suffix}"] = t["cvxpy"] / t["highspy"]
        fig[f"ratio_osqp_over_highspy{suffix}"] = t["osqp"] / t["highspy"]
    fig["ratio_steps_closed_over_lp_paper_sim_3uav"] = p_rate / fig["steps_per_s_paper_sim_3uav_lp"]
    fig["theta_bytes_per_agent_lab_2drone"] = lab_bytes
    fig["theta_bytes_per_agent_paper_sim_3uav"] = p_bytes
    s = load_scenario("paper_sim_3uav")
    g = CoverageGame(s)
    fig["theta_bytes_per_agent_paper_sim_3uav_rbf"] = Team(g, "rbf", 1).agents[0].theta.nbytes
    fig["theta_bytes_per_agent_paper_sim_3uav_rbf_paper"] = (
        Team(g, "rbf_paper", 1).agents[0].theta.nbytes
    )
    fig["theta_bytes_per_agent_paper_sim_3uav_baseline"] = (
        Team(g, "baseline", 1).agents[0].theta.nbytes
    )
    return fig
