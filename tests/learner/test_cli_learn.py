"""``testbed learn`` and ``testbed paper`` on the command line: files, exit codes."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
import tomli_w

from scenarios import load_scenario, resolve_source
from testbed.cli import main


def _scenario_file(tmp_path: Path, edit) -> Path:
    data = tomllib.loads(resolve_source("lab_2drone").read_text())
    edit(data)
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _quick(d: dict) -> None:
    d["learner"].update(eval_starts=10, eval_max_steps=20)


def test_learn_writes_its_files(tmp_path: Path) -> None:
    src = _scenario_file(tmp_path, _quick)
    out = tmp_path / "run"
    assert (
        main(["learn", str(src), "--episodes", "5", "--seed", "3", "--out", str(out), "--quiet"])
        == 0
    )
    for name in ("summary.json", "steps_per_episode.csv", "steps_per_episode.png",
                 "policy.npz", "scenario.toml"):  # fmt: skip
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed" and s["episodes"] == 5 and s["seed"] == 3
    assert load_scenario(out / "scenario.toml").seed == 3
    assert main(["learn", str(src), "--episodes", "3", "--out", str(tmp_path / "r2"),
                 "--resume", str(out / "policy.npz"), "--quiet"]) == 0  # fmt: skip


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d["learner"].update(alpah=0.1), ["learner.alpah", "unknown key"]),
        (lambda d: d["learner"].update(alpha="fast"), ["learner.alpha"]),
        (lambda d: d["learner"].update(gamma=1.5), ["learner.gamma"]),
        (lambda d: d["field"].update(mask=["......."] * 7), ["field.mask", "empty"]),
        (
            lambda d: d["field"].update(
                mask=["#######", "#.....#", ".......", ".......", ".......", "#.....#", "#######"]
            ),
            ["field.mask", "no configuration"],
        ),
    ],
)
def test_learn_refuses_bad_scenarios(tmp_path: Path, capsys, edit, words) -> None:
    src = _scenario_file(tmp_path, edit)
    assert main(["learn", str(src), "--episodes", "1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(src) in err or "s.toml" in err
    for w in words:
        assert w in err


def test_learn_refuses_missing_resume(tmp_path: Path, capsys) -> None:
    assert (
        main(
            [
                "learn",
                "lab_2drone",
                "--resume",
                str(tmp_path / "x.npz"),
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "no such policy file" in capsys.readouterr().err
