"""A served drone flown by a controller that knows only the lab drivers' topics.

The controller (``PlainController`` in the conftest) is plain rospy against
ardrone_autonomy's and vrpn_client_ros's topics; it uses no testbed code.
"""

from __future__ import annotations

import math
import signal

LANDED, FLYING, HOVERING, TAKING_OFF, LANDING = 2, 3, 4, 6, 8


def test_plain_rospy_controller_takes_off_moves_and_lands_a_served_drone(serve, plain_controller):
    h = serve("lab_2drone")
    c = plain_controller(h.out / "ros_msgs", ["ardrone1", "ardrone2"])
    c.connect()
    assert c.nav["ardrone1"].state == LANDED
    z_floor = c.pose["ardrone1"].pose.position.z
    c.takeoff["ardrone1"].publish(c.Empty())
    c.wait("hovering", lambda: c.nav["ardrone1"].state == HOVERING)
    assert c.pose["ardrone1"].pose.position.z > z_floor + 0.5
    assert 500 < c.nav["ardrone1"].altd < 1200  # mm
    x0 = c.pose["ardrone1"].pose.position.x
    y0 = c.pose["ardrone1"].pose.position.y
    # Pitch forward (linear.x): the drone faces +x (east) from its pad.
    c.command["ardrone1"] = (0.5, 0.0, 0.0, 0.0)
    c.wait("flying forward", lambda: c.pose["ardrone1"].pose.position.x > x0 + 0.3)
    assert c.nav["ardrone1"].state == FLYING
    assert c.nav["ardrone1"].vx > 100  # mm/s, body frame forward
    assert c.nav["ardrone1"].rotY > 1.0  # degrees, nose down
    c.command["ardrone1"] = (0.0, 0.0, 0.0, 0.0)
    c.wait("hovering again", lambda: c.nav["ardrone1"].state == HOVERING)
    assert abs(c.pose["ardrone1"].pose.position.y - y0) < 0.3
    c.land["ardrone1"].publish(c.Empty())
    c.wait("landed", lambda: c.nav["ardrone1"].state == LANDED)
    assert {TAKING_OFF, LANDING} <= c.states_seen["ardrone1"]
    c.wait("on the floor", lambda: c.pose["ardrone1"].pose.position.z < z_floor + 0.05)
    assert c.states_seen["ardrone2"] == {LANDED}  # untouched
    q = c.pose["ardrone1"].pose.orientation
    assert math.isclose(q.x**2 + q.y**2 + q.z**2 + q.w**2, 1.0, rel_tol=1e-6)
    c.close()
    assert h.stop(signal.SIGINT) == 130
    s = h.summary()
    assert s["status"] == "interrupted" and s["reason"] == "SIGINT"
    assert s["received"]["/ardrone1/ardrone/takeoff"] == 1
    assert s["received"]["/ardrone1/ardrone/land"] == 1
    assert s["received"]["/ardrone1/cmd_vel"] > 10
