"""Per-UAV ROS topic names: the lab's drivers' topics from the topic-map format ``replay`` takes.

A topic map (:class:`mocap.bags.recorded.TopicMap`, loaded from the same TOML file
``testbed replay --topics`` reads) gives patterns with ``{body}``; ``bodies`` maps a ROS body
name (the mocap rigid body, and the drone's namespace) to the scenario's UAV name. The
defaults are the lab's: vrpn_client_ros's ``/vrpn_client_node/<body>/pose`` and
ardrone_autonomy's ``/<ns>/cmd_vel``, ``/<ns>/ardrone/{takeoff,land,reset,navdata,imu,
odometry}`` with ``ns`` = body = UAV name::

    # MAP.toml (every key optional)
    pose = "/mocap/{body}/pose"
    cmd_vel = "/{body}/cmd_vel"
    navdata = "/{body}/ardrone/navdata"
    [bodies]                 # ROS body name -> scenario UAV name
    drone_a = "ardrone1"

With ``root_namespace`` (one UAV only) the driver's topics lose their namespace, as
ardrone_autonomy started without one publishes them (``/cmd_vel``, ``/ardrone/navdata``); the
mocap topic keeps its body name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path

from mocap.bags.recorded import TopicMap, TopicMapError, load_topic_map
from scenarios import InputError, Scenario

# The keys of a driver's topic set and their ROS 1 types (ROS 1 spelling: no "/msg/").
TOPIC_TYPES: dict[str, str] = {
    "pose": "geometry_msgs/PoseStamped",
    "cmd_vel": "geometry_msgs/Twist",
    "takeoff": "std_msgs/Empty",
    "land": "std_msgs/Empty",
    "reset": "std_msgs/Empty",
    "navdata": "ardrone_autonomy/Navdata",
    "imu": "sensor_msgs/Imu",
    "odometry": "nav_msgs/Odometry",
}
# What the drone side (ardrone_autonomy, vrpn_client_ros) publishes; it subscribes to the rest.
PUBLISHED = ("pose", "navdata", "imu", "odometry")
SUBSCRIBED = ("cmd_vel", "takeoff", "land", "reset")
TF_TOPIC = "/tf"
TF_TYPE = "tf2_msgs/TFMessage"
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/Clock"
WORLD_FRAME = "world"  # vrpn_client_ros's frame_id


@dataclass(frozen=True)
class DriverTopics:
    """The topics of one UAV.

    Attributes:
        uav: the scenario's UAV name.
        body: the ROS body name (mocap rigid body, ``{body}`` in the patterns, tf child frame).
        pose, cmd_vel, takeoff, land, reset, navdata, imu, odometry: full topic names.
    """

    uav: str
    body: str
    pose: str
    cmd_vel: str
    takeoff: str
    land: str
    reset: str
    navdata: str
    imu: str
    odometry: str

    def topic(self, key: str) -> str:
        """The topic of ``key`` (one of :data:`TOPIC_TYPES`)."""
        if key not in TOPIC_TYPES:
            raise KeyError(f"no topic key {key!r}; expected one of {', '.join(TOPIC_TYPES)}")
        name: str = getattr(self, key)
        return name

    def items(self) -> list[tuple[str, str]]:
        """``(key, topic)`` for every key of :data:`TOPIC_TYPES`, in its order."""
        return [(k, self.topic(k)) for k in TOPIC_TYPES]


def scenario_topic_map(scenario: Scenario) -> TopicMap:
    """The topic map of the scenario's ``[ros]`` section (the drivers' defaults where unset)."""
    ros = scenario.ros
    patterns = ros.patterns()
    return TopicMap(
        **patterns,
        bodies=dict(ros.bodies),
        source=f"scenario {scenario.name}: [ros]",
        given=tuple(patterns),
    )


def resolve_topic_map(scenario: Scenario, path: Path | None) -> TopicMap:
    """The topic map a ROS command uses: the ``--topics`` file if given, else the scenario's.

    Raises:
        mocap.bags.recorded.TopicMapError: a missing file, bad TOML or an unknown key.
    """
    return load_topic_map(path) if path is not None else scenario_topic_map(scenario)


def load_ros_topic_map(path: Path | None) -> TopicMap:
    """The default map, or the one in a TOML file (``replay``'s format; one-line errors).

    Raises:
        mocap.bags.recorded.TopicMapError: a missing file, bad TOML or an unknown key.
    """
    return load_topic_map(path)


def _without_namespace(pattern: str) -> str:
    """``/{body}/cmd_vel`` -> ``/cmd_vel``: the ``{body}`` path segment dropped."""
    parts = [p for p in pattern.split("/") if p and p != "{body}"]
    if "{body}" in "/".join(parts):
        raise TopicMapError(
            f"{pattern!r}: {{body}} is part of a name, not a namespace; "
            "expected /{body}/... with --root-namespace"
        )
    return "/" + "/".join(parts)


def driver_topics(
    tmap: TopicMap, uavs: Sequence[str], *, root_namespace: bool = False
) -> tuple[DriverTopics, ...]:
    """The topics of each UAV in ``uavs`` (in that order).

    Args:
        tmap: the topic map (``bodies``: ROS body name -> UAV name).
        uavs: the scenario's UAV names.
        root_namespace: the driver's topics without namespace (only with one UAV).

    Raises:
        scenarios.InputError: ``bodies`` names a UAV the scenario does not have, two bodies
            map to one UAV, or ``root_namespace`` with more than one UAV.
    """
    known = set(uavs)
    body_of: dict[str, str] = {}
    for body, uav in tmap.bodies.items():
        if uav not in known:
            raise InputError(
                f"{tmap.source}: bodies.{body} = {uav!r}: no such UAV in the scenario; "
                f"expected one of {sorted(known)}"
            )
        if uav in body_of:
            raise InputError(
                f"{tmap.source}: bodies: {body_of[uav]!r} and {body!r} both map to {uav!r}; "
                "expected one body per UAV"
            )
        body_of[uav] = body
    if root_namespace and len(uavs) != 1:
        raise InputError(
            f"--root-namespace: the scenario has {len(uavs)} UAVs; expected one "
            "(ardrone_autonomy's root namespace holds a single drone)"
        )
    out = []
    for uav in uavs:
        body = body_of.get(uav, uav)
        names = {}
        for key in TOPIC_TYPES:
            pattern: str = getattr(tmap, key)
            if root_namespace and key != "pose":
                pattern = _without_namespace(pattern)
            names[key] = pattern.replace("{body}", body)
        out.append(DriverTopics(uav=uav, body=body, **names))
    topics = tuple(out)
    _check_distinct(topics)
    return topics


def _check_distinct(topics: tuple[DriverTopics, ...]) -> None:
    seen: dict[str, str] = {}
    for t in topics:
        for f in fields(DriverTopics):
            if f.name in ("uav", "body"):
                continue
            name = getattr(t, f.name)
            where = f"{t.uav}.{f.name}"
            if name in seen:
                raise InputError(
                    f"topic map: {where} and {seen[name]} are both {name!r}; expected distinct topics"
                )
            seen[name] = where
