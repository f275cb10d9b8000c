"""Bag round trips in the three formats, exact field values; reading raw and decoded; bad input."""

from __future__ import annotations

import signal
import subprocess
import sys

import numpy as np
import pytest

from mocap.bags import messages as msgs
from mocap.bags.bagfile import (
    BAG_FORMATS,
    BagError,
    BagNotFoundError,
    CorruptBagError,
    NotABagError,
    UndefinedTypeError,
    bag_path,
    bag_writer,
    open_bag,
)
from mocap.bags.rosmsg import POSE_MSGTYPE, frame_to_record, record_to_frame
from mocap.frames import Frame, quantize_time


def _frames(n: int) -> list[Frame]:
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        tc = float(quantize_time(0.01 * k + 1e-9 * k))
        q = rng.normal(size=4)
        out.append(
            Frame(
                "ardrone1" if k % 2 else "ardrone2",
                tc,
                float(quantize_time(tc + 0.0103)),
                rng.normal(size=3),
                q / np.linalg.norm(q),
            )
        )
    return out


def _write_everything(path, fmt, frames):
    rng = np.random.default_rng(5)
    cmds = rng.uniform(-1, 1, size=(5, 4))
    odo = (
        rng.normal(size=3),
        np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)]),
        rng.normal(size=3),
        rng.normal(size=3),
    )
    cov = rng.normal(size=(6, 6))
    dec = msgs.Decision(
        stamp_ns=2_500_000_001,
        episode=3,
        step=17,
        uavs=("ardrone1", "ardrone2"),
        joint_state=np.array([[1, 2, 0], [4, 5, 3]]),
        joint_action=np.array([5, 0]),
        next_state=np.array([[1, 2, 1], [4, 5, 3]]),
        reward=12.25,
        coverage=11,
        overlap=-0 + 2,
    )
    with bag_writer(path, fmt, msgs.typestore()) as bag:
        bag.write(msgs.SCENARIO_TOPIC, msgs.STRING, 0, msgs.string_msg("name = 'x'\n"))
        for f in frames:
            topic, stamp, m = frame_to_record(f)
            bag.write(topic, POSE_MSGTYPE, stamp, m)
        for k, c in enumerate(cmds):
            bag.write(msgs.cmd_topic("ardrone1"), msgs.TWIST, 1000 + k, msgs.twist_from_command(c))
        bag.write(
            msgs.ground_truth_topic("ardrone1"),
            msgs.ODOMETRY,
            7,
            msgs.odometry_msg("ardrone1", 7, *odo, pose_covariance=cov, twist_covariance=cov.T),
        )
        bag.write(msgs.DECISION_TOPIC, msgs.DECISION, dec.stamp_ns, msgs.decision_msg(dec))
    return cmds, odo, cov, dec


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_round_trip_exact(tmp_path, fmt):
    frames = _frames(40)
    path = bag_path(tmp_path, fmt)
    cmds, odo, cov, dec = _write_everything(path, fmt, frames)
    with open_bag(path) as bag:
        assert bag.format == fmt
        assert bag.topics["/vrpn_client_node/ardrone1/pose"].count == 20
        assert bag.topics[msgs.cmd_topic("ardrone1")].count == 5
        assert bag.message_count == 1 + 40 + 5 + 1 + 1
        assert all(t.decodable for t in bag.topics.values())
        got = [
            record_to_frame(m.topic, m.stamp_ns, m.message)
            for m in bag.messages(
                [msgs.rosmsg.pose_topic("ardrone1"), msgs.rosmsg.pose_topic("ardrone2")]
            )
        ]
        assert sorted(got, key=lambda f: f.capture_time_s) == frames
        back = np.array(
            [msgs.command_from_twist(m.message) for m in bag.messages([msgs.cmd_topic("ardrone1")])]
        )
        assert np.array_equal(back, cmds)
        (gt,) = list(bag.messages([msgs.ground_truth_topic("ardrone1")]))
        o = msgs.odom_from_msg(gt.message)
        assert gt.stamp_ns == 7 and o.stamp_ns == 7
        assert np.array_equal(o.position_m, odo[0])
        assert np.array_equal(o.quaternion_xyzw, odo[1])
        assert np.allclose(o.velocity_world_m_s, odo[2], rtol=0, atol=1e-15)
        assert np.array_equal(o.angular_velocity_body_rad_s, odo[3])
        assert np.array_equal(o.pose_covariance, cov) and np.array_equal(o.twist_covariance, cov.T)
        (d,) = list(bag.messages([msgs.DECISION_TOPIC]))
        got_dec = msgs.decision_from_msg(d.message)
        assert got_dec.uavs == dec.uavs and got_dec.stamp_ns == dec.stamp_ns
        assert np.array_equal(got_dec.joint_state, dec.joint_state)
        assert np.array_equal(got_dec.joint_action, dec.joint_action)
        assert np.array_equal(got_dec.next_state, dec.next_state)
        assert (
            got_dec.reward,
            got_dec.coverage,
            got_dec.overlap,
            got_dec.step,
            got_dec.episode,
        ) == (12.25, 11, 2, 17, 3)
        (s,) = list(bag.messages([msgs.SCENARIO_TOPIC]))
        assert s.message.data == "name = 'x'\n"
        raw = list(bag.messages(deserialize=False))
        assert len(raw) == bag.message_count and all(
            isinstance(m.message, bytes | memoryview) for m in raw
        )
        stamps = [m.stamp_ns for m in raw]
        assert stamps == sorted(stamps)


