"""``--live``: a Foxglove WebSocket server streaming a trial, and its scene.

A real trial in a subprocess with ``--live PORT``; a client speaking the Foxglove protocol
(``websockets``, subprotocol ``foxglove.websocket.v1``) connects, reads the server's
advertisements, subscribes to ``/scene`` and ``/tf`` and receives their messages. A busy port
is refused in one line (exit 2) before any run folder is made.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from mocap.frames import Frame, FrameBatch
from scenarios import load_scenario, with_overrides
from testbed.cli import main
from testbed.drone.world import LabWorld
from testbed.live import scene as sc
from testbed.live.probe import SETTLE_S, UNKNOWN_CHANNEL
from testbed.live.server import PATH_CHUNK_POINTS, LiveView, PathChunks, start_live
from testbed.recorder import open_recorder
from testbed.trial.run import prepare_team

# foxglove-sdk's name for the Foxglove WebSocket protocol (the same messages as
# foxglove.websocket.v1, which older servers speak): a client offers both.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _watch(
    port: int,
    deadline_s: float,
    enough: Callable[[dict[str, list[bytes]]], bool] | None = None,
    topics: tuple[str, ...] = ("/scene", "/tf"),
) -> dict[str, list[bytes]]:
    """Connect (retrying until the server is up), subscribe to ``topics``, collect.

    Until ``enough(got)`` (default :func:`_seen_all`), the deadline, or the server's end.
    """
    enough = enough or _seen_all
    end = time.monotonic() + deadline_s
    while True:
        try:
            ws = await connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)  # type: ignore[arg-type]
            break
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.1)
    got: dict[str, list[bytes]] = {t: [] for t in topics}
    channels: dict[str, dict] = {}
    subs: dict[int, str] = {}
    pending: list[dict] = []
    settled_at = 0.0
    info: dict = {}
    async with ws:
        assert ws.subprotocol in SUBPROTOCOLS
        while time.monotonic() < end and not enough(got):
            now = time.monotonic()
            # Subscribed once the advertisements settle, as the probe does (SETTLE_S).
            if pending and now >= settled_at:
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": pending}))
                pending = []
            wait = settled_at - now if pending else end - now
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, wait))
            except TimeoutError:
                if pending:
                    continue
                break
            except ConnectionClosed:
                break  # the trial ended (its server stops with it)
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                        if ch["topic"] in got:
                            sub_id = len(subs) + 1
                            subs[sub_id] = ch["topic"]
                            pending.append({"id": sub_id, "channelId": ch["id"]})
                    settled_at = time.monotonic() + SETTLE_S
                elif msg["op"] == "status" and UNKNOWN_CHANNEL in msg["message"]:
                    # Subscribed before the server knew the channel: again (as the probe does).
                    cid = int(msg["message"].split(UNKNOWN_CHANNEL)[1])
                    pending += [
                        {"id": i, "channelId": cid}
                        for i, t in subs.items()
                        if channels[t]["id"] == cid
                    ]
                    settled_at = time.monotonic() + SETTLE_S
            elif raw[0] == OP_MESSAGE_DATA:
                sub_id, _log_time = struct.unpack_from("<IQ", raw, 1)
                got[subs[sub_id]].append(bytes(raw[13:]))
    got["_info"] = [json.dumps(info).encode()]
    got["_channels"] = [json.dumps(channels).encode()]
    return got


SCENE_IDS = (b"capture_volume", b"field", b"levels", b"ardrone1/hull", b"ardrone2/footprint")


def _seen_all(got: dict[str, list[bytes]]) -> bool:
    """Every entity of the scene and both kinds of frame on /tf received."""
    scenes = b"".join(got["/scene"])
    tfs = b"".join(got["/tf"])
    return all(e in scenes for e in SCENE_IDS) and b"ardrone1/estimate" in tfs


@pytest.fixture(scope="module")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("policy")
    prepare_team(load_scenario("lab_2drone"), None, out)
    return out / "policy.npz"


def test_a_live_trial_streams_the_scene_and_tf_to_a_foxglove_client(
    policy: Path, tmp_path: Path
) -> None:
    port = _free_port()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "testbed", "trial", "lab_2drone", "--policy", str(policy),
           "--episodes", "1", "--live", str(port), "--out", str(out), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ)
    )
    try:
        got = asyncio.run(_watch(port, 60.0))
    finally:
        # Seen enough: the trial is interrupted (it lands the drones and closes its folder).
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    # Interrupted when it had shown everything; completed if it ended first.
    assert proc.returncode in (0, 130), stderr
    assert f"ws://127.0.0.1:{port}" in stdout
    channels = json.loads(got["_channels"][0])
    assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    for topic in ("/decision", "/tracking_error", "/estimate/ardrone1", "/cmd/ardrone2"):
        assert topic in channels, sorted(channels)
    # Protobuf keeps strings as they are: the entity ids and frame names are in the bytes.
    assert _seen_all(got)
    assert b"world" in got["/tf"][-1] and b"ardrone2" in got["/tf"][-1]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == ("completed" if proc.returncode == 0 else "interrupted")
    assert summary["live"] == f"ws://127.0.0.1:{port}"


@contextlib.contextmanager
def busy_port() -> Iterator[int]:
    """A localhost port another socket listens on, for as long as the block runs."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        yield int(busy.getsockname()[1])


