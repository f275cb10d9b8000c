"""Frames to and from geometry_msgs/PoseStamped: lossless, through real serialisation."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores

from mocap import Frame, FrameBatch, MocapEmulator, mocap_rng, quaternion_from_yaw
from mocap.bags import rosmsg
from scenarios.sensing import Mocap
from scenarios.vehicle import Box


def emulated_frames() -> list[Frame]:
    emu = MocapEmulator(
        Mocap(jitter_s=0.003, latency_s=0.0123),
        ["ardrone1", "ardrone2"],
        Box(min_m=(-5.0, -5.0, -5.0), max_m=(5.0, 5.0, 5.0)),
        mocap_rng(3),
    )
    pos = np.array([[0.1, -0.2, 1.0], [1.3, 0.7, 0.4]])
    quat = quaternion_from_yaw(np.array([3.14, -1.0]))
    out = []
    # Late times too: 10^5 s of simulation still round-trips to the nanosecond.
    for t in [*emu.capture_times(0.2), 12345.678901234, 99999.999999999]:
        emu.capture(t, pos, quat)
        out.extend(emu.arrived(np.inf).frames())
    return out


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS1_NOETIC])
def test_round_trip_through_serialised_messages_is_lossless(store: Stores) -> None:
    frames = emulated_frames()
    assert len(frames) == 2 * 26
    for f in frames:
        topic, log_ns, msg = rosmsg.frame_to_record(f, store)
        assert topic == f"/vrpn_client_node/{f.body}/pose"
        assert msg.__msgtype__ == "geometry_msgs/msg/PoseStamped"
        assert msg.header.frame_id == "world"
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == round(
            f.capture_time_s * 1e9
        )
        assert log_ns >= msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        back = rosmsg.record_to_frame(
            topic, log_ns, rosmsg.deserialize(rosmsg.serialize(msg, store), store)
        )
        assert back == f
        assert back.capture_time_s == f.capture_time_s  # bit for bit
        assert back.arrival_time_s == f.arrival_time_s


def test_batch_to_records_keeps_order() -> None:
    frames = emulated_frames()[:10]
    batch = FrameBatch.from_frames(["ardrone1", "ardrone2"], frames)
    records = rosmsg.batch_to_records(batch)
    assert [rosmsg.record_to_frame(*r) for r in records] == frames


def test_topics_and_frame_id_are_checked() -> None:
    assert rosmsg.body_from_topic("/vrpn_client_node/ardrone1/pose") == "ardrone1"
    assert rosmsg.is_pose_topic(rosmsg.pose_topic("cf2"))
    for bad in ("/vrpn_client_node/ardrone1/twist", "/ardrone1/pose", "/vrpn_client_node//pose"):
        assert not rosmsg.is_pose_topic(bad)
        with pytest.raises(ValueError, match="expected /vrpn_client_node/<body>/pose"):
            rosmsg.body_from_topic(bad)
    f = emulated_frames()[0]
    msg = rosmsg.frame_to_message(f)
    types = rosmsg.typestore().types
    odd = types["geometry_msgs/msg/PoseStamped"](
        header=types["std_msgs/msg/Header"](stamp=msg.header.stamp, frame_id="map"), pose=msg.pose
    )
    with pytest.raises(ValueError, match="frame_id 'map'"):
        rosmsg.message_to_frame(odd, f.body, 0)


def test_frames_are_immutable_and_checked() -> None:
    f = Frame("a", 1.0, 1.01, np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="read-only"):
        f.position_m[0] = 5.0
    with pytest.raises(ValueError, match="before capture"):
        Frame("a", 1.0, 0.9, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        Frame("a", 1.0, 1.0, np.array([np.nan, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="unknown body 'a'"):
        FrameBatch.from_frames(["b"], [f])
