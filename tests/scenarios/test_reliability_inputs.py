"""Impossible scenarios refused at load, in one line naming the file and the key: non-finite
floats, a team whose thetas cannot fit in memory, pads too close, paths that are not a
scenario file (a folder, a device, a symlink loop, a huge file)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from scenarios import ScenarioError, load_scenario
from scenarios.loading import MAX_SCENARIO_BYTES, THETA_LIMIT_BYTES, theta_bytes


def _write(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(f'extends = "lab_2drone"\nname = "t"\n{body}\n')
    return path


def _refused(path: Path, key: str, needle: str) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert info.value.key == key, msg
    assert str(path) in msg and needle in msg, msg
    return msg


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("[grid]\ncell_size_m = inf", "grid.cell_size_m"),
        ("[grid]\norigin_m = [nan, -2.45]", "grid.origin_m[0]"),
        ("[faults]\ngust_force_n = [nan, 0, 0]", "faults.gust_force_n[0]"),
        ("[controller]\nkp_xy = inf", "controller.kp_xy"),
        ("[agents]\nheartbeat_s = -inf", "agents.heartbeat_s"),
    ],
)
def test_non_finite_floats_refused(tmp_path: Path, body: str, key: str) -> None:
    msg = _refused(_write(tmp_path, body), key, "finite")
    assert "(got inf)" in msg or "(got nan)" in msg or "(got -inf)" in msg


def test_team_too_large_for_memory_refused_naming_the_limit(tmp_path: Path) -> None:
    uavs = "".join(f'[[uavs]]\nname = "u{k}"\nrank = {k + 1}\n' for k in range(12))
    path = tmp_path / "twelve.toml"
    base = load_scenario("lab_2drone")
    mask = "".join(f'  "{row}",\n' for row in base.field.mask)
    path.write_text(f'name = "twelve"\n[field]\nmask = [\n{mask}]\n{uavs}')
    msg = _refused(path, "uavs", "12 UAVs")
    assert "6^12" in msg and "TiB" in msg and "at most 4 GiB" in msg


def test_theta_estimate_matches_the_learner() -> None:
    from learner.agents import Team
    from learner.game import CoverageGame

    for name in ("lab_2drone", "paper_sim_3uav"):
        s = load_scenario(name)
        team = Team(CoverageGame(s), s.learner.approx, s.seed)
        assert theta_bytes(s) == sum(a.theta.nbytes for a in team.agents)
        assert theta_bytes(s) < THETA_LIMIT_BYTES


def test_coincident_and_too_close_pads_refused(tmp_path: Path) -> None:
    same = '[[uavs]]\nname = "a"\nrank = 1\npad_m = [0.7, -2.85]\n'
    same += '[[uavs]]\nname = "b"\nrank = 2\npad_m = [0.7, -2.85]\n'
    msg = _refused(_write(tmp_path, same), "uavs[1].pad_m", "0.000 m from a's pad")
    assert "at least 0.815 m apart" in msg
    close = same.replace("pad_m = [0.7, -2.85]\n", "pad_m = [1.2, -2.85]\n", 1)
    _refused(_write(tmp_path, close, "close.toml"), "uavs[1].pad_m", "0.500 m")


def test_paths_that_are_not_scenario_files(tmp_path: Path) -> None:
    _refused(tmp_path, "", "is a folder")
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario("/dev/zero")
    loop = tmp_path / "loop.toml"
    os.symlink(loop, loop)
    _refused(loop, "", "cannot be read")
    huge = tmp_path / "huge.toml"
    with huge.open("wb") as fh:  # sparse: 2 GB on paper, nothing on disk
        fh.truncate(2 << 30)
    msg = _refused(huge, "", "bytes; expected a scenario file of at most")
    assert str(MAX_SCENARIO_BYTES) in msg
    _refused(tmp_path / "missing.toml", "", "no such scenario file")


def test_extends_a_folder_refused(tmp_path: Path) -> None:
    (tmp_path / "base.toml").mkdir()
    path = tmp_path / "s.toml"
    path.write_text('extends = "base.toml"\nname = "t"\n')
    with pytest.raises(ScenarioError, match="extends"):
        load_scenario(path)