def test_ros1_bag_carries_ros1_definitions(tmp_path):
    """A ROS 1 bag has Header with seq and the md5 sums a ROS 1 tool expects."""
    from rosbags.typesys import Stores, get_typestore

    noetic = get_typestore(Stores.ROS1_NOETIC)
    path = bag_path(tmp_path, "ros1")
    _write_everything(path, "ros1", _frames(4))
    with open_bag(path) as bag:
        conns = {c.topic: c for c in bag._reader.connections}
        pose = conns["/vrpn_client_node/ardrone1/pose"]
        assert pose.digest == noetic.generate_msgdef(POSE_MSGTYPE)[1]
        assert (
            conns[msgs.ground_truth_topic("ardrone1")].digest
            == noetic.generate_msgdef(msgs.ODOMETRY)[1]
        )
        m = next(iter(bag.messages(["/vrpn_client_node/ardrone1/pose"])))
        assert m.message.header.seq == 0 and m.message.header.frame_id == "world"


# -- bad input ---------------------------------------------------------------------------------
def _small_bag(tmp_path, fmt, n=30000):
    path = bag_path(tmp_path, fmt, stem=f"small_{fmt}")
    with bag_writer(path, fmt, msgs.typestore()) as bag:
        for k in range(n):
            bag.write(
                msgs.cmd_topic("d"),
                msgs.TWIST,
                k * 1000,
                msgs.twist_from_command(np.full(4, k / n)),
            )
    return path


def test_missing_and_not_a_bag(tmp_path):
    with pytest.raises(BagNotFoundError, match="no such file"):
        open_bag(tmp_path / "nope.bag").__enter__()
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "junk.bag").write_bytes(b"not a bag at all" * 50)
    (tmp_path / "empty").mkdir()
    for p in ("notes.txt", "junk.bag", "empty"):
        with pytest.raises(NotABagError, match="not a bag"), open_bag(tmp_path / p):
            pass


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_truncated_bag(tmp_path, fmt):
    path = _small_bag(tmp_path, fmt)
    data = path / f"{path.name}.mcap" if fmt == "mcap" else path
    size = data.stat().st_size
    with data.open("r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(CorruptBagError, match="truncated or damaged") as err, open_bag(path):
        pass
    # What could be read: the complete chunks before the cut (1 MiB each), and no more.
    n = err.value.read.get(msgs.cmd_topic("d"), 0)
    assert 5000 < n <= 15000
    assert f"complete chunks hold {n} messages on 1 topics" in str(err.value)


def test_damage_inside_reports_what_was_read(tmp_path):
    path = _small_bag(tmp_path, "ros1", n=60000)  # several 1 MiB chunks
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 64] = b"\xff" * 64
    path.write_bytes(bytes(raw))
    n = 0
    with pytest.raises(CorruptBagError) as err, open_bag(path) as bag:
        for _ in bag.messages():
            n += 1
    assert n > 0 and sum(err.value.read.values()) == n
    assert "damaged after" in str(err.value)


