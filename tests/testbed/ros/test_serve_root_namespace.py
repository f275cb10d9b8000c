"""One drone in ardrone_autonomy's root namespace (``/cmd_vel``, ``/ardrone/...``)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from scenarios import load_scenario, to_toml, with_overrides

HOVERING = 4


def _wait(cond, timeout_s=90.0):
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_single_drone_in_the_root_namespace_flies_on_the_drivers_root_topics(
    serve, ros_env, rospy_node, tmp_path
):
    one = with_overrides(
        load_scenario("lab_2drone"),
        {"uavs": [{"name": "ardrone", "rank": 1, "pad_m": [0.0, -2.85]}]},
    )
    path = tmp_path / "one.toml"
    path.write_text(to_toml(one))
    h = serve(str(path), "--root-namespace")
    listing = subprocess.run(
        ["rostopic", "list"], env=ros_env, capture_output=True, text=True, timeout=60, check=True
    ).stdout.split()
    for topic in (
        "/cmd_vel",
        "/ardrone/navdata",
        "/ardrone/imu",
        "/ardrone/odometry",
        "/ardrone/takeoff",
        "/ardrone/land",
        "/ardrone/reset",
        "/vrpn_client_node/ardrone/pose",
    ):
        assert topic in listing, listing
    assert not [t for t in listing if t.startswith("/ardrone/ardrone")]
    sys.path.insert(0, str(h.out / "ros_msgs"))
    from ardrone_autonomy.msg import Navdata
    from std_msgs.msg import Empty

    rospy = rospy_node
    last = {}
    sub = rospy.Subscriber("/ardrone/navdata", Navdata, lambda m: last.update(nav=m))
    pub = rospy.Publisher("/ardrone/takeoff", Empty, queue_size=1)
    try:
        _wait(lambda: pub.get_num_connections() > 0 and "nav" in last)
        pub.publish(Empty())
        _wait(lambda: last["nav"].state == HOVERING)
        assert last["nav"].header.frame_id == "ardrone_base_link"
    finally:
        pub.unregister()
        sub.unregister()
    assert h.stop(signal.SIGTERM) == 130
    assert h.summary()["landed_at_end"] is True
