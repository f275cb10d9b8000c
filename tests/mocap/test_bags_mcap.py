"""The recorder's MCAP bags read with the independent ``mcap`` library and its ROS 2 decoder.

A few ticks of a recording (frames, commands, estimates, ground truth, a decision, the scene
and ``/tf``) through the real recorder: the bag's schemas and channels, its zstd chunks, and
stamps on the epoch clock (the run's wall-clock start, or ``recording.start_time``).
"""

from __future__ import annotations

import datetime as dt
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from mocap.frames import Frame, FrameBatch
from scenarios import load_scenario, with_overrides
from testbed.drone.world import LabWorld
from testbed.recorder import epoch_ns_of, open_recorder

NAMES = ("ardrone1", "ardrone2")
START = "2026-05-04T10:00:00Z"
START_NS = int(dt.datetime(2026, 5, 4, 10, tzinfo=dt.UTC).timestamp()) * 10**9


def _record(folder: Path, overrides: dict | None = None) -> tuple[Path, int]:
    """A short recording of two hovering drones (real world, filters and recorder)."""
    s = with_overrides(
        load_scenario("lab_2drone"), {"recording.writer": "inline", **(overrides or {})}
    )
    pads = np.array([[-0.6, 0.0, 0.9], [0.6, 0.0, 0.9]])
    with (
        LabWorld.create(s, NAMES, initial_positions=pads, airborne=True) as w,
        open_recorder(folder, s) as rec,
    ):
        rec.record_request(0.0, NAMES, "takeoff")
        for k in range(40):
            st = w.state()
            t = st.t_s
            frames = FrameBatch.from_frames(
                NAMES,
                [
                    Frame(n, t, t + 0.01, st.position_m[i], st.quaternion_xyzw[i])
                    for i, n in enumerate(NAMES)
                ],
            )
            rec.record_frames(frames)
            rec.record_ground_truth(t, st)
            rec.record_commands(t, NAMES, np.zeros((2, 4)))
            if k == 20:
                rec.record_decision(
                    t,
                    0,
                    np.zeros((2, 3), int),
                    np.zeros(2, int),
                    np.ones((2, 3), int),
                    0.1,
                    3,
                    0,
                    uavs=NAMES,
                )
            w.step()
        assert rec.path is not None
        return rec.path, rec.epoch_ns


def _read(bag: Path) -> tuple[dict, dict, list, set[str]]:
    (storage,) = bag.glob("*.mcap")
    with storage.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.id: s.name for s in summary.schemas.values()}
        channels = {c.topic: schemas[c.schema_id] for c in summary.channels.values()}
        compression = {ci.compression for ci in summary.chunk_indexes}
        decoded = list(reader.iter_decoded_messages())
    return channels, summary.statistics.__dict__, decoded, compression


def test_an_mcap_bag_has_zstd_chunks_its_schemas_and_epoch_stamps(tmp_path: Path) -> None:
    before = time.time_ns()
    bag, epoch_ns = _record(tmp_path / "now")
    assert before <= epoch_ns <= time.time_ns()
    channels, stats, decoded, compression = _read(bag)
    assert compression == {"zstd"}
    assert channels["/vrpn_client_node/ardrone1/pose"] == "geometry_msgs/msg/PoseStamped"
    assert channels["/ardrone2/cmd_vel"] == "geometry_msgs/msg/Twist"
    assert channels["/ardrone1/ground_truth"] == "nav_msgs/msg/Odometry"
    assert channels["/testbed/scenario"] == "std_msgs/msg/String"
    # Every stamp on the run's clock: log times and header stamps from the start on.
    assert stats["message_start_time"] >= epoch_ns
    assert stats["message_end_time"] < epoch_ns + 10 * 10**9
    poses = [d for d in decoded if d.channel.topic == "/vrpn_client_node/ardrone1/pose"]
    assert len(poses) == 40
    h = poses[0].decoded_message.header.stamp
    assert h.sec * 10**9 + h.nanosec >= epoch_ns


def test_recording_start_time_gives_reproducible_stamps(tmp_path: Path) -> None:
    s = with_overrides(load_scenario("lab_2drone"), {"recording.start_time": START})
    assert epoch_ns_of(s.recording) == START_NS
    a, ea = _record(tmp_path / "a", {"recording.start_time": START})
    b, eb = _record(tmp_path / "b", {"recording.start_time": START})
    assert ea == eb == START_NS
    _, sa, da, _ = _read(a)
    _, sb, db, _ = _read(b)
    assert sa["message_start_time"] == sb["message_start_time"] == START_NS
    assert [(m.channel.topic, m.message.log_time) for m in da] == [
        (m.channel.topic, m.message.log_time) for m in db
    ]


def test_a_start_time_without_a_zone_is_refused() -> None:
    with pytest.raises(Exception, match="start_time"):
        with_overrides(load_scenario("lab_2drone"), {"recording.start_time": "2026-05-04T10:00:00"})


