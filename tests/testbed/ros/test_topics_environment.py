"""Topic names from the topic map, and how the venv finds rospy (no master needed)."""

from __future__ import annotations

import pytest

from mocap.bags.recorded import TopicMapError
from scenarios import InputError, ScenarioError, load_scenario
from testbed.ros import environment
from testbed.ros.topics import driver_topics, load_ros_topic_map, resolve_topic_map


def test_default_topics_are_the_lab_drivers():
    (a, b) = driver_topics(load_ros_topic_map(None), ["ardrone1", "ardrone2"])
    assert a.pose == "/vrpn_client_node/ardrone1/pose"
    assert a.cmd_vel == "/ardrone1/cmd_vel"
    assert a.takeoff == "/ardrone1/ardrone/takeoff"
    assert b.navdata == "/ardrone2/ardrone/navdata"
    assert b.imu == "/ardrone2/ardrone/imu"
    assert b.odometry == "/ardrone2/ardrone/odometry"


def test_root_namespace_for_one_drone():
    (t,) = driver_topics(load_ros_topic_map(None), ["ardrone1"], root_namespace=True)
    assert (t.cmd_vel, t.navdata, t.reset) == ("/cmd_vel", "/ardrone/navdata", "/ardrone/reset")
    assert t.pose == "/vrpn_client_node/ardrone1/pose"
    with pytest.raises(InputError, match="expected one"):
        driver_topics(load_ros_topic_map(None), ["a", "b"], root_namespace=True)


def test_map_file_renames_bodies_and_patterns(tmp_path):
    path = tmp_path / "lab.toml"
    path.write_text(
        'pose = "/mocap/{body}/pose"\nnavdata = "/{body}/nav"\n[bodies]\ndrone_a = "ardrone1"\n'
    )
    (a, b) = driver_topics(load_ros_topic_map(path), ["ardrone1", "ardrone2"])
    assert (a.body, a.pose, a.navdata, a.cmd_vel) == (
        "drone_a",
        "/mocap/drone_a/pose",
        "/drone_a/nav",
        "/drone_a/cmd_vel",
    )
    assert b.pose == "/mocap/ardrone2/pose"


def _lab_with(tmp_path, ros_table: str):
    path = tmp_path / "lab.toml"
    path.write_text(f'extends = "lab_2drone"\nname = "ourlab"\n[ros]\n{ros_table}\n')
    return load_scenario(path)


def test_scenario_ros_section_names_the_topics_and_a_file_overrides_it(tmp_path):
    s = _lab_with(
        tmp_path, 'pose = "/mocap/{body}/pose"\nbodies = { cf1 = "ardrone1", cf2 = "ardrone2" }'
    )
    (a, b) = driver_topics(resolve_topic_map(s, None), [u.name for u in s.uavs])
    assert (a.body, a.pose, a.cmd_vel) == ("cf1", "/mocap/cf1/pose", "/cf1/cmd_vel")
    assert (b.body, b.navdata) == ("cf2", "/cf2/ardrone/navdata")
    override = tmp_path / "map.toml"
    override.write_text('pose = "/other/{body}"\n')
    (a, _) = driver_topics(resolve_topic_map(s, override), [u.name for u in s.uavs])
    assert (a.body, a.pose) == ("ardrone1", "/other/ardrone1")
    # Without a [ros] section: the drivers' defaults.
    (d, _) = driver_topics(resolve_topic_map(load_scenario("lab_2drone"), None), ["ardrone1", "x"])
    assert d.pose == "/vrpn_client_node/ardrone1/pose"


def test_scenario_ros_pattern_without_body_is_refused_at_load(tmp_path):
    with pytest.raises(ScenarioError, match=r"ros.*navdata.*\{body\}"):
        _lab_with(tmp_path, 'navdata = "/nav"')


def test_bad_maps_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('navdata = "/nav"\n')
    with pytest.raises(TopicMapError, match=r"navdata: '/nav'; expected a pattern with \{body\}"):
        load_ros_topic_map(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text('[bodies]\nx = "nobody"\n')
    with pytest.raises(InputError, match="no such UAV"):
        driver_topics(load_ros_topic_map(unknown), ["ardrone1"])


def test_missing_ros_names_make_ros(tmp_path, monkeypatch):
    monkeypatch.setenv(environment.ENV_OVERRIDE, str(tmp_path))
    with pytest.raises(environment.RosMissingError) as info:
        environment.find_ros_python_dir()
    text = str(info.value)
    assert "\n" not in text and "make ros" in text and str(tmp_path) in text


def test_override_is_searched_first(tmp_path, monkeypatch):
    (tmp_path / "rospy").mkdir()
    (tmp_path / "rospy" / "__init__.py").write_text("")
    monkeypatch.setenv(environment.ENV_OVERRIDE, str(tmp_path))
    assert environment.find_ros_python_dir() == tmp_path
