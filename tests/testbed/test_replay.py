"""testbed replay: a recorded sim bag re-simulated, a ROS 1 lab bag with vrpn names, bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from test_replay_flight import fly_and_record

from mocap.bags.bagfile import open_bag
from scenarios import load_scenario
from testbed.commands import replay as replay_cmd
from testbed.runs import install_signal_handlers

COMMANDS = {"replay": replay_cmd}


def main(argv: list[str]) -> int:
    """``testbed <command> ...`` for this issue's commands, as testbed.cli.main runs them.

    Only the command under test is imported: other commands in progress cannot break it.
    """
    from scenarios import InputError
    from testbed.cli import EXIT_USAGE, _Parser

    mod = COMMANDS[argv[0]]
    parser = _Parser(prog=f"testbed {argv[0]}")
    mod.register(parser)
    args = parser.parse_args(argv[1:])
    args.command = argv[0]
    install_signal_handlers()
    try:
        return int(mod.run(args) or 0)
    except InputError as exc:
        sys.stderr.write(f"testbed {args.command}: error: {exc}\n")
        return EXIT_USAGE


SCENARIO = load_scenario("lab_2drone")


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory) -> Path:
    return fly_and_record(SCENARIO, tmp_path_factory.mktemp("sim"), 4.0)


def _summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def test_replay_resimulates_recorded_sim_bag(sim_bag, tmp_path, capsys):
    out = tmp_path / "replay"
    assert main(["replay", str(sim_bag), "--out", str(out), "--quiet"]) == 0
    s = _summary(out)
    assert s["status"] == "completed" and s["format"] == "mcap"
    assert s["scenario_source"] == "bag"
    assert s["messages"] == sum(t["count"] for t in s["topics"].values())
    for body in ("ardrone1", "ardrone2"):
        b = s["bodies"][body]
        # 4 s of the lab's mocap stream (100 Hz): about 400 frames.
        count = s["topics"][f"/vrpn_client_node/{body}/pose"]["count"]
        assert b["frames"] == count > 0.95 * 4.0 * SCENARIO.mocap.rate_hz
        assert b["lost_frames"] == 0
        assert 3.9 < b["duration_s"] < 4.0
        assert b["resim_reference"] == "ground_truth"
        # Same world, same commands at the same ticks: the trajectory is reproduced.
        assert max(b["resim_rmse_m"]) < 1e-4
    with open_bag(sim_bag) as bag:
        gt = [m.message.pose.pose.position for m in bag.messages(["/ardrone1/ground_truth"])]
    travel = np.ptp([[p.x, p.y, p.z] for p in gt], axis=0)
    assert travel.max() > 0.3  # the drones did move: the match is not trivial
    assert (out / "resim.png").stat().st_size > 0 and (out / "tracks.png").stat().st_size > 0
    assert "/vrpn_client_node/ardrone1/pose" in capsys.readouterr().out


def write_lab_bag(
    path: Path, bodies=("ardrone1", "ardrone2"), pose_topic="/vrpn_client_node/{}/pose"
):
    """A ROS 1 bag as a lab records it, written by rosbags with ROS 1 (Noetic) types.

    100 Hz vrpn poses (seq counting, frame world) with frames 50..54 of the first body lost,
    and ardrone_autonomy cmd_vel Twists at 50 Hz.
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    with Writer(path) as w:
        poses = {
            b: w.add_connection(pose_topic.format(b), "geometry_msgs/msg/PoseStamped", typestore=ts)
            for b in bodies
        }
        cmds = {
            b: w.add_connection(f"/{b}/cmd_vel", "geometry_msgs/msg/Twist", typestore=ts)
            for b in bodies
        }
        t0 = 1_700_000_000 * 10**9  # wall-clock stamps, as a lab's are
        for k in range(300):
            t = t0 + k * 10_000_000
            for i, b in enumerate(bodies):
                if k % 2 == 0:
                    V = T["geometry_msgs/msg/Vector3"]
                    tw = T["geometry_msgs/msg/Twist"](
                        linear=V(x=0.1, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)
                    )
                    w.write(cmds[b], t, ts.serialize_ros1(tw, "geometry_msgs/msg/Twist"))
                if i == 0 and 50 <= k < 55:
                    continue
                x = -0.5 + i + 0.2 * np.sin(0.02 * k)
                msg = T["geometry_msgs/msg/PoseStamped"](
                    header=T["std_msgs/msg/Header"](
                        seq=k,
                        stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
                        frame_id="world",
                    ),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=x, y=0.1 * i, z=0.9),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                w.write(
                    poses[b], t + 4_000_000, ts.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped")
                )
    return path


