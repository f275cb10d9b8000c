"""Run folders (testbed.runs): every output path checked before any work, one line and exit 2
for a folder that cannot be the run's, a finished run's folder never changed by another run,
an OS lock against two runs on one folder, a ``running`` summary from the start."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from scenarios import InputError
from testbed.cli import main
from testbed.runs import LOCK, atomic_path, check_output_file, open_run

LEARN = ["learn", "lab_2drone", "--episodes", "3", "--quiet"]


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str], needle: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert needle in err, err
    return err


@contextlib.contextmanager
def read_only_folder(tmp_path: Path) -> Iterator[Path]:
    """A folder nobody may write into: chmod 555, or a read-only tmpfs for root (who ignores
    modes); skipped where neither can be made."""
    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)
        return
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(folder)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs: {done.stderr.decode().strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


# ---------------------------------------------------------------------- 1: bad --out paths
def test_out_a_file_under_a_file_or_read_only_refused_before_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "f"
    f.write_text("hi\n")
    _one_line_exit_2(capsys, [*LEARN, "--out", str(f)], "is a file")
    _one_line_exit_2(capsys, [*LEARN, "--out", str(f / "sub")], "cannot be created")
    assert f.read_text() == "hi\n"
    with read_only_folder(tmp_path) as ro:
        _one_line_exit_2(capsys, [*LEARN, "--out", str(ro / "run")], "cannot be created")
        _one_line_exit_2(capsys, [*LEARN, "--out", str(ro)], "cannot be created")


@pytest.mark.parametrize("command", ["trial", "fit", "replay", "sweep"])
def test_out_a_file_refused_by_every_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    f = tmp_path / "f"
    f.write_text("hi\n")
    spec = tmp_path / "spec.toml"
    spec.write_text('command = "learn"\nscenario = "lab_2drone"\nfigures = ["wall_s"]\n')
    first = {"trial": "lab_2drone", "sweep": str(spec)}.get(command, str(tmp_path / "no.bag"))
    _one_line_exit_2(capsys, [command, first, "--out", str(f)], "is a file")


def test_bench_json_and_tune_apply_checked_before_the_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "f"
    f.write_text("hi\n")
    out = tmp_path / "bench"
    argv = ["bench", "bags", "--quick", "--json", str(f / "x.json"), "--out", str(out)]
    _one_line_exit_2(capsys, argv, "--json")
    assert not out.exists()  # refused before the run folder, let alone the benchmark
    _one_line_exit_2(capsys, ["bench", "bags", "--json", str(tmp_path)], "is a folder")
    tune = tmp_path / "tune"
    argv = ["tune", "lab_2drone", "--grid", "0", "--apply", str(f / "t.toml"), "--out", str(tune)]
    _one_line_exit_2(capsys, argv, "--apply")
    assert not tune.exists()


def test_check_output_file_leaves_nothing_behind(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b.toml"
    check_output_file(target, "--apply")
    assert list((tmp_path / "a").iterdir()) == []
    with pytest.raises(InputError, match="--apply"):
        check_output_file(tmp_path, "--apply")


# ------------------------------------------------------- 2: a finished run is never changed
def test_second_run_into_a_finished_folder_changes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    assert main([*LEARN, "--out", str(out)]) == 0
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _one_line_exit_2(capsys, [*LEARN, "--seed", "3", "--out", str(out)], "holds a learn run")
    _one_line_exit_2(capsys, ["replay", str(out / "policy.npz"), "--out", str(out)], "holds")
    _one_line_exit_2(capsys, ["trial", "lab_2drone", "--episodes", "1", "--out", str(out)], "holds")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_summary_running_from_the_start_and_no_temporary_files(tmp_path: Path) -> None:
    out = tmp_path / "r"
    with open_run(out, "probe") as run:
        on_disk = json.loads((out / "summary.json").read_text())
        assert on_disk["status"] == "running" and on_disk["command"] == "probe"
        run.write_text("notes.txt", "x")
    names = sorted(p.name for p in out.iterdir())
    assert names == [LOCK, "notes.txt", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"


def test_resume_only_for_the_same_command(tmp_path: Path) -> None:
    with open_run(tmp_path / "s", "sweep"):
        pass
    with open_run(tmp_path / "s", "sweep", resume=True) as run:
        run.summary["again"] = True
    with pytest.raises(InputError, match="holds a sweep run"), open_run(tmp_path / "s", "learn"):
        pass


def test_atomic_path_keeps_the_old_file_when_the_write_fails(tmp_path: Path) -> None:
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk went away")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]


# ---------------------------------------------------------- 3: two runs on one folder at once
def test_second_run_on_a_locked_folder_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    out.mkdir()
    # The lock a first run holds: another open file description of the same lock file.
    with open(out / LOCK, "ab") as held:
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        _one_line_exit_2(capsys, [*LEARN, "--out", str(out)], "in use by another run")
    assert sorted(p.name for p in out.iterdir()) == [LOCK]
    # Released: the folder is free again.
    with open_run(out, "probe"):
        pass


def test_two_runs_started_at_once_leave_one_run(tmp_path: Path) -> None:
    out = tmp_path / "o"
    testbed = str(Path(os.sys.executable).with_name("testbed"))
    procs = [
        subprocess.Popen(
            [testbed, *LEARN, "--seed", str(k), "--out", str(out)],
            stderr=subprocess.PIPE,
            text=True,
        )
        for k in (1, 2)
    ]
    codes = sorted(p.wait(timeout=300) for p in procs)
    errs = [p.stderr.read() for p in procs if p.stderr is not None]
    assert codes == [0, 2], errs
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    argv = " ".join(summary["argv"])
    assert "--seed 1" in argv or "--seed 2" in argv