def test_type_without_definition(tmp_path):
    import sqlite3

    path = bag_path(tmp_path, "sqlite3")
    d = msgs.Decision(
        1, 0, 0, ("a",), np.zeros((1, 3), int), np.zeros(1, int), np.zeros((1, 3), int), 0.0, 0, 0
    )
    with bag_writer(path, "sqlite3", msgs.typestore()) as bag:
        bag.write(msgs.cmd_topic("a"), msgs.TWIST, 1, msgs.twist_from_command(np.zeros(4)))
        bag.write(msgs.DECISION_TOPIC, msgs.DECISION, 2, msgs.decision_msg(d))
    db = sqlite3.connect(path / f"{path.name}.db3")
    db.execute("DELETE FROM message_definitions")  # as rosbag2 before format 4 wrote them
    db.commit()
    db.close()
    with open_bag(path) as bag:
        assert not bag.topics[msgs.DECISION_TOPIC].decodable
        assert bag.topics[msgs.cmd_topic("a")].decodable  # a standard type: known anyway
        assert len(list(bag.messages([msgs.cmd_topic("a")]))) == 1
        assert len(list(bag.messages(deserialize=False))) == 2
        with pytest.raises(UndefinedTypeError, match="no message definition for /testbed/decision"):
            list(bag.messages())
    with pytest.raises(BagError, match="no topic /nope"), open_bag(path) as bag:
        list(bag.messages(["/nope"]))


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_memory_stays_flat(tmp_path, fmt):
    """40 MB streamed out (2000 messages of 20 kB): Python's peak allocation stays a few MB."""
    import tracemalloc

    msg = msgs.string_msg("x" * 20_000)
    n = 2000
    path = bag_path(tmp_path, fmt)
    with bag_writer(path, fmt, msgs.typestore()) as bag:
        tracemalloc.start()
        for k in range(n):
            bag.write("/b/text", msgs.STRING, k * 1000, msg)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < 6_000_000, f"peak {peak / 1e6:.1f} MB for 40 MB written"
    with open_bag(path) as bag:
        assert bag.topics["/b/text"].count == n


INTERRUPTED_SCRIPT = """
import sys, time
import signal
import subprocess
import sys

import numpy as np
from pathlib import Path
from scenarios import load_scenario, with_overrides
from testbed.recorder import open_recorder
from testbed.runs import install_signal_handlers

install_signal_handlers()
scenario = load_scenario("lab_2drone")
if len(sys.argv) > 3:  # recording.writer: the default writer process, or inline
    scenario = with_overrides(scenario, {"recording.writer": sys.argv[3]})
with open_recorder(Path(sys.argv[1]), scenario, fmt=sys.argv[2]) as rec:
    k = 0
    while True:
        rec.record_commands(k / 48, ("ardrone1", "ardrone2"), np.full((2, 4), 0.1))
        k += 1
        if k == 2000:
            print("recording", flush=True)
        if k > 2000:
            time.sleep(0.0005)
"""


@pytest.mark.parametrize(
    ("fmt", "sig"),
    [
        ("mcap", signal.SIGTERM),
        ("sqlite3", signal.SIGINT),
        ("ros1", signal.SIGTERM),
        ("mcap", signal.SIGINT),
    ],
)
def test_interrupted_recording_is_readable(tmp_path, fmt, sig):
    """The default writer process (the inline writer: the killed test below)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", INTERRUPTED_SCRIPT, str(tmp_path), fmt],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "recording"
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode != 0  # it was interrupted, not finished
    with open_bag(bag_path(tmp_path, fmt)) as bag:
        n = bag.topics[msgs.cmd_topic("ardrone1")].count
        assert n >= 2000
        assert len(list(bag.messages())) == bag.message_count == 2 * n + 1
        (s,) = list(bag.messages([msgs.SCENARIO_TOPIC]))
        assert 'name = "lab_2drone"' in s.message.data


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_fast_encoders_match_rosbags_bytes(encoding):
    """The recorder's struct encoders write exactly the bytes rosbags writes for the objects."""
    from rosbags.typesys import Stores

    from mocap.bags import rosmsg
    from mocap.frames import FrameBatch

    frames = _frames(6)
    batch = FrameBatch.from_frames(("ardrone1", "ardrone2"), frames)
    store = Stores.ROS2_HUMBLE if encoding == "cdr" else Stores.ROS1_NOETIC
    fast = msgs.pose_records_bytes(encoding, batch)
    slow = rosmsg.batch_to_records(batch)
    for (t1, s1, b1), (t2, s2, m2) in zip(fast, slow, strict=True):
        assert (t1, s1) == (t2, s2)
        obj = rosmsg.frame_to_message(rosmsg.record_to_frame(t2, s2, m2), store)
        assert b1 == rosmsg.serialize(obj, store)

    ts = msgs.typestore()

    def reference(obj, msgtype, header_first):
        if encoding == "cdr":
            return bytes(ts.serialize_cdr(obj, msgtype))
        raw = bytes(ts.serialize_ros1(obj, msgtype))
        return b"\0\0\0\0" + raw if header_first else raw

    cmd = np.array([0.25, -0.5, 0.125, 1.0])
    assert msgs.twist_bytes(encoding, cmd) == reference(
        msgs.twist_from_command(cmd), msgs.TWIST, False
    )
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    vals = msgs.odometry_values(
        rng.normal(size=(3, 3)),
        q,
        rng.normal(size=(3, 3)),
        rng.normal(size=(3, 3)),
        rng.normal(size=(3, 6, 6)),
        rng.normal(size=(3, 6, 6)),
    )
    for body, row in zip(("a", "drone_12", "xyz"), vals, strict=True):
        obj = msgs.odometry_from_values(body, 123_456_789_012, row)
        assert msgs.odometry_bytes(encoding, body, 123_456_789_012, row) == reference(
            obj, msgs.ODOMETRY, True
        )


