"""sweep refuses, before any run, arguments its command's parser refuses and figures no
summary of that command has; after the runs, a figure no completed summary holds fails it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from scenarios import load_scenario, with_overrides
from testbed.cli import main
from testbed.commands.sweep import _figures_nobody_has
from testbed.learning.run import learn_run
from testbed.sweep.spec import RUN_KEYS, SUMMARY_KEYS

SPEC = 'command = "{command}"\nscenario = "lab_2drone"\nargs = {args}\nfigures = {figures}\n'


def _spec(tmp_path: Path, command: str = "learn", args: str = "[]", figures: str = "") -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.format(command=command, args=args, figures=figures))
    return path


@pytest.mark.parametrize(
    ("command", "args", "needle"),
    [
        ("learn", '["--episodes", "ten"]', "--episodes: invalid int value: 'ten'"),
        ("trial", '["--episodes", "0"]', "expected at least 1"),
        ("learn", '["--approx", "dqn"]', "invalid choice: 'dqn'"),
        ("tune", '["--no-such-flag"]', "unrecognized arguments: --no-such-flag"),
    ],
)
def test_args_the_command_refuses_are_refused_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, args: str, needle: str
) -> None:
    figure = '["wall_s"]'
    out = tmp_path / "out"
    assert main(["sweep", str(_spec(tmp_path, command, args, figure)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "args:" in err, err
    assert not out.exists()


def test_unknown_figure_refused_before_any_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = _spec(tmp_path, figures='["greedy_sucess_rate"]')
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no learn summary has 'greedy_sucess_rate'" in err and "greedy_success_rate" in err
    assert not out.exists()
    # Dotted figures are checked on their first part.
    spec = _spec(tmp_path, command="tune", figures='["acceptance.passed", "acceptanse.x"]')
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    assert "'acceptanse.x'" in capsys.readouterr().err


def test_summary_keys_cover_a_real_learn_summary(tmp_path: Path) -> None:
    """Every key a learn run writes is a figure the sweep accepts (a new key goes into
    testbed.sweep.spec.SUMMARY_KEYS)."""
    s = with_overrides(load_scenario("lab_2drone"), {"learner.eval_starts": 5})
    summary = learn_run(s, "fsr", 2, tmp_path / "learn")
    unknown = set(summary) - SUMMARY_KEYS["learn"] - set(RUN_KEYS)
    assert not unknown, f"add {sorted(unknown)} to SUMMARY_KEYS['learn']"


def test_summary_keys_cover_a_real_trial_summary(tmp_path: Path) -> None:
    """Every key a (short, simulated) trial writes is a figure the sweep accepts."""
    out = tmp_path / "trial"
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        'extends = "lab_2drone"\nname = "short"\n[trial]\ntrain_episodes = 20\nmax_steps = 2\n'
    )
    main(["trial", str(scenario), "--episodes", "1", "--quiet", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    unknown = set(summary) - SUMMARY_KEYS["trial"] - set(RUN_KEYS)
    assert not unknown, f"add {sorted(unknown)} to SUMMARY_KEYS['trial']"


def test_figure_no_completed_run_has_is_found() -> None:
    summaries = [
        {"status": "completed", "a": 1, "b": {"c": 2}},
        {"status": "failed", "x": 3},
    ]
    assert _figures_nobody_has(("a", "b.c", "x", "b.d"), summaries) == ["x", "b.d"]
    assert _figures_nobody_has(("x",), [{"status": "failed"}]) == []
