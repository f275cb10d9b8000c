"""``rostopic`` sees every served topic with the driver's type and the scenario's rate."""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time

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


def test_rostopic_sees_every_topic_with_the_drivers_type_and_rate(serve, ros_env, capsys):
    scenario = load_scenario("lab_2drone")
    # On sim time rostopic hz measures in simulated seconds: the rates do not depend on how
    # much CPU a loaded machine leaves serve.
    h = serve("lab_2drone", sim_time=True)
    bodies = [u.name for u in scenario.uavs]
    listing = _rostopic(ros_env, "list", "-v")
    for b in bodies:
        for pattern, msgtype in DRIVER_TYPES.items():
            topic = pattern.format(b=b)
            assert re.search(rf"\* {re.escape(topic)} \[{re.escape(msgtype)}\]", listing), (
                f"{topic} [{msgtype}] not in:\n{listing}"
            )
    assert "* /tf [tf2_msgs/TFMessage]" in listing
    assert _rostopic(ros_env, "type", "/ardrone1/ardrone/navdata").strip() == (
        "ardrone_autonomy/Navdata"
    )
    # rostopic loads ardrone_autonomy/Navdata from the package serve wrote in its run folder.
    msgs = h.out / "ros_msgs"
    env = dict(ros_env, PYTHONPATH=str(msgs), ROS_PACKAGE_PATH=f"{msgs}:/usr/share")
    rates = _hz(env, ["/vrpn_client_node/ardrone1/pose", "/ardrone2/ardrone/navdata", "/tf"])
    mocap_hz = scenario.mocap.rate_hz
    assert abs(rates["/vrpn_client_node/ardrone1/pose"] - mocap_hz) < 0.1 * mocap_hz
    # One TFMessage per body and frame, as vrpn_client_ros sends them.
    assert abs(rates["/tf"] - 2 * mocap_hz) < 0.2 * mocap_hz
    assert abs(rates["/ardrone2/ardrone/navdata"] - NAVDATA_HZ) < 0.1 * NAVDATA_HZ
    assert "/clock" in _rostopic(ros_env, "list")
    # rostopic echo decodes Navdata with the same package.
    echo = _rostopic(env, "echo", "-n", "1", "/ardrone1/ardrone/navdata")
    assert re.search(r"^state: 2$", echo, flags=re.M), echo  # landed
    assert re.search(r"^batteryPercent: 100\.0$", echo, flags=re.M), echo
    # A second serve on this master is refused before it does anything.
    second = h.out.parent / "second"
    code = main(["serve", "lab_2drone", "--out", str(second)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0, err
    assert "/testbed_serve is already running" in err
    assert not second.exists()
    assert h.stop() == 130
    assert h.summary()["status"] == "interrupted"
