"""The live view: a Foxglove WebSocket server streaming a flying run as it happens.

``--live [PORT]`` (``testbed trial``, ``replay``, ``serve``) starts it on localhost (default
port 8765) before the run: open Foxglove, *Open connection*, ``ws://127.0.0.1:PORT``. The
server is foxglove-sdk's (the Foxglove WebSocket protocol, subprotocol ``foxglove.sdk.v1``). Channels:

- ``/scene`` (``foxglove.SceneUpdate``): the scene of :mod:`testbed.live.scene`, at most
  :data:`SCENE_HZ` a wall-clock second (the static part re-sent every second, so a viewer
  that connects late sees it);
- ``/tf`` (``foxglove.FrameTransforms``): ``world`` to each body (``<name>``, the true pose
  when the run knows it, else the estimate) and to ``<name>/estimate``, at most
  :data:`POSE_HZ` a second (the values below at most :data:`VALUES_HZ` per topic);
- JSON channels, plottable: ``/mocap/<name>`` (x, y, z, capture time), ``/estimate/<name>``
  (x, y, z, yaw, velocity), ``/cmd/<name>`` (the four command axes), ``/decision`` (episode,
  step, reward, coverage, overlap) and ``/tracking_error`` (per drone, metres from its
  current waypoint).

Messages are logged at the run's epoch clock (:attr:`LiveView.epoch_ns` plus the run's time).
Nothing is built while no client subscribes to a channel (``has_sinks``), so an unwatched
live run costs next to nothing.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import foxglove
import numpy as np
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from numpy.typing import NDArray

from mocap.filters import Estimate
from mocap.frames import FrameBatch
from scenarios import InputError, Scenario
from testbed.live import scene as sc

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
DEFAULT_PORT = 8765
HOST = "127.0.0.1"
# Wall-clock rates: the scene is heavy (every primitive), the poses light.
SCENE_HZ = 10.0
POSE_HZ = 30.0
# The plottable values, per topic (the decisions are sent every one: a few a second).
VALUES_HZ = 20.0
STATIC_EVERY_S = 1.0
NS_PER_S = 1_000_000_000
# The plottable JSON channels: topic pattern, schema name, fields (all numbers).
JSON_FIELDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "/mocap/{}": ("testbed.MocapPose", ("x", "y", "z", "t_s")),
    "/estimate/{}": ("testbed.Estimate", ("x", "y", "z", "yaw", "vx", "vy", "vz")),
    "/cmd/{}": ("testbed.Command", ("linear_y", "linear_x", "linear_z", "yaw")),
}
DECISION_FIELDS = ("episode", "step", "reward", "coverage", "overlap")


def add_live(parser: argparse.ArgumentParser) -> None:
    """``--live [PORT]``: stream the run to Foxglove on localhost (default port 8765)."""
    parser.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=DEFAULT_PORT,
        default=None,
        metavar="PORT",
        help=f"stream the run live to Foxglove on ws://{HOST}:PORT (default {DEFAULT_PORT})",
    )


def check_port(port: int) -> None:
    """Refuse a port outside 0..65535 (0: any free port) in one line."""
    if not 0 <= int(port) <= 65535:
        raise InputError(f"--live: port {port}; expected a TCP port in 0..65535")


@dataclass(frozen=True)
class LiveServer:
    """A running Foxglove WebSocket server and the context its channels log into.

    Attributes:
        server: foxglove-sdk's server (``stop()`` ends it).
        context: the private logging context (channels of another server never mix in).
        port: the port it listens on (the one asked, or the one chosen for port 0).
    """

    server: Any
    context: Any
    port: int

    @property
    def url(self) -> str:
        """The address to open in Foxglove."""
        return f"ws://{HOST}:{self.port}"

    def stop(self) -> None:
        """Stop the server (clients are disconnected)."""
        self.server.stop()


def start_live(port: int, name: str = "testbed") -> LiveServer:
    """Start the server on ``HOST:port``.

    Raises:
        InputError: the port is busy, not allowed (a port below 1024 without the right) or
            out of range: one line naming ``--live``, the port and what was expected.
    """
    check_port(port)
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host=HOST, port=int(port), context=context)
    except RuntimeError as exc:
        reason = str(exc).removeprefix("FoxgloveError: ")
        raise InputError(
            f"--live: cannot listen on {HOST}:{port} ({reason}); expected a free port "
            "this user may open (e.g. --live 8766)"
        ) from None
    return LiveServer(server, context, int(server.port))


# -- scene to Foxglove -------------------------------------------------------------------------
def _colour(c: sc.Rgba) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _points(a: FloatArray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(a).reshape(-1, 3).tolist()]


_IDENTITY = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(w=1.0))


def _pose_at(x: float, y: float, z: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(w=1.0))


def to_scene_entity(e: sc.Entity, stamp: Timestamp) -> SceneEntity:
    """One :class:`testbed.live.scene.Entity` as a ``foxglove.SceneEntity``."""
    lines = [
        LinePrimitive(
            type=LinePrimitiveLineType.LineLoop if ln.closed else LinePrimitiveLineType.LineStrip,
            pose=_IDENTITY,
            thickness=ln.thickness_m,
            points=_points(ln.points),
            color=_colour(ln.colour),
        )
        for ln in e.lines
    ] + [
        LinePrimitive(
            type=LinePrimitiveLineType.LineList,
            pose=_IDENTITY,
            thickness=sg.thickness_m,
            points=_points(sg.points),
            color=_colour(sg.colour),
        )
        for sg in e.segments
    ]
    cubes = [
        CubePrimitive(
            pose=_pose_at(*b.centre),
            size=Vector3(x=b.size[0], y=b.size[1], z=b.size[2]),
            color=_colour(b.colour),
        )
        for b in e.boxes
    ]
    triangles = [
        TriangleListPrimitive(pose=_IDENTITY, points=_points(t.points), color=_colour(t.colour))
        for t in e.triangles
    ]
    texts = (
        [
            TextPrimitive(
                pose=_pose_at(*e.label_at),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                text=e.label,
            )
        ]
        if e.label
        else []
    )
    return SceneEntity(
        timestamp=stamp,
        frame_id=e.frame_id,
        id=e.id,
        lines=lines,
        cubes=cubes,
        triangles=triangles,
        texts=texts,
    )


def to_frame_transforms(tfs: Sequence[sc.Transform], stamp: Timestamp) -> FrameTransforms:
    """Transforms as ``foxglove.FrameTransforms``."""
    return FrameTransforms(
        transforms=[
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=t.parent,
                child_frame_id=t.child,
                translation=Vector3(x=t.translation[0], y=t.translation[1], z=t.translation[2]),
                rotation=Quaternion(
                    x=t.rotation_xyzw[0],
                    y=t.rotation_xyzw[1],
                    z=t.rotation_xyzw[2],
                    w=t.rotation_xyzw[3],
                ),
            )
            for t in tfs
        ]
    )


def _stamp(ns: int) -> Timestamp:
    sec, nsec = divmod(int(ns), NS_PER_S)
    return Timestamp(sec, nsec)


class LiveView:
    """What the recorder sees, streamed to a :class:`LiveServer` (see the module doc).

    The recorder (:class:`testbed.recorder.Recorder`) hands every call on to it; it keeps
    the latest true and estimated poses, the waypoints (from the decisions) and the flown
    paths, and publishes at the wall-clock rates :data:`SCENE_HZ` and :data:`POSE_HZ`.

    Args:
        live: the running server.
        scenario: the run's scenario (the scene's static part, FOV, hull, colours).
        epoch_ns: the epoch time of the run's t = 0, integer nanoseconds (log times).
        clock: the wall clock for the rates (seconds; ``time.monotonic``).
    """

    def __init__(
        self,
        live: LiveServer,
        scenario: Scenario,
        epoch_ns: int | None = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.live = live
        self.scenario = scenario
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)
        self._clock = clock
        ctx = live.context
        self._scene = SceneUpdateChannel("/scene", context=ctx)
        self._tf = FrameTransformsChannel("/tf", context=ctx)
        self._json: dict[str, foxglove.Channel] = {}
        self._next_value: dict[str, float] = {}
        self._static = sc.static_entities(scenario)
        self._next_scene = 0.0
        self._next_static = 0.0
        self._next_pose = 0.0
        self._t_s = 0.0
        self._truth: tuple[tuple[str, ...], FloatArray, FloatArray] | None = None
        self._estimate: tuple[tuple[str, ...], FloatArray, FloatArray] | None = None
        self._waypoints: dict[str, tuple[float, float, float]] = {}
        self._paths = sc.Paths()
        self.scenes_sent = 0
        self.transforms_sent = 0
        # Every channel advertised from the start (a viewer lays out its plots at once).
        names = [u.name for u in scenario.uavs]
        for pattern, (schema, fields) in JSON_FIELDS.items():
            for n in names:
                self._add_json(pattern.format(n), schema, fields)
        self._add_json("/decision", "testbed.Decision", DECISION_FIELDS)
        self._add_json("/tracking_error", "testbed.TrackingError", tuple(names))

    def watched(self) -> bool:
        """Whether a viewer subscribes to the scene now."""
        return bool(self._scene.has_sinks())

    def _add_json(self, topic: str, name: str, fields: Sequence[str]) -> None:
        schema = {
            "title": name,
            "type": "object",
            "properties": {f: {"type": "number"} for f in fields},
        }
        self._json[topic] = foxglove.Channel(
            topic,
            message_encoding="json",
            schema=foxglove.Schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            ),
            context=self.live.context,
        )

    def _channel(self, topic: str) -> foxglove.Channel:
        ch = self._json.get(topic)
        if ch is None:  # a body the scenario does not name (a replayed lab bag's)
            ch = self._json[topic] = foxglove.Channel(
                topic, message_encoding="json", context=self.live.context
            )
        return ch

    def _due(self, topic: str) -> bool:
        """Whether ``topic``'s next value is to be sent (at most :data:`VALUES_HZ` a second)."""
        now = self._clock()
        if now < self._next_value.get(topic, 0.0):
            return False
        self._next_value[topic] = now + 1.0 / VALUES_HZ
        return True

    def _log_json(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        ch = self._channel(topic)
        if ch.has_sinks():
            ch.log(msg, log_time=self.epoch_ns + round(t_s * NS_PER_S))

    # -- the recorder's calls ---------------------------------------------------------------
    def frames(self, frames: FrameBatch) -> None:
        """Mocap frames: one ``/mocap/<name>`` message each."""
        for k, i in enumerate(frames.body_index.tolist()):
            topic = f"/mocap/{frames.bodies[i]}"
            if self._due(topic):
                t = float(frames.capture_time_s[k])
                p = np.asarray(frames.position_m[k]).tolist()
                self._log_json(topic, t, {"x": p[0], "y": p[1], "z": p[2], "t_s": t})

    def estimates(self, t_s: float, est: Estimate) -> None:
        """Filter estimates: ``/estimate/<name>`` and the estimated frames on ``/tf``."""
        valid = np.asarray(est.valid, dtype=bool)
        if not valid.any():
            return
        names = tuple(b for b, ok in zip(est.bodies, valid.tolist(), strict=True) if ok)
        pos = np.asarray(est.position_m)[valid]
        yaw = np.asarray(est.yaw_rad)[valid]
        self._estimate = (names, pos, sc.yaw_quaternions(yaw))
        vel = np.asarray(est.velocity_m_s)[valid]
        for n, p, y, v in zip(names, pos.tolist(), yaw.tolist(), vel.tolist(), strict=True):
            if not self._due(f"/estimate/{n}"):
                continue
            self._log_json(
                f"/estimate/{n}",
                t_s,
                {"x": p[0], "y": p[1], "z": p[2], "yaw": y, "vx": v[0], "vy": v[1], "vz": v[2]},
            )
        self._tick(t_s)

    def ground_truth(
        self, t_s: float, names: Sequence[str], pos: FloatArray, q: FloatArray
    ) -> None:
        """The true poses (n, 3) and (n, 4) quaternions (x, y, z, w) of ``names``."""
        # Called every physics tick: kept as given (no copy); used at the publishing rates.
        self._truth = (tuple(names), pos, q)
        self._tick(t_s)

    def commands(self, t_s: float, names: Sequence[str], cmd: FloatArray) -> None:
        """Commands (n, 4) in ardrone_autonomy's order: ``/cmd/<name>``."""
        for n, c in zip(names, np.asarray(cmd).reshape(-1, 4).tolist(), strict=True):
            if not self._due(f"/cmd/{n}"):
                continue
            self._log_json(
                f"/cmd/{n}",
                t_s,
                {"linear_y": c[0], "linear_x": c[1], "linear_z": c[2], "yaw": c[3]},
            )

    def decision(
        self,
        t_s: float,
        episode: int,
        step: int,
        next_state: NDArray[np.int64],
        reward: float,
        coverage: int,
        overlap: int,
        uavs: Sequence[str],
    ) -> None:
        """A learner step: ``/decision``; its cells become the waypoints drawn."""
        cells = np.asarray(next_state, dtype=np.int64).reshape(-1, 3).tolist()
        names = list(uavs) or [u.name for u in self.scenario.uavs][: len(cells)]
        for n, (x, y, lv) in zip(names, cells, strict=False):
            self._waypoints[n] = sc.cell_centre_m(self.scenario, x, y, lv)
        self._log_json(
            "/decision",
            t_s,
            {
                "episode": int(episode),
                "step": int(step),
                "reward": float(reward),
                "coverage": int(coverage),
                "overlap": int(overlap),
            },
        )

    # -- publishing ---------------------------------------------------------------------------
    def _bodies(self) -> tuple[tuple[str, ...], FloatArray, FloatArray] | None:
        return self._truth if self._truth is not None else self._estimate

    def _tick(self, t_s: float) -> None:
        self._t_s = max(self._t_s, float(t_s))
        now = self._clock()
        if now >= self._next_pose:
            self._next_pose = now + 1.0 / POSE_HZ
            self._publish_poses()
        if now >= self._next_scene:
            self._next_scene = now + 1.0 / SCENE_HZ
            self._publish_scene(now)

    def _log_ns(self) -> int:
        return self.epoch_ns + round(self._t_s * NS_PER_S)

    def _publish_poses(self) -> None:
        bodies = self._bodies()
        if bodies is None:
            return
        names, pos, _ = bodies
        self._paths.add(names, pos)
        if self._waypoints:
            err = {
                n: float(np.linalg.norm(p - np.asarray(self._waypoints[n])))
                for n, p in zip(names, pos, strict=True)
                if n in self._waypoints
            }
            self._log_json("/tracking_error", self._t_s, err)
        if not self._tf.has_sinks():
            return
        tfs = list(sc.body_transforms(*bodies))
        if self._estimate is not None:
            tfs += sc.body_transforms(*self._estimate, suffix="/estimate")
        ns = self._log_ns()
        self._tf.log(to_frame_transforms(tfs, _stamp(ns)), log_time=ns)
        self.transforms_sent += 1

    def _publish_scene(self, now: float) -> None:
        if not self._scene.has_sinks():
            return
        bodies = self._bodies()
        entities = (
            ()
            if bodies is None
            else sc.dynamic_entities(
                self.scenario, bodies[0], bodies[1], self._waypoints, self._paths
            )
        )
        if now >= self._next_static:
            self._next_static = now + STATIC_EVERY_S
            entities = self._static + entities
        ns = self._log_ns()
        stamp = _stamp(ns)
        update = SceneUpdate(entities=[to_scene_entity(e, stamp) for e in entities])
        self._scene.log(update, log_time=ns)
        self.scenes_sent += 1

    def flush(self) -> None:
        """Publish the latest state now, whatever the rates (at the end of a run)."""
        self._next_static = 0.0
        self._publish_poses()
        self._publish_scene(self._clock())
