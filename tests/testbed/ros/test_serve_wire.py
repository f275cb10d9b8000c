"""The wire bytes serve publishes are byte for byte genpy's serialisation of the same message."""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest

from testbed.ros import wire
from testbed.ros.environment import import_ros_module, ros_available
from testbed.ros.navdata import navdata_class

pytestmark = pytest.mark.skipif(not ros_available(), reason="ROS 1 (genpy, messages) missing")

RNG = np.random.default_rng(3)


def _genpy_bytes(msg: Any) -> bytes:
    buff = io.BytesIO()
    msg.serialize(buff)
    return buff.getvalue()


def _floats(n: int) -> list[float]:
    return RNG.normal(0.0, 3.0, n).tolist()


def _stamp(msg_header: Any, seq: int, stamp: tuple[int, int], frame: str) -> None:
    msg_header.seq = seq
    msg_header.stamp.secs, msg_header.stamp.nsecs = stamp
    msg_header.frame_id = frame


def test_stamp_of_splits_seconds_and_rounds_to_the_nanosecond() -> None:
    assert wire.stamp_of(12.25) == (12, 250_000_000)
    assert wire.stamp_of(-1.0) == (0, 0)
    assert wire.stamp_of(3.9999999999) == (4, 0)
    secs, nsecs = wire.stamp_of(1_765_000_000.123456)
    assert secs == 1_765_000_000 and abs(nsecs - 123_456_000) < 1_000


def test_pose_stamped() -> None:
    geometry = import_ros_module("geometry_msgs.msg")
    p, q = _floats(3), _floats(4)
    msg = geometry.PoseStamped()
    _stamp(msg.header, 7, (5, 123), "world")
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    assert wire.PosePacker("world").pack(7, (5, 123), p, q) == _genpy_bytes(msg)


def test_tf_message_of_several_bodies() -> None:
    geometry = import_ros_module("geometry_msgs.msg")
    tf2 = import_ros_module("tf2_msgs.msg")
    rows = [(1, (3, 40), _floats(3), _floats(4)), (0, (3, 41), _floats(3), _floats(4))]
    children = ["ardrone1", "ardrone2"]
    msg = tf2.TFMessage()
    for child, stamp, p, q in rows:
        t = geometry.TransformStamped()
        _stamp(t.header, 0, stamp, "world")
        t.child_frame_id = children[child]
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = p
        r = t.transform.rotation
        r.x, r.y, r.z, r.w = q
        msg.transforms.append(t)
    assert wire.TfPacker("world", children).pack(rows) == _genpy_bytes(msg)


def test_navdata() -> None:
    rot, vel, acc = _floats(3), _floats(3), _floats(3)
    motors = [0, 17, 200, 255]
    nd = navdata_class()()
    _stamp(nd.header, 9, (100, 5), "ardrone1/ardrone_base_link")
    nd.batteryPercent, nd.state = 57.5, 3
    nd.rotX, nd.rotY, nd.rotZ = rot
    nd.altd = 1234
    nd.vx, nd.vy, nd.vz = vel
    nd.ax, nd.ay, nd.az = acc
    nd.motor1, nd.motor2, nd.motor3, nd.motor4 = motors
    nd.tm = 4.5e6
    packed = wire.NavdataPacker("ardrone1/ardrone_base_link").pack(
        9, (100, 5), 57.5, 3, rot, 1234, vel, acc, motors, 4.5e6
    )
    assert packed == _genpy_bytes(nd)
    # And it reads back as the driver's message.
    back = navdata_class()().deserialize(packed)
    assert back.state == 3 and back.altd == 1234 and back.motor4 == 255


def test_imu_and_odometry() -> None:
    sensor = import_ros_module("sensor_msgs.msg")
    navm = import_ros_module("nav_msgs.msg")
    q, w, a, p, v = _floats(4), _floats(3), _floats(3), _floats(3), _floats(3)
    imu = sensor.Imu()
    _stamp(imu.header, 2, (8, 9), "base")
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = q
    av, la = imu.angular_velocity, imu.linear_acceleration
    av.x, av.y, av.z = w
    la.x, la.y, la.z = a
    assert wire.ImuPacker("base").pack(2, (8, 9), q, w, a) == _genpy_bytes(imu)
    od = navm.Odometry()
    _stamp(od.header, 4, (8, 9), "ardrone1/odom")
    od.child_frame_id = "ardrone1/ardrone_base_link"
    pp = od.pose.pose
    pp.position.x, pp.position.y, pp.position.z = p
    pp.orientation.x, pp.orientation.y, pp.orientation.z, pp.orientation.w = q
    tw = od.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z = v
    tw.angular.x, tw.angular.y, tw.angular.z = w
    packer = wire.OdometryPacker("ardrone1/odom", "ardrone1/ardrone_base_link")
    assert packer.pack(4, (8, 9), p, q, v, w) == _genpy_bytes(od)


def test_clock() -> None:
    graph = import_ros_module("rosgraph_msgs.msg")
    msg = graph.Clock()
    msg.clock.secs, msg.clock.nsecs = 12, 500
    assert wire.pack_clock((12, 500)) == _genpy_bytes(msg)


def _publisher_with_connections(topic: str, n: int) -> tuple[Any, list[Any]]:
    """A rospy publisher implementation with ``n`` TCPROS connections over socket pairs.

    Returns the implementation and the subscriber ends of the sockets.
    """
    import socket

    topics = import_ros_module("rospy.topics")
    tcpros = import_ros_module("rospy.impl.tcpros_pubsub")
    geometry = import_ros_module("geometry_msgs.msg")
    impl = topics._PublisherImpl(topic, geometry.PoseStamped)
    peers = []
    for k in range(n):
        ours, theirs = socket.socketpair()
        theirs.settimeout(5.0)
        transport = import_ros_module("rospy.impl.tcpros_base").TCPROSTransport(
            tcpros.TCPROSPub(topic, geometry.PoseStamped), topic
        )
        transport.set_socket(ours, f"subscriber{k}")
        impl.add_connection(transport)
        peers.append(theirs)
    return impl, peers


def _read(sock: Any, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = sock.recv(n - len(out))
        assert chunk, "connection closed"
        out += chunk
    return out


def test_publish_raw_writes_what_rospy_publish_writes() -> None:
    geometry = import_ros_module("geometry_msgs.msg")
    impl, (peer,) = _publisher_with_connections("/pose", 1)
    msg = geometry.PoseStamped()
    _stamp(msg.header, 0, (5, 123), "world")
    msg.pose.position.x = 1.5
    impl.publish(msg)  # rospy numbers the header: seq 1
    expected = _read(peer, 4 + len(_genpy_bytes(msg)))
    wire.publish_raw(impl, wire.PosePacker("world").pack(1, (5, 123), [1.5, 0, 0], [0, 0, 0, 0]))
    assert _read(peer, len(expected)) == expected
    assert impl.connections[0].stat_num_msg == 2  # the connection's statistics count it


def test_publish_raw_drops_a_broken_connection_and_still_serves_the_others() -> None:
    impl, (gone, alive) = _publisher_with_connections("/pose", 2)
    gone.close()
    data = wire.PosePacker("world").pack(1, (5, 123), [1.0, 2.0, 3.0], [0, 0, 0, 1])
    wire.publish_raw(impl, data)
    assert _read(alive, 4 + len(data)) == len(data).to_bytes(4, "little") + data
    assert [c.endpoint_id for c in impl.connections] == ["subscriber1"]
    wire.publish_raw(impl, data)  # no error with the connection gone
    assert _read(alive, 4 + len(data))[4:] == data
