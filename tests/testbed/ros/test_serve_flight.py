"""A served drone flown by a controller that knows only the lab drivers' topics, and SIGTERM.

The controller here is plain rospy against ardrone_autonomy's and vrpn_client_ros's topics
(``ardrone_autonomy.msg`` is imported from the package serve wrote, as a lab's node would
import the driver's); it uses no testbed code.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time

from mocap.bags import open_bag, read_recorded

WAIT_S = 90.0  # wall seconds: generous, the machine running the suite may be loaded
LANDED, FLYING, HOVERING = 2, 3, 4


class PlainController:
    """Latest pose and navdata of each drone; take-off, land and cmd_vel out."""

    def __init__(self, rospy, msgs_dir, drones):
        sys.path.insert(0, str(msgs_dir))
        from ardrone_autonomy.msg import Navdata
        from geometry_msgs.msg import PoseStamped, Twist
        from std_msgs.msg import Empty

        self.rospy, self.Twist, self.Empty = rospy, Twist, Empty
        self.pose = {}
        self.nav = {}
        self.states_seen = {d: set() for d in drones}
        self._subs = []
        self.takeoff, self.land, self.cmd = {}, {}, {}
        for d in drones:
            self._subs.append(
                rospy.Subscriber(
                    f"/vrpn_client_node/{d}/pose", PoseStamped, self._on_pose(d), queue_size=1
                )
            )
            self._subs.append(
                rospy.Subscriber(f"/{d}/ardrone/navdata", Navdata, self._on_nav(d), queue_size=1)
            )
            self.takeoff[d] = rospy.Publisher(f"/{d}/ardrone/takeoff", Empty, queue_size=1)
            self.land[d] = rospy.Publisher(f"/{d}/ardrone/land", Empty, queue_size=1)
            self.cmd[d] = rospy.Publisher(f"/{d}/cmd_vel", Twist, queue_size=1)
        self.command = {d: (0.0, 0.0, 0.0, 0.0) for d in drones}
        self._stop = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, daemon=True)

    def _on_pose(self, d):
        def cb(msg):
            self.pose[d] = msg

        return cb

    def _on_nav(self, d):
        def cb(msg):
            self.nav[d] = msg
            self.states_seen[d].add(msg.state)

        return cb

    def wait(self, what, cond, timeout=WAIT_S):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; navdata {self.states()}")

    def states(self):
        return {d: (n.state, n.altd) for d, n in self.nav.items()}

    def connect(self):
        pubs = [*self.takeoff.values(), *self.land.values(), *self.cmd.values()]
        self.wait("connections", lambda: all(p.get_num_connections() > 0 for p in pubs))
        self.wait(
            "first poses and navdata", lambda: len(self.pose) == len(self.nav) == len(pubs) // 3
        )
        self._sender.start()

    def _send_loop(self):
        # cmd_vel at 20 Hz wall: the firmware's watchdog lands a drone without fresh commands.
        while not self._stop.is_set():
            for d, (lx, ly, lz, az) in list(self.command.items()):
                msg = self.Twist()
                msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.z = lx, ly, lz, az
                self.cmd[d].publish(msg)
            time.sleep(0.05)

    def close(self):
        self._stop.set()
        for s in self._subs:
            s.unregister()
        for p in [*self.takeoff.values(), *self.land.values(), *self.cmd.values()]:
            p.unregister()


def test_plain_rospy_controller_takes_off_moves_and_lands_a_served_drone(serve, rospy_node):
    h = serve("lab_2drone")
    c = PlainController(rospy_node, h.out / "ros_msgs", ["ardrone1", "ardrone2"])
    try:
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
        assert 8 in c.states_seen["ardrone1"]  # landing
        assert 6 in c.states_seen["ardrone1"]  # taking off
        c.wait("on the floor", lambda: c.pose["ardrone1"].pose.position.z < z_floor + 0.05)
        assert c.states_seen["ardrone2"] == {LANDED}  # untouched
        p = c.pose["ardrone1"].pose.orientation
        assert math.isclose(p.x**2 + p.y**2 + p.z**2 + p.w**2, 1.0, rel_tol=1e-6)
    finally:
        c.close()
    assert h.stop(signal.SIGINT) == 130
    s = h.summary()
    assert s["received"]["/ardrone1/ardrone/takeoff"] == 1
    assert s["received"]["/ardrone1/cmd_vel"] > 10


def test_sigterm_lands_the_drones_and_leaves_a_readable_bag(serve, rospy_node):
    h = serve("lab_2drone", sim_time=True, factor=2.0)
    drones = ["ardrone1", "ardrone2"]
    c = PlainController(rospy_node, h.out / "ros_msgs", drones)
    try:
        c.connect()
        for d in drones:
            c.takeoff[d].publish(c.Empty())
        c.wait("both airborne", lambda: all(c.nav[d].state == HOVERING for d in drones))
        assert h.stop(signal.SIGTERM) == 130
        assert all(c.nav[d].state == LANDED for d in drones), c.states()
        assert all(8 in c.states_seen[d] for d in drones)
    finally:
        c.close()
    s = h.summary()
    assert s["status"] == "interrupted"
    assert s["reason"] == "signal SIGTERM"
    assert s["landed_at_end"] is True
    assert s["sim_time"] is True
    with open_bag(s["bag"]) as bag:
        rec = read_recorded(bag)
    by_name = {b.body: b for b in rec.bodies}
    assert set(by_name) == set(drones)
    for d in drones:
        b = by_name[d]
        assert len(b.frames) > 100
        assert "takeoff" in b.requests.kinds
        z = b.ground_truth.values[:, 2]
        assert z.max() > 0.5 and z[-1] < 0.2  # flew, and ended on the floor
