"""sweep refuses, before any run, arguments its command's parser refuses and figures no
summary of that command has; after the runs, a figure no completed summary holds fails it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.commands.sweep import _figures_nobody_has
from testbed.summary_keys import RUN_KEYS, SummaryKeys
from testbed.sweep.spec import SWEEP_COMMANDS, declared_keys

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


def test_a_real_learn_summary_has_the_declared_keys(tmp_path: Path) -> None:
    """A learn run writes every key its command declares always, and none undeclared (a new
    key goes into testbed.commands.learn.SUMMARY_KEYS)."""
    out = tmp_path / "learn"
    assert main(["learn", "lab_2drone", "--episodes", "2", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert declared_keys("learn").check(summary) == []


def test_a_real_trial_summary_has_the_declared_keys(tmp_path: Path) -> None:
    """Every key a (short, simulated, learning) trial writes is declared, and every key
    declared always is there (testbed.trial.session.SUMMARY_KEYS)."""
    out = tmp_path / "trial"
    scenario = tmp_path / "short.toml"
    scenario.write_text(
        'extends = "lab_2drone"\nname = "short"\n[trial]\ntrain_episodes = 20\nmax_steps = 2\n'
    )
    main(["trial", str(scenario), "--episodes", "1", "--learn", "--quiet", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert declared_keys("trial").check(summary) == []
    # Trained here and learning online: those conditional keys are there too.
    assert {"train_wall_s", "train_last50_mean_steps", "policy_after_trial"} <= set(summary)


def test_every_sweepable_command_declares_its_keys_once() -> None:
    for command in SWEEP_COMMANDS:
        keys = declared_keys(command)
        assert keys.always and not keys.always & keys.sometimes, command
        assert not (keys.always | keys.sometimes) & set(RUN_KEYS), command


def test_the_check_names_missing_and_undeclared_keys() -> None:
    keys = SummaryKeys.of(always=("a", "b"), sometimes=("c",))
    run = dict.fromkeys(RUN_KEYS)
    assert keys.check({**run, "a": 1, "b": 2, "c": 3}) == []
    assert keys.check({**run, "a": 1}) == ["missing declared keys: b"]
    assert keys.check({**run, "a": 1, "b": 2, "d": 4}) == [
        "undeclared keys (declare them in SUMMARY_KEYS): d"
    ]
    with pytest.raises(ValueError, match="both always and sometimes"):
        SummaryKeys.of(always=("a",), sometimes=("a",))


def test_figure_no_completed_run_has_is_found() -> None:
    summaries = [
        {"status": "completed", "a": 1, "b": {"c": 2}},
        {"status": "failed", "x": 3},
    ]
    assert _figures_nobody_has(("a", "b.c", "x", "b.d"), summaries) == ["x", "b.d"]
    assert _figures_nobody_has(("x",), [{"status": "failed"}]) == []