def test_replay_ros1_lab_bag_with_vrpn_names(tmp_path):
    bag = write_lab_bag(tmp_path / "lab.bag")
    out = tmp_path / "replay"
    assert main(["replay", str(bag), "--out", str(out), "--quiet"]) == 0
    s = _summary(out)
    assert s["format"] == "ros1" and s["scenario_source"] == "lab_2drone"
    assert s["messages"] == 295 + 300 + 2 * 150  # lost frames are absent
    one, two = s["bodies"]["ardrone1"], s["bodies"]["ardrone2"]
    assert (one["frames"], one["lost_frames"]) == (295, 5)
    assert (two["frames"], two["lost_frames"]) == (300, 0)
    assert one["mocap_rate_hz"] == pytest.approx(100.0)
    assert two["duration_s"] == pytest.approx(2.99)
    assert one["resim_reference"] == "mocap" and len(one["resim_rmse_m"]) == 3
    assert all(np.isfinite(v) for v in one["resim_rmse_m"])


def test_replay_with_topic_map(tmp_path):
    bag = write_lab_bag(tmp_path / "other.bag", bodies=("cf1",), pose_topic="/mocap/{}/pose")
    tmap = tmp_path / "map.toml"
    tmap.write_text('pose = "/mocap/{body}/pose"\n[bodies]\ncf1 = "ardrone1"\n')
    out = tmp_path / "replay"
    assert main(["replay", str(bag), "--topics", str(tmap), "--out", str(out), "--quiet"]) == 0
    s = _summary(out)
    assert list(s["bodies"]) == ["ardrone1"] and s["bodies"]["ardrone1"]["frames"] == 295
    assert s["bodies"]["ardrone1"]["topics"]["cmd_vel"] == "/cf1/cmd_vel"


# -- bad input: one line, exit 2, what could be read is in the summary --------------------------
def _fails(tmp_path, argv, capsys, *needles):
    # A fresh run folder each time: a failed run's folder is never reused.
    out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
    assert main([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err
    s = _summary(out)
    assert s["status"] == "failed"
    return s


def test_bad_input_missing_and_not_a_bag(tmp_path, capsys):
    _fails(tmp_path, ["replay", str(tmp_path / "nope.bag")], capsys, "no such file")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"\x00garbage" * 100)
    _fails(tmp_path, ["replay", str(junk)], capsys, "not a bag")
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    _fails(tmp_path, ["replay", str(txt)], capsys, "not a bag")


def test_bad_input_truncated(tmp_path, capsys):
    bag = write_lab_bag(tmp_path / "lab.bag")
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) * 2 // 3])
    _fails(tmp_path, ["replay", str(bag)], capsys, "truncated or damaged")


def test_bad_input_no_pose_topics_lists_what_it_has(tmp_path, capsys):
    bag = write_lab_bag(tmp_path / "lab.bag", pose_topic="/optitrack/{}/pose")
    s = _fails(
        tmp_path,
        ["replay", str(bag)],
        capsys,
        "no pose topics",
        "/optitrack/ardrone1/pose",
        "/ardrone2/cmd_vel",
    )
    assert s["topics"]["/optitrack/ardrone1/pose"]["count"] == 295  # what could be read


def test_bad_input_topic_map_names_absent_topics(tmp_path, capsys):
    bag = write_lab_bag(tmp_path / "lab.bag")
    tmap = tmp_path / "map.toml"
    tmap.write_text('cmd_vel = "/{body}/command"\n')
    s = _fails(
        tmp_path,
        ["replay", str(bag), "--topics", str(tmap)],
        capsys,
        "names no topic",
        "/ardrone1/cmd_vel",
    )
    assert s["messages"] == 895
    tmap.write_text('[bodies]\nghost = "ardrone1"\n')
    _fails(tmp_path, ["replay", str(bag), "--topics", str(tmap)], capsys, "bodies.ghost")
    tmap.write_text('posse = "/x/{body}"\n')
    _fails(tmp_path, ["replay", str(bag), "--topics", str(tmap)], capsys, "unknown key")


