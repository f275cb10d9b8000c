"""Take-off, land and reset requests (std_msgs/Empty) round trip in the three bag formats."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.bags import messages as msgs
from mocap.bags.bagfile import BAG_FORMATS, bag_path, bag_writer, open_bag
from mocap.bags.recorded import read_recorded
from mocap.bags.rosmsg import POSE_MSGTYPE, frame_to_record
from mocap.frames import Frame
from scenarios import load_scenario
from testbed.recorder import open_recorder

NAMES = ("ardrone1", "ardrone2")


def _pose(body: str, t: float) -> Frame:
    return Frame(body, t, t + 0.01, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 0.0, 1.0]))


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_recorder_requests_round_trip(tmp_path, fmt):
    """Per body: the stamps and kinds recorded come back in send order, on the ardrone topics."""
    scenario = load_scenario("lab_2drone")
    with open_recorder(tmp_path, scenario, fmt=fmt) as rec:
        for b in NAMES:
            rec.record_frames(_frames_batch(b))
        rec.record_request(0.0, NAMES, "takeoff")
        rec.record_commands(0.5, NAMES, np.zeros((2, 4)))
        rec.record_request(2.25, NAMES[:1], "land")
        rec.record_request(3.0, NAMES[1:], "reset")
        rec.record_request(4.125, NAMES[1:], "reset")
        with pytest.raises(ValueError, match="expected one of takeoff, land, reset"):
            rec.record_request(5.0, NAMES, "flip")
        path, epoch_ns = rec.path, rec.epoch_ns
    # Stamps on the epoch clock: the recorder's start plus the run's time.
    assert epoch_ns > 1_600_000_000 * 10**9
    with open_bag(path) as bag:
        assert bag.topics["/ardrone1/ardrone/takeoff"].msgtype.replace("/msg/", "/") == (
            "std_msgs/Empty"
        )
        assert bag.topics["/ardrone1/ardrone/land"].count == 1
        assert "/ardrone2/ardrone/land" not in bag.topics
        r = read_recorded(bag)
    one, two = r.body("ardrone1").requests, r.body("ardrone2").requests
    assert one.kinds == ("takeoff", "land")
    np.testing.assert_array_equal(one.t_ns - epoch_ns, [0, 2_250_000_000])
    assert two.kinds == ("takeoff", "reset", "reset")
    np.testing.assert_array_equal(two.t_ns - epoch_ns, [0, 3_000_000_000, 4_125_000_000])
    assert r.body("ardrone1").topics["takeoff"] == "/ardrone1/ardrone/takeoff"
    assert r.body("ardrone2").topics["land"] is None


def _frames_batch(body: str):
    from mocap.frames import FrameBatch

    return FrameBatch.from_frames((body,), [_pose(body, 0.01 * k) for k in range(3)])


def test_empty_bytes_match_rosbags():
    """The fast Empty bytes are rosbags' own, ROS 2 (CDR) and ROS 1 (no bytes)."""
    from rosbags.typesys import Stores, get_typestore

    store = msgs.typestore()
    empty = store.types[msgs.EMPTY]()
    assert msgs.empty_bytes("cdr") == bytes(store.serialize_cdr(empty, msgs.EMPTY))
    noetic = get_typestore(Stores.ROS1_NOETIC)
    assert msgs.empty_bytes("ros1") == bytes(
        noetic.serialize_ros1(noetic.types[msgs.EMPTY](), msgs.EMPTY)
    )


def test_ros1_request_topic_has_ros1_md5(tmp_path):
    """A ROS 1 tool sees std_msgs/Empty with its md5 (d41d8cd9...)."""
    scenario = load_scenario("lab_2drone")
    with open_recorder(tmp_path, scenario, fmt="ros1") as rec:
        rec.record_frames(_frames_batch("ardrone1"))
        rec.record_request(1.0, ("ardrone1",), "takeoff")
        path = rec.path
    with open_bag(path) as bag:
        conns = {c.topic: c for c in bag._reader.connections}
        assert conns["/ardrone1/ardrone/takeoff"].digest == "d41d8cd98f00b204e9800998ecf8427e"


@pytest.mark.parametrize("fmt", ["sqlite3", "ros1"])
def test_lab_bag_with_request_topics(tmp_path, fmt):
    """A lab bag (messages built as objects, no testbed topics) gives its requests too."""
    path = bag_path(tmp_path, fmt, stem="lab")
    empty = msgs.typestore().types[msgs.EMPTY]()
    with bag_writer(path, fmt, msgs.typestore()) as bag:
        for k in range(4):
            topic, stamp, m = frame_to_record(_pose("cf7", 0.5 * k))
            bag.write(topic, POSE_MSGTYPE, stamp, m)
        bag.write("/cf7/ardrone/takeoff", msgs.EMPTY, 250_000_000, empty)
        bag.write("/cf7/ardrone/land", msgs.EMPTY, 1_750_000_000, empty)
    with open_bag(path) as bag:
        r = read_recorded(bag)
    req = r.body("cf7").requests
    assert req.kinds == ("takeoff", "land")
    np.testing.assert_array_equal(req.t_ns, [250_000_000, 1_750_000_000])
    assert len(r.body("cf7").commands) == 0
