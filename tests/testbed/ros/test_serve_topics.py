"""One served lab on sim time for the module: ``rostopic`` sees every topic with the driver's
type and the scenario's rate, a second serve on the same master is refused, and SIGTERM
lands both drones and leaves a readable bag (last: it ends the served lab)."""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time

import pytest

from mocap.bags import open_bag, read_recorded
from scenarios import load_scenario
from testbed.cli import main
from testbed.ros.serve_node import NAVDATA_HZ

DRIVER_TYPES = {
    "/vrpn_client_node/{b}/pose": "geometry_msgs/PoseStamped",
    "/{b}/ardrone/navdata": "ardrone_autonomy/Navdata",
    "/{b}/ardrone/imu": "sensor_msgs/Imu",
    "/{b}/ardrone/odometry": "nav_msgs/Odometry",
    "/{b}/cmd_vel": "geometry_msgs/Twist",
    "/{b}/ardrone/takeoff": "std_msgs/Empty",
    "/{b}/ardrone/land": "std_msgs/Empty",
    "/{b}/ardrone/reset": "std_msgs/Empty",
}


def _rostopic(env, *args, timeout=60):
    out = subprocess.run(
        ["rostopic", *args], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def _hz(env, topics, reports=4, timeout_s=90.0):
    """``rostopic hz TOPIC`` for each topic at once until each printed ``reports`` averages
    (rostopic takes seconds to start on a loaded machine); the last average rate of each."""
    procs = {
        t: subprocess.Popen(
            ["rostopic", "hz", t],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for t in topics
    }
    lines: dict[str, list[str]] = {t: [] for t in topics}
    readers = [
        threading.Thread(target=lambda t=t, p=p: lines[t].extend(iter(p.stdout.readline, "")))
        for t, p in procs.items()
    ]
    for r in readers:
        r.start()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(sum("average rate" in ln for ln in lines[t]) >= reports for t in topics):
            break
        time.sleep(0.2)
    for proc in procs.values():
        proc.send_signal(signal.SIGINT)
    for proc in procs.values():
        proc.wait(timeout=30)
    for r in readers:
        r.join(timeout=30)
    rates = {}
    for topic in topics:
        found = re.findall(r"average rate: ([0-9.]+)", "".join(lines[topic]))
        assert found, f"no rate for {topic} in:\n{''.join(lines[topic])}"
        rates[topic] = float(found[-1])
    return rates


LANDED, HOVERING, LANDING = 2, 4, 8


@pytest.fixture(scope="module")
def served(ros_master, tmp_path_factory, serve_tools):
    """``testbed serve lab_2drone`` on sim time at real-time factor 2, for the module."""
    folder = tmp_path_factory.mktemp("served")
    h = serve_tools.launch(ros_master, folder, sim_time=True, factor=2.0)
    yield h
    serve_tools.end(ros_master, h)


def test_rostopic_sees_every_topic_with_the_drivers_type_and_rate(served, ros_env):
    h = served
    scenario = load_scenario("lab_2drone")
    bodies = [u.name for u in scenario.uavs]
    listing = _rostopic(ros_env, "list", "-v")
    for b in bodies:
        for pattern, msgtype in DRIVER_TYPES.items():
            topic = pattern.format(b=b)
            assert re.search(rf"\* {re.escape(topic)} \[{re.escape(msgtype)}\]", listing), (
                f"{topic} [{msgtype}] not in:\n{listing}"
            )
    assert "* /tf [tf2_msgs/TFMessage]" in listing
    assert "* /clock [rosgraph_msgs/Clock]" in listing
    assert _rostopic(ros_env, "type", "/ardrone1/ardrone/navdata").strip() == (
        "ardrone_autonomy/Navdata"
    )
    # rostopic loads ardrone_autonomy/Navdata from the package serve wrote in its run folder.
    msgs = h.out / "ros_msgs"
    env = dict(ros_env, PYTHONPATH=str(msgs), ROS_PACKAGE_PATH=f"{msgs}:/usr/share")
    # On sim time rostopic hz measures in simulated seconds: the rates do not depend on how
    # much CPU a loaded machine leaves serve.
    rates = _hz(env, ["/vrpn_client_node/ardrone1/pose", "/ardrone2/ardrone/navdata", "/tf"])
    mocap_hz = scenario.mocap.rate_hz
    assert abs(rates["/vrpn_client_node/ardrone1/pose"] - mocap_hz) < 0.1 * mocap_hz
    # One TFMessage per tick with frames: the frames of both bodies, or of one when their
    # latencies put them on different ticks.
    assert 0.9 * mocap_hz < rates["/tf"] < 1.1 * 2 * mocap_hz, rates
    assert abs(rates["/ardrone2/ardrone/navdata"] - NAVDATA_HZ) < 0.1 * NAVDATA_HZ
    # rostopic echo decodes Navdata with the same package.
    echo = _rostopic(env, "echo", "-n", "1", "/ardrone1/ardrone/navdata")
    assert re.search(r"^state: 2$", echo, flags=re.M), echo  # landed
    assert re.search(r"^batteryPercent: 100\.0$", echo, flags=re.M), echo


def test_a_second_serve_on_a_busy_master_is_refused(served, ros_env, capsys, tmp_path):
    second = tmp_path / "second"
    code = main(["serve", "lab_2drone", "--out", str(second)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert "/testbed_serve is already running" in err
    assert not second.exists()


def test_silencing_one_bodys_mocap_stops_its_poses_only(served, ros_env, plain_controller):
    c = plain_controller(served.out / "ros_msgs", ["ardrone1", "ardrone2"])
    c.connect()
    silence = ["rostopic", "pub", "-1", "/testbed_serve/silence_mocap", "std_msgs/String"]
    subprocess.run([*silence, "data: 'ardrone2'"], env=ros_env, check=True, timeout=60)
    time.sleep(1.0)  # frames in flight when the request arrived
    before = {d: c.pose[d].header.stamp.to_sec() for d in ("ardrone1", "ardrone2")}
    c.wait(
        "newer ardrone1 poses",
        lambda: c.pose["ardrone1"].header.stamp.to_sec() > before["ardrone1"] + 1.0,
    )
    assert c.pose["ardrone2"].header.stamp.to_sec() == before["ardrone2"]
    assert c.nav["ardrone2"].header.stamp.to_sec() > before["ardrone2"]  # the drone goes on
    subprocess.run([*silence, "data: ''"], env=ros_env, check=True, timeout=60)
    c.wait(
        "ardrone2 poses again",
        lambda: c.pose["ardrone2"].header.stamp.to_sec() > before["ardrone2"],
    )
    c.close()


def test_watchdog_lands_a_silent_ground_station_and_reset_toggles_emergency(
    served, plain_controller
):
    c = plain_controller(served.out / "ros_msgs", ["ardrone1", "ardrone2"])
    c.connect()
    c.stop_commands()  # no cmd_vel from here on: the firmware's watchdog decides
    c.takeoff["ardrone1"].publish(c.Empty())
    c.wait("hovering", lambda: c.nav["ardrone1"].state == HOVERING)
    c.wait("landed by the watchdog", lambda: c.nav["ardrone1"].state == LANDED)
    assert LANDING in c.states_seen["ardrone1"]
    # ardrone_autonomy's reset toggles the emergency state (navdata state 0 = unknown).
    c.reset["ardrone2"].publish(c.Empty())
    c.wait("emergency", lambda: c.nav["ardrone2"].state == 0)
    c.reset["ardrone2"].publish(c.Empty())
    c.wait("out of emergency", lambda: c.nav["ardrone2"].state == LANDED)


def test_sigterm_lands_the_drones_and_leaves_a_readable_bag(served, plain_controller):
    h = served
    drones = ["ardrone1", "ardrone2"]
    c = plain_controller(h.out / "ros_msgs", drones)
    c.connect()
    for d in drones:
        c.takeoff[d].publish(c.Empty())
    c.wait("both airborne", lambda: all(c.nav[d].state == HOVERING for d in drones))
    assert h.stop(signal.SIGTERM) == 130
    assert all(c.nav[d].state == LANDED for d in drones), c.states()
    assert all(LANDING in c.states_seen[d] for d in drones)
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
