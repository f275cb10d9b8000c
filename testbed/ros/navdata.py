"""``ardrone_autonomy/Navdata`` under its real name, definition and md5, and the emulated values.

The message text is ardrone_autonomy's ``ardrone_autonomy/msg/Navdata.msg`` (AutonomyLab/
ardrone_autonomy, the driver 1.4+ definition with ``state``, magnetometer, pressure, wind,
accelerations, motors and tags), so its md5 is the driver's and a lab's nodes decode what
``testbed serve`` publishes. The Python class is generated at run time with genpy
(:func:`navdata_class`); :func:`write_message_package` writes the same class as a ROS package
``ardrone_autonomy`` (``package.xml`` + ``msg/_Navdata.py``) so that ``rostopic echo`` can
import it (``export ROS_PACKAGE_PATH=DIR:$ROS_PACKAGE_PATH PYTHONPATH=DIR:$PYTHONPATH``).

Units, as the driver (``src/ardrone_driver.cpp``, ``PublishNavdata``) fills the fields:
``rotX``/``rotY``/``rotZ`` degrees, counter-clockwise positive about the body's x (forward),
y (left), z (up) axes, so positive rotX lowers the right side and positive rotY lowers the
nose; ``vx``/``vy``/``vz`` mm/s in the body frame (FLU); ``ax``/``ay``/``az`` in g;
``altd`` in millimetres: the msg file's comment says cm, but the driver copies
``navdata_demo.altitude`` into it unchanged and its own odometry divides that same value by
1000 to get metres (``PublishOdometry``), so the value is mm; ``state`` is
``ctrl_state >> 16`` (0 unknown, 1 init, 2 landed, 3 flying, 4 hovering, 5 test, 6 taking off,
7 go-to-fix-point, 8 landing, 9 looping).
"""

from __future__ import annotations

import functools
import hashlib
import io
import logging
from pathlib import Path
from typing import Any

from testbed.drone.state import NAVDATA_STATE, Mode
from testbed.ros.environment import import_ros_module

log = logging.getLogger(__name__)

NAVDATA_TYPE = "ardrone_autonomy/Navdata"
PACKAGE = "ardrone_autonomy"

# ardrone_autonomy's msg/Navdata.msg, verbatim (comments included: they are part of the
# definition a subscriber receives in the connection header; the md5 ignores them).
NAVDATA_MSG_TEXT = """\
Header header

# Navdata including the ARDrone 2 specifica sensors
# (magnetometer, barometer)

# 0 means no battery, 100 means full battery
float32 batteryPercent

# 0: Unknown, 1: Init, 2: Landed, 3: Flying, 4: Hovering, 5: Test
# 6: Taking off, 7: Goto Fix Point, 8: Landing, 9: Looping
# Note: 3,7 seems to discriminate type of flying (isFly = 3 | 7)
uint32 state

int32 magX
int32 magY
int32 magZ

# pressure sensor
int32 pressure

# apparently, there was a temperature sensor added as well.
int32 temp

# wind sensing...
float32 wind_speed
float32 wind_angle
float32 wind_comp_angle

# left/right tilt in degrees (rotation about the X axis)
float32 rotX

# forward/backward tilt in degrees (rotation about the Y axis)
float32 rotY

# orientation in degrees (rotation about the Z axis)
float32 rotZ

# estimated altitude (cm)
int32 altd

# linear velocity (mm/sec)
float32 vx

# linear velocity (mm/sec)
float32 vy

# linear velocity (mm/sec)
float32 vz

#linear accelerations (unit: g)
float32 ax
float32 ay
float32 az

#motor commands (unit 0 to 255)
uint8 motor1
uint8 motor2
uint8 motor3
uint8 motor4

#Tags in Vision Detectoion
uint32 tags_count
uint32[] tags_type
uint32[] tags_xc
uint32[] tags_yc
uint32[] tags_width
uint32[] tags_height
float32[] tags_orientation
float32[] tags_distance

#time stamp
float32 tm
"""

# Navdata ``state`` codes (ctrl_state >> 16), as the driver's msg file lists them.
STATE_UNKNOWN = 0
STATE_LANDED = 2
STATE_FLYING = 3
STATE_HOVERING = 4
STATE_TAKING_OFF = 6
STATE_LANDING = 8

_HEADER_TEXT = """\
uint32 seq
time stamp
string frame_id
"""