def test_the_scene_and_tf_are_in_the_bag_as_rviz_and_foxglove_read_them(tmp_path: Path) -> None:
    bag, _ = _record(tmp_path / "scene")
    channels, _, decoded, _ = _read(bag)
    assert channels["/testbed/scene"] == "visualization_msgs/msg/MarkerArray"
    assert channels["/tf"] == "tf2_msgs/msg/TFMessage"
    scene = [d.decoded_message for d in decoded if d.channel.topic == "/testbed/scene"]
    spaces = {m.ns for arr in scene for m in arr.markers}
    assert {"capture_volume", "grid", "levels", "field", "ardrone1/hull", "ardrone2/fov"} <= spaces
    assert {"ardrone1/footprint", "ardrone2/footprint"} <= spaces
    hull = next(m for arr in scene for m in arr.markers if m.ns == "ardrone1/hull" and m.type == 1)
    assert hull.header.frame_id == "ardrone1" and hull.frame_locked
    tfs = [d.decoded_message for d in decoded if d.channel.topic == "/tf"]
    children = {t.child_frame_id for msg in tfs for t in msg.transforms}
    assert {"ardrone1", "ardrone2"} <= children
    assert all(t.header.frame_id == "world" for msg in tfs for t in msg.transforms)


def test_a_ros1_bag_has_the_scene_and_tf_with_ros1_definitions(tmp_path: Path) -> None:
    from mocap.bags.bagfile import open_bag

    bag, _ = _record(tmp_path / "r1", {"recording.bag_format": "ros1"})
    with open_bag(bag) as reader:
        conns = {c.topic: c for c in reader._reader.connections}
        # md5 sums as ROS 1 (rosbag, RViz) computes them for these types.
        assert conns["/tf"].digest == "94810edda583a504dfda3829e70d7eec"
        assert conns["/testbed/scene"].digest == "d155b9ce5188fbaf89745847fd5882d7"
        tf = next(reader.messages(["/tf"])).message
        assert tf.transforms[0].header.frame_id == "world"
        arr = next(reader.messages(["/testbed/scene"])).message
        assert "capture_volume" in {m.ns for m in arr.markers}


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_packed_tf_bytes_are_rosbags_bytes(encoding: str) -> None:
    """The fast TFMessage packer against rosbags' serialiser (names of every alignment)."""
    from mocap.bags import messages as msgs

    rng = np.random.default_rng(0)
    for children in (["a"], ["ardrone1", "ardrone2/estimate", "x"], ["ab", "abc", "abcd", "abcde"]):
        v = rng.normal(size=(len(children), 7))
        for stamp in (5, START_NS + 123):
            ref = msgs.tf_bytes(encoding, stamp, "world", children, v)
            assert msgs.tf_packed(encoding, stamp, "world", children, v.tobytes()) == ref


@pytest.mark.parametrize("encoding", ["cdr", "ros1"])
def test_packed_marker_arrays_are_rosbags_bytes(encoding: str) -> None:
    """The fast MarkerArray packer against rosbags' serialiser.

    Names and texts of every length modulo 8 put each marker at both 4-aligned offsets
    (modulo 8); markers with and without points, in ``world`` and in a body's frame; the
    same markers again (from the packer's cache) at another stamp; the real scene's markers.
    """
    from mocap.bags import messages as msgs
    from testbed.live.markers import BagScene

    rng = np.random.default_rng(1)
    specs = []
    for k in range(24):
        n_points = (0, 1, 2, 5)[k % 4]
        specs.append(
            msgs.MarkerSpec(
                ns="n" * (k % 9),
                id=k * 7 - 3,
                type=(msgs.MARKER_CUBE, msgs.MARKER_LINE_STRIP, msgs.MARKER_TEXT)[k % 3],
                frame_id=("world", "ardrone1", "a")[k % 3],
                position_m=tuple(rng.normal(size=3).tolist()),
                scale=tuple(rng.uniform(size=3).tolist()),
                rgba=tuple(rng.uniform(size=4).tolist()),
                points=tuple(tuple(p) for p in rng.normal(size=(n_points, 3)).tolist()),
                text="t" * (k % 5),
            )
        )
    s = load_scenario("lab_2drone")
    scene = BagScene(s)
    scene.truth(NAMES, np.array([[-0.6, 0.0, 0.9], [0.6, 0.1, 1.0]]))
    real = scene.due(0.0)
    assert real
    for markers in (specs[:1], specs, specs[5:17], specs[::-1], [], real):
        for stamp in (5, START_NS + 123, START_NS + 10**9 - 1):
            ref = msgs.marker_array_bytes(encoding, stamp, markers)
            assert msgs.marker_array_packed(encoding, stamp, markers) == ref
