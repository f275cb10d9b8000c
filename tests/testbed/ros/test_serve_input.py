"""Bad input to ``testbed serve``: one line on stderr, exit 2, before anything runs."""

from __future__ import annotations

import pytest

from testbed.cli import main
from testbed.ros.master import free_port


def _one_line_error(capsys, argv, *needles):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.count("\n") == 0, err
    for n in needles:
        assert n in err, err
    return err


def test_no_master_is_one_line(tmp_path, capsys, monkeypatch, ros_master):
    uri = f"http://127.0.0.1:{free_port()}/"
    monkeypatch.setenv("ROS_MASTER_URI", uri)
    out = tmp_path / "run"
    _one_line_error(
        capsys, ["serve", "lab_2drone", "--out", str(out)], uri, "no ROS master", "--start-master"
    )
    assert not out.exists()


@pytest.mark.parametrize("factor", ["0", "-2", "nan", "fast"])
def test_non_positive_factor_is_refused(capsys, factor):
    with pytest.raises(SystemExit) as info:
        main(["serve", "lab_2drone", "--real-time-factor", factor])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "--real-time-factor" in err and err.count("\n") == 0


def test_factor_without_sim_time_is_refused(tmp_path, capsys, ros_env):
    out = tmp_path / "run"
    _one_line_error(
        capsys,
        ["serve", "lab_2drone", "--real-time-factor", "4", "--out", str(out)],
        "/use_sim_time",
        "--real-time-factor 4",
    )
    assert not out.exists()


def test_bad_topic_map_and_namespace_are_refused(tmp_path, capsys, ros_env):
    bad = tmp_path / "map.toml"
    bad.write_text('cmd_vell = "/{body}/cmd_vel"\n')
    _one_line_error(capsys, ["serve", "lab_2drone", "--topics", str(bad)], "cmd_vell", str(bad))
    _one_line_error(capsys, ["serve", "lab_2drone", "--root-namespace"], "--root-namespace")
    _one_line_error(
        capsys, ["serve", "lab_2drone", "--silence-mocap", "nobody@1"], "--silence-mocap"
    )
    _one_line_error(
        capsys,
        ["serve", "lab_2drone", "--ignore-takeoff", "ardrone3"],
        "--ignore-takeoff",
        "'ardrone3'",
        "ardrone1, ardrone2",
    )
