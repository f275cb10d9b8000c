"""ardrone_autonomy/Navdata: the driver's definition, its md5, and a package rostopic can load."""

from __future__ import annotations

import os
import subprocess

import pytest

from testbed.ros import navdata
from testbed.ros.environment import ros_available

# The md5 of ardrone_autonomy/Navdata as the driver's generated code states it (roslisp,
# rosserial and rosnodejs builds of AutonomyLab/ardrone_autonomy msg/Navdata.msg).
DRIVER_NAVDATA_MD5 = "e1169f766234363125ac62c9a3f87eeb"
HEADER_MD5 = "2176decaecbce78abc3b96ef049fabed"  # std_msgs/Header


def test_md5_derived_from_the_msg_text_is_the_drivers():
    assert navdata.header_md5() == HEADER_MD5
    assert navdata.NAVDATA_MD5 == DRIVER_NAVDATA_MD5


def test_fields_are_the_drivers():
    fields = [
        line.split()[1]
        for line in navdata.NAVDATA_MSG_TEXT.splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert fields[:4] == ["header", "batteryPercent", "state", "magX"]
    assert {"rotX", "rotY", "rotZ", "altd", "vx", "vy", "vz", "ax", "az", "motor4", "tm"} <= set(
        fields
    )
    assert len(fields) == 34


@pytest.fixture
def needs_ros():
    if not ros_available():
        if os.environ.get("CI"):
            pytest.fail("ROS 1 is missing in CI (`make ros`)")
        pytest.skip("ROS 1 not installed (`make ros`)")


def test_genpy_class_has_the_drivers_name_md5_and_round_trips(needs_ros):
    cls = navdata.navdata_class()
    assert cls._type == navdata.NAVDATA_TYPE == "ardrone_autonomy/Navdata"
    assert cls._md5sum == DRIVER_NAVDATA_MD5
    import io

    msg = cls(state=navdata.STATE_HOVERING, altd=1234, rotZ=-45.0, tags_xc=[1, 2])
    buf = io.BytesIO()
    msg.serialize(buf)
    back = cls().deserialize(buf.getvalue())
    assert (back.state, back.altd, back.rotZ, list(back.tags_xc)) == (4, 1234, -45.0, [1, 2])


def test_written_package_is_found_by_roslib_as_rostopic_finds_it(needs_ros, tmp_path):
    folder = navdata.write_message_package(tmp_path / "ros_msgs")
    env = dict(os.environ)
    env["ROS_PACKAGE_PATH"] = f"{folder}:{env.get('ROS_PACKAGE_PATH', '/usr/share')}"
    env["PYTHONPATH"] = str(folder)
    # The system interpreter, as /usr/bin/rostopic runs: roslib resolves the type by name.
    code = (
        "import roslib.message as m; c = m.get_message_class('ardrone_autonomy/Navdata'); "
        "print(c._type, c._md5sum)"
    )
    out = subprocess.run(
        ["/usr/bin/python3", "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["ardrone_autonomy/Navdata", DRIVER_NAVDATA_MD5]
