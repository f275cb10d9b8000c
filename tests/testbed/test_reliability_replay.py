"""replay's input checks: a topic map sending two bag bodies to one UAV is refused, NaN poses
are dropped and counted as invalid frames, capture stamps going back are counted (not taken
for lost frames), and a --scenario whose UAVs are not the bag's bodies is said."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mocap.bags import TopicMap, load_topic_map, open_bag, read_recorded
from mocap.bags.recorded import TopicMapError
from testbed.cli import main
from testbed.replay.pipeline import backwards_stamps, checked_frames, stream_gaps


def write_bag(
    path: Path,
    bodies: tuple[str, ...] = ("ardrone1", "ardrone2"),
    n: int = 200,
    nan_frames: range = range(0),
    back_at: int | None = None,
) -> Path:
    """A ROS 1 lab bag: 100 Hz vrpn poses per body (frame world), no commands. Frames in
    ``nan_frames`` of the first body carry NaN positions; from ``back_at`` on the capture
    stamps of every body are 1 s earlier (a clock that jumped back)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    pose_type = "geometry_msgs/msg/PoseStamped"
    with Writer(path) as w:
        conns = {
            b: w.add_connection(f"/vrpn_client_node/{b}/pose", pose_type, typestore=ts)
            for b in bodies
        }
        t0 = 1_700_000_000 * 10**9
        for k in range(n):
            stamp = t0 + k * 10_000_000 - (10**9 if back_at is not None and k >= back_at else 0)
            for i, b in enumerate(bodies):
                x = math.nan if i == 0 and k in nan_frames else -0.5 + i
                msg = T[pose_type](
                    header=T["std_msgs/msg/Header"](
                        seq=k,
                        stamp=T["builtin_interfaces/msg/Time"](
                            sec=stamp // 10**9, nanosec=stamp % 10**9
                        ),
                        frame_id="world",
                    ),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=x, y=0.1 * i, z=0.9),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                w.write(conns[b], t0 + k * 10_000_000, ts.serialize_ros1(msg, pose_type))
    return path


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_topic_map_sending_two_bodies_to_one_uav_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_bag(tmp_path / "two.bag", bodies=("cf1", "cf2"), n=20)
    tmap = tmp_path / "map.toml"
    tmap.write_text('[bodies]\ncf1 = "ardrone1"\ncf2 = "ardrone1"\n')
    with open_bag(bag) as reader, pytest.raises(TopicMapError, match="both map to UAV"):
        read_recorded(reader, load_topic_map(tmap))
    # A rename onto a body the bag already has is the same mistake.
    with open_bag(bag) as reader, pytest.raises(TopicMapError, match="'cf2'"):
        read_recorded(reader, TopicMap(bodies={"cf1": "cf2"}))
    argv = ["replay", str(bag), "--topics", str(tmap), "--out", str(tmp_path / "r"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "both map to UAV 'ardrone1'" in err


def test_nan_poses_counted_as_invalid_frames(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_bag(tmp_path / "nan.bag", nan_frames=range(20, 195))
    out = tmp_path / "r"
    assert main(["replay", str(bag), "--out", str(out), "--quiet"]) == 0
    one, two = _summary(out)["bodies"]["ardrone1"], _summary(out)["bodies"]["ardrone2"]
    assert (one["frames"], one["invalid_frames"], one["rejected_frames"]) == (25, 175, 0)
    assert (two["frames"], two["invalid_frames"]) == (200, 0)
    assert "175 invalid" in capsys.readouterr().out


def test_backwards_stamps_reported_not_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_bag(tmp_path / "back.bag", n=300, back_at=150)
    out = tmp_path / "r"
    assert main(["replay", str(bag), "--out", str(out), "--quiet"]) == 0
    for body in ("ardrone1", "ardrone2"):
        b = _summary(out)["bodies"][body]
        assert (b["backwards_stamps"], b["lost_frames"]) == (1, 0), b
    assert "1 stamps going back" in capsys.readouterr().out


def test_frame_checks_on_arrays() -> None:
    t = np.array([0.0, 0.01, 0.02, 0.05, 0.04, 0.06])
    assert backwards_stamps(t) == 1
    rate, lost = stream_gaps(t)
    assert rate == pytest.approx(100.0) and lost == 2  # 0.02 -> 0.05 misses two frames
    assert stream_gaps(np.array([0.0, 0.01, 0.02, -0.98, -0.97, 0.03])) == (pytest.approx(100), 0)


def test_scenario_not_flying_the_bags_bodies_is_said(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bag = write_bag(tmp_path / "lab.bag", n=50)
    out = tmp_path / "r"
    argv = ["replay", str(bag), "--scenario", "paper_sim_3uav", "--out", str(out), "--quiet"]
    with caplog.at_level("WARNING"):
        assert main(argv) == 0
    assert "paper_sim_3uav flies 3 UAVs" in caplog.text and "2 bodies" in caplog.text
    assert "3 UAVs" in _summary(out)["scenario_mismatch"]
    with open_bag(bag) as reader:
        rec, checks = checked_frames(read_recorded(reader))
    assert {c.invalid for c in checks.values()} == {0}
    assert [len(b.frames) for b in rec.bodies] == [50, 50]