def test_bad_input_type_without_definition(tmp_path, capsys):
    import sqlite3

    from mocap.bags import messages as msgs
    from mocap.bags.bagfile import bag_writer
    from mocap.bags.rosmsg import POSE_MSGTYPE, frame_to_record
    from mocap.frames import Frame

    path = tmp_path / "nodefs"
    with bag_writer(path, "sqlite3", msgs.typestore()) as w:
        for k in range(10):
            f = Frame(
                "ardrone1",
                k * 0.01,
                k * 0.01 + 0.005,
                np.array([0.0, 0.0, 1.0]),
                np.array([0.0, 0.0, 0.0, 1.0]),
            )
            w.write(
                *frame_to_record(f)[:1], POSE_MSGTYPE, frame_to_record(f)[1], frame_to_record(f)[2]
            )
        d = msgs.Decision(
            1,
            0,
            0,
            ("ardrone1",),
            np.zeros((1, 3), int),
            np.zeros(1, int),
            np.zeros((1, 3), int),
            0.0,
            0,
            0,
        )
        w.write(msgs.DECISION_TOPIC, msgs.DECISION, 2, msgs.decision_msg(d))
    db = sqlite3.connect(path / "nodefs.db3")
    db.execute("DELETE FROM message_definitions WHERE topic_type LIKE 'covertestbed%'")
    db.commit()
    db.close()
    s = _fails(
        tmp_path,
        ["replay", str(path)],
        capsys,
        "no message definition",
        "covertestbed_msgs/msg/Decision",
    )
    assert s["topics"]["/testbed/decision"]["decodable"] is False
    assert s["topics"]["/vrpn_client_node/ardrone1/pose"]["count"] == 10


def test_replay_reading_matches_rosmsg_definition(sim_bag):
    """read_recorded's batched pose decoding gives the frames mocap.bags.rosmsg defines."""
    from mocap.bags.recorded import read_recorded
    from mocap.bags.rosmsg import is_pose_topic, record_to_frame
    from mocap.frames import FrameBatch

    with open_bag(sim_bag) as bag:
        rec = read_recorded(bag)
        topics = [t for t in bag.topics if is_pose_topic(t)]
        frames = [record_to_frame(m.topic, m.stamp_ns, m.message) for m in bag.messages(topics)]
    for body in rec.names:
        want = FrameBatch.from_frames(rec.names, [f for f in frames if f.body == body])
        got = rec.body(body).frames
        assert got.frames() == want.frames()
    gt = rec.body("ardrone1").ground_truth
    assert gt.values.shape[1] == 10 and len(gt) > 100


def test_replay_checks_recorded_decisions(tmp_path):
    """Decisions recorded with the game's own values check out; a wrong reward is caught."""
    from learner.game import CoverageGame
    from testbed.recorder import open_recorder

    game = CoverageGame(SCENARIO)
    rng = np.random.default_rng(4)
    state = game.random_state(rng)
    folder = tmp_path / "run"
    names = ("ardrone1", "ardrone2")
    from mocap.frames import FrameBatch

    with open_recorder(folder, SCENARIO) as rec:
        for step in range(12):
            t = 0.5 * step
            batch = FrameBatch(
                names,
                np.array([0, 1]),
                np.full(2, t),
                np.full(2, t + 0.01),
                np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]]),
                np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
            )
            rec.record_frames(batch)
            action = rng.integers(0, 6, size=2)
            nxt = game.step_cells(state, action)
            f, o = game.counts(nxt)
            reward = game.global_reward(nxt) + (5.0 if step == 7 else 0.0)  # step 7 is wrong
            rec.record_decision(
                t, step, state, action, nxt, reward, int(f.sum()), int(o.sum()), uavs=names
            )
            state = nxt
    out = tmp_path / "replay"
    assert main(["replay", str(folder / "trial"), "--out", str(out), "--quiet"]) == 0
    d = _summary(out)["decisions"]
    assert d["count"] == 12 and d["mismatches"] == 1 and d["mismatched_steps"] == [7]