def md5_of_definition(text: str, header_md5: str) -> str:
    """The ROS 1 md5 of a message whose only nested type is ``Header`` (ROS's md5 text rule).

    The md5 text is the definition without comments and blank lines, constants first, each
    field ``type name`` with a nested message's type replaced by that type's md5. Written out
    here (not genpy's) so that the pin in the tests checks genpy's class against an
    independent derivation from the msg text.

    Args:
        text: the .msg text.
        header_md5: the md5 of ``std_msgs/Header``.

    Returns:
        32 hex digits.
    """
    lines = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        ftype, name = line.split()[:2]
        lines.append(f"{header_md5 if ftype == 'Header' else ftype} {name}")
    return hashlib.md5("\n".join(lines).encode()).hexdigest()


def header_md5() -> str:
    """md5 of ``std_msgs/Header`` from its three fields (``2176decaecbce78abc3b96ef049fabed``)."""
    return md5_of_definition(_HEADER_TEXT, "")


NAVDATA_MD5 = md5_of_definition(NAVDATA_MSG_TEXT, header_md5())


def _full_text() -> str:
    """The definition with its dependency, as ``gendeps --cat`` concatenates them."""
    header = import_ros_module("std_msgs.msg").Header._full_text
    return f"{NAVDATA_MSG_TEXT}\n{'=' * 80}\nMSG: std_msgs/Header\n{header}"


@functools.cache
def navdata_class() -> Any:
    """The ``ardrone_autonomy/Navdata`` class (genpy, generated once per process)."""
    dynamic = import_ros_module("genpy.dynamic")
    classes = dynamic.generate_dynamic(NAVDATA_TYPE, _full_text())
    cls = classes[NAVDATA_TYPE]
    log.debug("generated %s (md5 %s)", NAVDATA_TYPE, cls._md5sum)
    return cls


def _module_source() -> str:
    """``_Navdata.py`` as genpy's message generator writes it for a catkin build."""
    genmsg = import_ros_module("genmsg")
    msg_loader = import_ros_module("genmsg.msg_loader")
    generator = import_ros_module("genpy.generator")
    ctx = msg_loader.MsgContext.create_default()
    header = import_ros_module("std_msgs.msg").Header._full_text
    ctx.register("std_msgs/Header", msg_loader.load_msg_from_string(ctx, header, "std_msgs/Header"))
    spec = msg_loader.load_msg_from_string(ctx, NAVDATA_MSG_TEXT, NAVDATA_TYPE)
    del genmsg  # imported for its side effect of being importable (genpy needs it)
    buff = io.StringIO()
    for line in generator.msg_generator(ctx, spec, {}):
        buff.write(line + "\n")
    return buff.getvalue()


_PACKAGE_XML = """\
<?xml version="1.0"?>
<package format="2">
  <name>ardrone_autonomy</name>
  <version>1.4.1</version>
  <description>ardrone_autonomy's Navdata message only, written by the testbed so that
  rostopic can decode what testbed serve publishes.</description>
  <maintainer email="none@example.invalid">covertestbed</maintainer>
  <license>BSD</license>
  <buildtool_depend>catkin</buildtool_depend>
  <depend>std_msgs</depend>
</package>
"""


def write_message_package(folder: Path) -> Path:
    """Write the ROS package ``ardrone_autonomy`` (Navdata only) under ``folder``.

    ``folder`` then goes on both ``ROS_PACKAGE_PATH`` (rospack finds ``package.xml``) and
    ``PYTHONPATH`` (``import ardrone_autonomy.msg``), which is what ``rostopic echo`` needs.

    Returns:
        ``folder`` (created if missing).
    """
    pkg = Path(folder) / PACKAGE
    (pkg / "msg").mkdir(parents=True, exist_ok=True)
    (pkg / "package.xml").write_text(_PACKAGE_XML)
    (pkg / "__init__.py").write_text("")
    (pkg / "msg" / "_Navdata.py").write_text(_module_source())
    (pkg / "msg" / "__init__.py").write_text("from ._Navdata import *\n")
    (pkg / "msg" / "Navdata.msg").write_text(NAVDATA_MSG_TEXT)
    return Path(folder)


def navdata_state(mode: Mode) -> int:
    """The navdata ``state`` code of a firmware mode (``testbed.drone.state.NAVDATA_STATE``)."""
    return NAVDATA_STATE[mode]
