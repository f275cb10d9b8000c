"""Finding ROS 1 (rospy, genpy, the message packages) from the testbed's virtual environment.

ROS 1's Python packages are installed for the system interpreter, not into the venv:
Debian's ``ros-core``/``python3-rospy`` put them in ``/usr/lib/python3/dist-packages``, a
Noetic install in ``/opt/ros/noetic/lib/python3/dist-packages``. :func:`import_rospy` appends
the first directory that holds ``rospy`` at the END of ``sys.path``, so the venv's own
packages (numpy, yaml, ...) still win, and imports rospy from there. ``ROS_PYTHONPATH`` (a
``os.pathsep``-separated list of directories) overrides the search.

Usage::

    from testbed.ros.environment import import_rospy
    rospy = import_rospy()          # InputError (one line naming `make ros`) when missing

Nothing outside :mod:`testbed.ros` imports rospy.
"""

from __future__ import annotations

import importlib
import logging
import os
import sys
from pathlib import Path
from types import ModuleType

from scenarios import InputError

log = logging.getLogger(__name__)

# Where ROS 1's Python packages live, searched in this order after ROS_PYTHONPATH.
CANDIDATE_DIRS: tuple[str, ...] = (
    "/opt/ros/noetic/lib/python3/dist-packages",
    "/usr/lib/python3/dist-packages",
)
ENV_OVERRIDE = "ROS_PYTHONPATH"
INSTALL_HINT = (
    "install ROS 1 with `make ros` (Debian: ros-core python3-rospy python3-geometry-msgs "
    "python3-std-msgs python3-nav-msgs python3-sensor-msgs python3-tf2-msgs), or point "
    f"{ENV_OVERRIDE} at the directory that holds rospy"
)


class RosMissingError(InputError):
    """ROS 1 (rospy, or a message package) cannot be imported."""


def ros_python_dirs() -> list[Path]:
    """The directories to search for rospy: ``ROS_PYTHONPATH``'s, else :data:`CANDIDATE_DIRS`."""
    override = os.environ.get(ENV_OVERRIDE, "")
    if override:
        return [Path(p) for p in override.split(os.pathsep) if p]
    return [Path(p) for p in CANDIDATE_DIRS]


def find_ros_python_dir() -> Path:
    """The first directory of :func:`ros_python_dirs` holding ``rospy``.

    Raises:
        RosMissingError: none does.
    """
    dirs = ros_python_dirs()
    for d in dirs:
        if (d / "rospy" / "__init__.py").is_file():
            return d
    searched = ", ".join(str(d) for d in dirs)
    raise RosMissingError(f"rospy: not found in {searched}; {INSTALL_HINT}")


def ensure_ros_path() -> Path:
    """Append the ROS Python directory to the end of ``sys.path`` (once) and return it."""
    d = find_ros_python_dir()
    if str(d) not in sys.path:
        sys.path.append(str(d))
        log.debug("ROS 1 Python packages from %s", d)
    return d


def import_ros_module(name: str) -> ModuleType:
    """Import a ROS 1 Python module (``rospy``, ``geometry_msgs.msg``, ``genpy``, ...).

    Raises:
        RosMissingError: the module (or the ROS directory) is missing, named in one line.
    """
    d = ensure_ros_path()
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise RosMissingError(f"{name}: cannot import from {d} ({exc}); {INSTALL_HINT}") from None


def import_rospy() -> ModuleType:
    """rospy, found as the module doc says."""
    return import_ros_module("rospy")


def ros_available() -> bool:
    """Whether rospy can be imported (for tests that must know before starting a master)."""
    try:
        import_rospy()
    except RosMissingError:
        return False
    return True