def test_estimate_odometry_mapping():
    """Filter estimate -> Odometry: covariance blocks placed and rotated, velocity back in world."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(8, 8))
    cov = a @ a.T
    yaw, v = 0.7, np.array([0.3, -0.2, 0.1])
    msg = msgs.estimate_odometry("b", 5, np.array([1.0, 2.0, 3.0]), yaw, v, 0.4, cov)
    o = msgs.odom_from_msg(msg)
    idx = [0, 1, 2, 5]
    assert np.allclose(o.pose_covariance[np.ix_(idx, idx)], cov[:4, :4], atol=0, rtol=0)
    r = np.eye(4)
    r[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    assert np.allclose(o.twist_covariance[np.ix_(idx, idx)], r.T @ cov[4:, 4:] @ r, atol=1e-12)
    assert np.allclose(o.velocity_world_m_s, v, atol=1e-12)
    assert np.isclose(o.angular_velocity_body_rad_s[2], 0.4)
    assert np.isclose(2 * np.arctan2(o.quaternion_xyzw[2], o.quaternion_xyzw[3]), yaw)


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_killed_recording_reports_what_it_holds(tmp_path, fmt):
    """SIGKILL cannot be caught: a bag written inline is not closed, but its complete chunks
    are counted (a writer process closes it: tests/testbed/test_recorder_process.py)."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            INTERRUPTED_SCRIPT.replace("2000", "8000"),
            str(tmp_path),
            fmt,
            "inline",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "recording"
        proc.kill()
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    with pytest.raises(CorruptBagError) as err, open_bag(bag_path(tmp_path, fmt)):
        pass
    assert err.value.read.get(msgs.cmd_topic("ardrone1"), 0) > 5000


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_group_encoders_match_the_per_message_bytes(encoding):
    """The recorder's groups (compiled values, bytes cut in parts) give exactly the bytes of
    the per-message functions, which the test above checks against rosbags."""
    from mocap.bags import wire_kernels

    rng = np.random.default_rng(8)
    n = 64
    p, v, w = rng.normal(size=(3, n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    yaw, rate = rng.uniform(-4, 4, n), rng.normal(size=n)
    a = rng.normal(size=(n, 8, 8))
    cov = a @ a.transpose(0, 2, 1)
    bodies = tuple(f"b{k % 7}" + "x" * (k % 5) for k in range(n))  # names of all lengths
    stamp = 123_456_789_012
    rows = [k for k in range(n) if k % 3]
    for values, reference in (
        (wire_kernels.odometry_values(p, q, v, w), msgs.odometry_values(p, q, v, w)),
        (
            wire_kernels.estimate_values(p, yaw, v, rate, cov),
            msgs.estimate_values(p, yaw, v, rate, cov),
        ),
    ):
        assert values.tobytes() == reference.tobytes()  # bit for bit
        got = msgs.expand_group(encoding, "odometry", (stamp, bodies, rows, values.tobytes()))
        assert got == [
            (k, stamp, msgs.odometry_bytes(encoding, bodies[k], stamp, reference[k])) for k in rows
        ]
    cmd = rng.uniform(-1, 1, size=(5, 4))
    got = msgs.expand_group(encoding, "twist", (stamp, cmd.tobytes()))
    assert got == [(k, stamp, msgs.twist_bytes(encoding, c)) for k, c in enumerate(cmd)]
    with pytest.raises(ValueError, match="message group 'nope'"):
        msgs.expand_group(encoding, "nope", ())
