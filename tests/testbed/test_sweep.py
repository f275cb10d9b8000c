"""``testbed sweep`` on the local backend: real ``testbed learn`` processes, one run folder each.

A small learn sweep (2 learning rates x 2 seeds, 3 episodes each) gives a table, plots and run
folders; re-running skips every completed run; a sweep interrupted by SIGTERM keeps what it
finished and its resumption gives the same table; bad specs are refused in one line.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from scenarios import InputError
from testbed.cli import build_parser
from testbed.sweep.spec import load_spec, plan

SPEC = """\
command = "learn"
scenario = "lab_2drone"
args = ["--episodes", "3", "--quiet"]
seeds = [1, 2]
figures = ["greedy_success_rate", "greedy_mean_steps", "total_steps", "steps_per_episode"]
plots = ["greedy_mean_steps", "total_steps"]

[set]
"learner.eval_starts" = 10
"learner.eval_max_steps" = 20

[grid]
learner.alpha = [0.1, 0.3]
"""


def write_spec(folder: Path, text: str = SPEC, name: str = "sweep.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


def sweep_cli(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "testbed", "sweep", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def run_in_process(*args: str | Path) -> int:
    ns = build_parser().parse_args(["sweep", *map(str, args)])
    return int(ns._run(ns))


@pytest.fixture(scope="module")
def first_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    spec = write_spec(root)
    out = root / "out"
    proc = sweep_cli(spec, "--out", out, "--workers", "2", "--quiet")
    assert proc.returncode == 0, proc.stderr
    return out


def read_table(out: Path) -> list[list[str]]:
    with (out / "table.csv").open(newline="") as fh:
        return list(csv.reader(fh))


def test_local_sweep_writes_table_plots_and_run_folders(first_sweep: Path) -> None:
    rows = read_table(first_sweep)
    header, body = rows[0], rows[1:]
    assert header[:6] == ["run", "point", "seed", "learner.alpha", "status", "greedy_success_rate"]
    assert [(r[1], r[2], r[3]) for r in body] == [
        ("0", "1", "0.1"),
        ("0", "2", "0.1"),
        ("1", "1", "0.3"),
        ("1", "2", "0.3"),
    ]
    assert all(r[4] == "completed" for r in body)
    summary = json.loads((first_sweep / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["runs"] == 4 and summary["runs_completed"] == 4
    for name in summary["plots"]:
        assert (first_sweep / name).stat().st_size > 1000
    assert set(summary["plots"]) == {
        "plot_greedy_mean_steps_vs_learner_alpha.png",
        "plot_total_steps_vs_learner_alpha.png",
    }
    for r in body:
        run_dir = first_sweep / "runs" / r[0]
        scenario = tomllib.loads((run_dir / "scenario.toml").read_text())
        assert scenario["learner"]["alpha"] == float(r[3])
        assert scenario["seed"] == int(r[2])
        assert scenario["learner"]["eval_starts"] == 10
        run_summary = json.loads((run_dir / "summary.json").read_text())
        assert run_summary["command"] == "learn" and run_summary["episodes"] == 3
        assert float(r[6]) == run_summary["greedy_mean_steps"]
        assert json.loads(r[8]) == run_summary["steps_per_episode"]
    # Different seeds learn differently: the table is not a constant.
    assert len({r[8] for r in body}) > 1


def test_rerun_skips_completed_runs(first_sweep: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in (first_sweep / "runs").glob("*/summary.json")}
    table = (first_sweep / "table.csv").read_text()
    assert run_in_process(write_spec(first_sweep.parent), "--out", first_sweep, "--quiet") == 0
    summary = json.loads((first_sweep / "summary.json").read_text())
    assert summary["runs_skipped"] == 4
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert (first_sweep / "table.csv").read_text() == table


def test_interrupted_sweep_resumes_to_the_same_table(first_sweep: Path, tmp_path: Path) -> None:
    # The first point of the module's sweep with more seeds: its first rows are the same runs,
    # and with five runs on one worker the signal after the first always cuts the sweep short.
    seeds = "seeds = [1, 2, 3, 4, 5]"
    spec = write_spec(
        tmp_path, SPEC.replace("[0.1, 0.3]", "[0.1]").replace("seeds = [1, 2]", seeds)
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "testbed", "sweep", str(spec), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--workers", "1", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline:
            done = [
                p
                for p in out.glob("runs/*/summary.json")
                if json.loads(p.read_text()).get("status") == "completed"
            ]
            if done:
                break
            time.sleep(0.1)
        assert done, "no run completed before the deadline"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    completed = summary["runs_completed"]
    assert 1 <= completed < 5
    # The run cut short ended as interrupted (or never started): nothing half-written counts.
    statuses = [r[4] for r in read_table(out)[1:]]
    assert statuses.count("completed") == completed
    resumed = sweep_cli(spec, "--out", out, "--workers", "2", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_skipped"] == completed
    table = read_table(out)
    assert len(table) == 1 + 5 and {r[4] for r in table[1:]} == {"completed"}
    assert table[:3] == read_table(first_sweep)[:3]


BAD_SPECS = {
    "unknown key": ('commnd = "learn"\n', "commnd: unknown key"),
    "no command": ('scenario = "lab_2drone"\nfigures = ["x"]\n', "command: expected one of"),
    "bad command": ('command = "fly"\nscenario = "lab_2drone"\n', "command: expected one of"),
    "no scenario": ('command = "learn"\nfigures = ["x"]\n', "scenario: required"),
    "unknown scenario": (
        'command = "learn"\nscenario = "nowhere_9"\nfigures = ["x"]\n',
        "not a file and not a shipped scenario",
    ),
    "grid and points": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\n'
        '[grid]\n"learner.alpha" = [0.1]\n[[points]]\n"learner.alpha" = 0.2\n',
        "grid: give either [grid] or [[points]], not both",
    ),
    "grid value not a list": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\n[grid]\n"learner.alpha" = 0.1\n',
        "grid.learner.alpha: expected a non-empty list",
    ),
    "unknown scenario key": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\n[grid]\n"learner.alpah" = [0.1]\n',
        "learner.alpah: unknown key",
    ),
    "value out of range": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\n[grid]\n"learner.alpha" = [0.1, 2.0]\n',
        "grid point 1: learner.alpha",
    ),
    "points with different keys": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\n'
        '[[points]]\n"learner.alpha" = 0.1\n[[points]]\n"learner.gamma" = 0.5\n',
        "points[1]: expected the same keys",
    ),
    "reserved argument": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\nargs = ["--out", "x"]\n',
        "args: '--out' is set by the sweep itself",
    ),
    "no figures": (
        'command = "learn"\nscenario = "lab_2drone"\n',
        "figures: expected at least one",
    ),
    "bad seeds": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\nseeds = [1, "2"]\n',
        "seeds: expected a non-empty list of integers",
    ),
    "repeated seed": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\nseeds = [1, 1]\n',
        "seeds: expected each seed once",
    ),
    "plot not a figure": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["x"]\nplots = ["y"]\n',
        "plots: 'y' is not in figures",
    ),
    "figure is a column": (
        'command = "learn"\nscenario = "lab_2drone"\nfigures = ["status"]\n',
        "figures: 'status' is already a column",
    ),
    "not TOML": ('command = "learn\n', "not valid TOML"),
}


@pytest.mark.parametrize("case", list(BAD_SPECS))
def test_bad_specs_are_refused_in_one_line(case: str, tmp_path: Path) -> None:
    text, expected = BAD_SPECS[case]
    spec = write_spec(tmp_path, text)
    with pytest.raises(InputError) as err:
        load_spec(spec)
    message = str(err.value)
    assert expected in message
    assert "\n" not in message
    assert str(spec) in message or "nowhere_9" in message


def test_bad_spec_on_the_command_line_exits_2_without_traceback(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, BAD_SPECS["value out of range"][0])
    proc = sweep_cli(spec, "--out", tmp_path / "out")
    assert proc.returncode == 2
    # pybullet's own import banner is not ours to silence.
    lines = [ln for ln in proc.stderr.strip().splitlines() if not ln.startswith("pybullet build")]
    assert len(lines) == 1 and "learner.alpha" in lines[0] and str(spec) in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="missing.toml: no such sweep spec file"):
        run_in_process(tmp_path / "missing.toml")


def test_flags_are_checked(tmp_path: Path) -> None:
    spec = write_spec(tmp_path)
    with pytest.raises(InputError, match="--workers: expected at least 1"):
        run_in_process(spec, "--workers", "0", "--out", tmp_path / "w")
    with pytest.raises(InputError, match="--address: only with --backend ray"):
        run_in_process(spec, "--address", "127.0.0.1:1", "--out", tmp_path / "a")


def test_plan_names_runs_by_what_they_compute(tmp_path: Path) -> None:
    spec = load_spec(write_spec(tmp_path))
    a = plan(spec, tmp_path / "one")
    b = plan(spec, tmp_path / "two")
    assert [t.run_id for t in a] == [t.run_id for t in b]
    assert len({t.run_id for t in a}) == 4
    changed = load_spec(write_spec(tmp_path, SPEC.replace('"3"', '"4"'), "other.toml"))
    assert not {t.run_id for t in plan(changed, tmp_path)} & {t.run_id for t in a}
    assert os.path.isabs(a[0].run_dir)
