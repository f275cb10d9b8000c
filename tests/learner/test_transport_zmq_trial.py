"""``testbed trial --agents processes``: agent processes fly the hardware-in-the-loop trial.

The trial trains in-process (fast), then the team is moved into one process per agent
(``ProcessTeam.from_team``) and flies: the summary must be the in-process one apart from wall
times. A killed agent ends the trial as failed with the reason, landed, its bag written.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from learner.train import load_policy
from scenarios import load_scenario, to_toml, with_overrides
from testbed.cli import build_parser

VARYING = {"wall_s", "train_wall_s", "flight_wall_s", "real_time_factor", "started_utc", "argv"}
AGENTS = {
    "agents_mode",
    "agent_rounds",
    "agent_fallbacks",
    "agent_fallback_reasons",
    "agent_bootstrap_failures",
}


def trial(
    scenario: Path, out: Path, *flags: str, learn: bool = False
) -> tuple[int, dict[str, Any]]:
    argv = ["trial", str(scenario), "--quiet", "--out", str(out), *flags]
    if not learn:
        argv.append("--no-learn")
    ns = build_parser().parse_args(argv)
    code = int(ns._run(ns))
    return code, json.loads((out / "summary.json").read_text())


def test_trial_with_agent_processes(tmp_path: Path) -> None:
    s = with_overrides(
        load_scenario("lab_2drone"),
        {"trial.train_episodes": 300, "trial.max_steps": 12, "trial.episodes": 2},
    )
    path = tmp_path / "s.toml"
    path.write_text(to_toml(s))
    code_a, a = trial(path, tmp_path / "inprocess")
    code_b, b = trial(path, tmp_path / "processes", "--agents", "processes")
    assert code_a == code_b == 0
    assert b["agents_mode"] == "processes" and b["agent_rounds"] >= 2
    assert b["agent_fallbacks"] == 0
    assert {k: v for k, v in a.items() if k not in VARYING | AGENTS} == {
        k: v for k, v in b.items() if k not in VARYING | AGENTS
    }

    killed = tmp_path / "killed.toml"
    killed.write_text(
        to_toml(
            with_overrides(
                s,
                {
                    "agents.kill_agent": "ardrone2",
                    "agents.kill_at_step": 1,
                    "agents.dead_after_s": 1.0,
                    "trial.episodes": 3,
                },
            )
        )
    )
    out = tmp_path / "killed"
    code, summary = trial(killed, out, "--agents", "processes", learn=True)
    assert code == 1
    assert summary["status"] == "failed"
    assert "agent 'ardrone2' is dead: no heartbeat" in summary["reason"]
    assert summary["landed"] is True
    assert (out / summary["bag"]).exists()
    # What the team learned online is kept: the survivor's current theta, the dead agent's
    # last snapshot (from before the trial's first episode ended), each said in the summary
    # and the policy's metadata.
    trained = summary["trained_episodes"]
    assert summary["agent_thetas"] == {
        "ardrone1": {"episodes_done": trained, "theta": "current"},
        "ardrone2": {"episodes_done": trained, "theta": "last report"},
    }
    policy = load_policy(out / summary["policy_after_trial"])
    assert policy.meta["agent_thetas"] == summary["agent_thetas"]
    assert len(policy.thetas) == 2
