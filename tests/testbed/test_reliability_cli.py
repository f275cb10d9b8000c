"""Impossible inputs at the command line: one line on stderr, exit 2, before any run folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from scenarios import load_scenario
from testbed.cli import main


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], out: Path, needle: str) -> None:
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and needle in err, err
    assert not out.exists()


def test_bench_negative_duration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "bags", "--bags-seconds", "-5"]
    _refused(capsys, argv, tmp_path / "b", "--bags-seconds: -5.0; expected a duration above 0")
    _refused(capsys, ["bench", "bags", "--bags-seconds", "nan"], tmp_path / "b", "above 0")


def test_trial_refuses_an_uncoverable_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    g = load_scenario("lab_2drone").grid
    mask = "".join(f'  "{"#" * g.nx}",\n' for _ in range(g.ny))
    path = tmp_path / "full.toml"
    path.write_text(f'extends = "lab_2drone"\nname = "full"\n[field]\nmask = [\n{mask}]\n')
    _refused(capsys, ["trial", str(path)], tmp_path / "t", "field.mask")
    _refused(capsys, ["learn", str(path)], tmp_path / "l", "field.mask")


def test_commands_refuse_impossible_scenarios(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pads = tmp_path / "pads.toml"
    pads.write_text(
        'extends = "lab_2drone"\nname = "pads"\n'
        '[[uavs]]\nname = "a"\nrank = 1\npad_m = [0.7, -2.85]\n'
        '[[uavs]]\nname = "b"\nrank = 2\npad_m = [0.7, -2.85]\n'
    )
    _refused(capsys, ["trial", str(pads)], tmp_path / "t", "uavs[1].pad_m")
    gust = tmp_path / "gust.toml"
    gust.write_text('extends = "lab_2drone"\nname = "g"\n[faults]\ngust_force_n = [nan, 0, 0]\n')
    _refused(capsys, ["trial", str(gust)], tmp_path / "t", "faults.gust_force_n[0]")
    _refused(capsys, ["learn", str(tmp_path)], tmp_path / "l", "is a folder")