def test_a_busy_port_is_refused_in_one_line_before_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with busy_port() as port:
        out = tmp_path / "run"
        code = main(["trial", "lab_2drone", "--live", str(port), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "--live" in err and str(port) in err
    assert not out.exists()


def test_a_port_out_of_range_is_refused(tmp_path: Path) -> None:
    assert main(["trial", "lab_2drone", "--live", "70000", "--out", str(tmp_path / "r")]) == 2


def test_footprints_grow_with_altitude_and_overlap_only_when_they_meet() -> None:
    s = load_scenario("lab_2drone")
    t = np.tan(np.radians(s.fov.half_angle_deg))
    rect = sc.footprints_m(s, np.array([[1.0, 2.0, 1.5]]))[0]
    np.testing.assert_allclose(
        rect, [1 - 1.5 * t[0], 2 - 1.5 * t[1], 1 + 1.5 * t[0], 2 + 1.5 * t[1]]
    )
    apart = np.array([[0.0, 0.0, 1.0], [2 * t[0] + 0.01, 0.0, 1.0]])
    assert not sc.overlapping(sc.footprints_m(s, apart)).any()
    close = np.array([[0.0, 0.0, 1.0], [2 * t[0] - 0.01, 0.0, 1.0], [5.0, 5.0, 1.0]])
    assert sc.overlapping(sc.footprints_m(s, close)).tolist() == [True, True, False]


def test_the_scene_has_the_lab_and_each_drone() -> None:
    s = load_scenario("lab_2drone")
    static = {e.id: e for e in sc.static_entities(s)}
    assert set(static) == {"capture_volume", "grid", "levels", "field"}
    assert len(static["field"].boxes) == len(s.field_cells())
    assert len(static["levels"].lines) == s.grid.nz
    assert static["capture_volume"].segments[0].points.shape == (24, 3)
    paths = sc.Paths()
    names = [u.name for u in s.uavs]
    pos = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    paths.add(names, pos)
    paths.add(names, pos + 0.1)
    paths.add(names, pos + 0.1001)  # closer than PATH_STEP_M: no new point
    wp = {names[0]: sc.cell_centre_m(s, 0, 0, 0)}
    ents = {e.id: e for e in sc.dynamic_entities(s, names, pos, wp, paths)}
    assert ents[f"{names[0]}/hull"].frame_id == names[0]
    assert f"{names[0]}/waypoint" in ents and f"{names[1]}/waypoint" not in ents
    assert ents[f"{names[1]}/path"].lines[0].points.shape == (2, 3)
    # Both footprints overlap: drawn in the overlap colour.
    assert ents[f"{names[0]}/footprint"].triangles[0].colour == sc.OVERLAP_COLOUR


def test_the_layout_file_shows_the_scene_and_plots_what_is_published() -> None:
    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove_layout.json").read_text())
    panels = layout["configById"]
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "world"
    assert {"/scene", "/testbed/scene", "/tf"} <= set(three_d["topics"])
    plotted = {
        p["value"].split(".")[0]
        for k, v in panels.items()
        if k.startswith("Plot!")
        for p in v["paths"]
    }
    live_topics = {"/tracking_error", "/decision"}
    bag_topics = {"/testbed/decision", "/ardrone1/estimate", "/ardrone1/ground_truth"}
    assert plotted <= live_topics | bag_topics and live_topics <= plotted
    # The mosaic names only configured panels.
    names = json.dumps(layout["layout"])
    assert all(k in names for k in panels)


def test_serve_live_streams_the_served_lab(tmp_path: Path) -> None:
    """``serve --start-master --duration S --live PORT``: a viewer gets the scene and /tf."""
    from testbed.live.probe import watch

    port = _free_port()
    out = tmp_path / "serve"
    argv = [sys.executable, "-m", "testbed", "serve", "lab_2drone", "--start-master",
            "--duration", "3", "--live", str(port), "--out", str(out), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = asyncio.run(watch(port, 60.0))
    finally:
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert f"ws://127.0.0.1:{port}" in stdout
    assert got["messages"].get("/scene", 0) > 0 and got["messages"].get("/tf", 0) > 0
    assert got["messages"].get("/mocap/ardrone1", 0) > 0
    assert json.loads((out / "summary.json").read_text())["live"] == f"ws://127.0.0.1:{port}"


def test_serve_refuses_a_busy_live_port_before_any_master(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with busy_port() as port:
        out = tmp_path / "serve"
        code = main(
            ["serve", "lab_2drone", "--start-master", "--live", str(port), "--out", str(out)]
        )
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--live" in err
    assert not out.exists()


def test_replay_live_streams_a_bag_at_its_pace(tmp_path: Path) -> None:
    """``replay BAG --live PORT`` on a 1 s bag recorded through the recorder: scene and /tf."""
    from testbed.live.probe import watch

    s = with_overrides(load_scenario("lab_2drone"), {"recording.writer": "inline"})
    names = [u.name for u in s.uavs]
    pads = np.array([[-0.6, 0.0, 0.9], [0.6, 0.0, 0.9]])
    with (
        LabWorld.create(s, names, initial_positions=pads, airborne=True) as w,
        open_recorder(tmp_path, s) as rec,
    ):
        while w.t_s < 1.0:
            st = w.state()
            t = st.t_s
            frames = [
                Frame(n, t, t + 0.01, st.position_m[i], st.quaternion_xyzw[i])
                for i, n in enumerate(names)
            ]
            rec.record_frames(FrameBatch.from_frames(tuple(names), frames))
            rec.record_ground_truth(t, st)
            w.step()
        bag = rec.path
    port = _free_port()
    argv = [sys.executable, "-m", "testbed", "replay", str(bag), "--live", str(port),
            "--out", str(tmp_path / "replay"), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = asyncio.run(watch(port, 60.0))
    finally:
        _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert got["messages"].get("/scene", 0) > 0 and got["messages"].get("/tf", 0) > 0
    summary = json.loads((tmp_path / "replay" / "summary.json").read_text())
    assert summary["live_steps"] >= 30


def test_paths_go_out_in_chunks_each_sent_until_full_the_oldest_dropped() -> None:
    chunks = PathChunks()
    step = 2 * sc.PATH_STEP_M
    n_points = sc.PATH_POINTS + 3 * PATH_CHUNK_POINTS
    sent: dict[str, np.ndarray] = {}
    for k in range(n_points):
        chunks.add(["a"], np.array([[k * step, 0.0, 1.0]]))
        chunks.add(["a"], np.array([[k * step + 1e-3, 0.0, 1.0]]))  # closer than a step: kept out
        if k % 7 == 0:
            sent.update({cid: pts for _, cid, pts in chunks.changed_chunks()})
    sent.update({cid: pts for _, cid, pts in chunks.changed_chunks()})
    assert chunks.changed_chunks() == []  # nothing new: nothing re-sent
    # Every point went out once in some chunk, in order; each chunk starts where the last ended.
    order = sorted(sent, key=lambda c: int(c.rsplit("/", 1)[1]))
    xs = np.concatenate([sent[c][:, 0] if i == 0 else sent[c][1:, 0] for i, c in enumerate(order)])
    np.testing.assert_allclose(xs, np.arange(n_points) * step)
    assert all(len(p) <= PATH_CHUNK_POINTS for p in sent.values())
    # The oldest chunks are dropped beyond PATH_POINTS; a new viewer gets the rest.
    dropped = chunks.dropped()
    assert dropped[0] == "a/path/0" and chunks.dropped() == []
    kept = chunks.all_chunks()
    assert {cid for _, cid, _ in kept}.isdisjoint(dropped)
    assert (
        sc.PATH_POINTS - PATH_CHUNK_POINTS
        <= sum(len(p) for _, _, p in kept)
        <= sc.PATH_POINTS + PATH_CHUNK_POINTS
    )


def test_a_new_viewer_gets_the_whole_scene_then_only_what_moves() -> None:
    """A real server and client: the first scene has the static part and the hulls, later
    ones the moving parts only."""
    s = load_scenario("lab_2drone")
    live = start_live(0)
    names = [u.name for u in s.uavs]
    got: dict[str, list[bytes]] = {}
    client = threading.Thread(
        target=lambda: got.update(
            asyncio.run(_watch(live.port, 30.0, lambda g: len(g["/scene"]) >= 4))
        )
    )
    try:
        client.start()
        view = LiveView(live, s)
        deadline = time.monotonic() + 30.0
        t = 0.0
        while client.is_alive() and time.monotonic() < deadline:
            pos = np.array([[0.3 * t, 0.0, 1.0], [0.5, 0.3 * t, 1.2]])
            view.ground_truth(t, names, pos, np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)))
            t += 0.01
            time.sleep(0.002)
        client.join(timeout=30.0)
    finally:
        live.stop()
    scenes = got["/scene"]
    assert len(scenes) >= 4 and got["/tf"]
    first, later = scenes[0], scenes[1:3]
    for entity in (b"capture_volume", b"field", b"ardrone1/hull", b"ardrone2/fov"):
        assert entity in first
    for update in later:
        assert b"capture_volume" not in update and b"/hull" not in update
        assert b"ardrone1/footprint" in update and b"ardrone2/path/0" in update


def test_a_decision_places_each_uavs_waypoint_at_its_cell_centre() -> None:
    s = load_scenario("lab_2drone")
    g = s.grid
    cells = np.array([[0, 0, 0], [2, 1, 1]], dtype=np.int64)
    got = sc.decision_waypoints(s, cells.reshape(-1), ())
    assert list(got) == [u.name for u in s.uavs]
    x, y, z = got[s.uavs[1].name]
    assert (x, y, z) == (
        g.origin_m[0] + 2.5 * g.cell_size_m,
        g.origin_m[1] + 1.5 * g.cell_size_m,
        2 * g.level_height_m,
    )
    assert list(sc.decision_waypoints(s, cells[1:], ("ardrone2",))) == ["ardrone2"]


def test_each_drones_latest_command_goes_out_in_the_next_burst() -> None:
    """Commands kept since the last burst, some calls naming one drone only: a real client on
    ``/cmd/<name>`` gets each drone's latest row, in the drone's order of axes."""
    s = load_scenario("lab_2drone")
    a1, a2 = (u.name for u in s.uavs)
    topics = (f"/cmd/{a1}", f"/cmd/{a2}")
    live = start_live(0)
    got: dict[str, list[bytes]] = {}
    client = threading.Thread(
        target=lambda: got.update(
            asyncio.run(_watch(live.port, 30.0, lambda g: all(g[t] for t in topics), topics))
        )
    )
    try:
        client.start()
        view = LiveView(live, s, clock=lambda: 0.0)  # no burst but the one flushed below
        deadline = time.monotonic() + 30.0
        while not all(view._channel(t).has_sinks() for t in topics):
            assert time.monotonic() < deadline, "the client did not subscribe"
            time.sleep(0.02)
        view.commands(0.1, (a1, a2), np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]]))
        view.commands(0.2, (a1, a2), np.array([[0.9, 0.8, 0.7, 0.6], [0.4, 0.3, 0.2, 0.1]]))
        for k in range(20):  # many calls for the first drone alone since
            view.commands(0.3 + 0.01 * k, (a1,), np.array([[-0.1 * k, 0.0, 0.0, 1.0]]))
        view.flush()
        client.join(timeout=30.0)
    finally:
        live.stop()
    (m1,), (m2,) = (got[t] for t in topics)
    assert json.loads(m1) == {
        "linear_y": -0.1 * 19,
        "linear_x": 0.0,
        "linear_z": 0.0,
        "yaw": 1.0,
    }
    assert json.loads(m2) == {"linear_y": 0.4, "linear_x": 0.3, "linear_z": 0.2, "yaw": 0.1}
