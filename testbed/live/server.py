"""The live view: a Foxglove WebSocket server streaming a flying run as it happens.

``--live [PORT]`` (``testbed trial``, ``replay``, ``serve``) starts it on localhost (default
port 8765) before the run: open Foxglove, *Open connection*, ``ws://127.0.0.1:PORT``. The
server is foxglove-sdk's (the Foxglove WebSocket protocol, subprotocol ``foxglove.sdk.v1``). Channels:

- ``/scene`` (``foxglove.SceneUpdate``): the scene of :mod:`testbed.live.scene`, at most
  :data:`SCENE_HZ` a wall-clock second, and only what changed: the FOV pyramids, footprints,
  waypoints and the open chunk of each flown path. The static part, the hulls (frame-locked:
  they follow ``/tf``) and every path chunk go out when a viewer subscribes to ``/scene`` and
  every :data:`FULL_SCENE_EVERY_S`;
- ``/tf`` (``foxglove.FrameTransforms``): ``world`` to each body (``<name>``, the true pose
  when the run knows it, else the estimate) and to ``<name>/estimate``, at most
  :data:`PUBLISH_HZ` a second;
- JSON channels, plottable: ``/mocap/<name>`` (x, y, z, capture time), ``/estimate/<name>``
  (x, y, z, yaw, velocity), ``/cmd/<name>`` (the four command axes) and ``/tracking_error``
  (per drone, metres from its current waypoint), each topic's latest value at most
  :data:`PUBLISH_HZ` a second; ``/decision`` (episode, step, reward, coverage, overlap):
  every decision.

Messages are logged at the run's epoch clock (:attr:`LiveView.epoch_ns` plus the run's time).
Nothing is built or encoded for a channel no client subscribes to (``has_sinks``), so an
unwatched live run costs next to nothing.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import time
from collections import deque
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
    SceneEntityDeletion,
    SceneEntityDeletionType,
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
# Wall-clock rates: one burst of everything due (poses, each topic's latest value) at most
# PUBLISH_HZ a second, the scene's changes with every other burst at most.
PUBLISH_HZ = 20.0
SCENE_HZ = 10.0
# The whole scene again (static part, hulls, every path chunk), besides on each subscription.
FULL_SCENE_EVERY_S = 5.0
# Points per path chunk: the open chunk is re-sent while it grows (small), full ones never.
PATH_CHUNK_POINTS = 50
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


class SceneWatchers(foxglove.ServerListener):
    """Counts the subscriptions to ``/scene`` (each one gets the whole scene at the next burst).

    Called on the server's thread; a counter, read by the publishing thread.
    """

    def __init__(self) -> None:
        self.scene_subscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        """A client subscribed to ``channel``: counted when it is ``/scene``."""
        if channel.topic == "/scene":
            self.scene_subscriptions += 1


@dataclass(frozen=True)
class LiveServer:
    """A running Foxglove WebSocket server and the context its channels log into.

    Attributes:
        server: foxglove-sdk's server (``stop()`` ends it).
        context: the private logging context (channels of another server never mix in).
        port: the port it listens on (the one asked, or the one chosen for port 0).
        watchers: the subscriptions to ``/scene`` so far.
    """

    server: Any
    context: Any
    port: int
    watchers: SceneWatchers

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
    watchers = SceneWatchers()
    threads = _threads()
    try:
        server = foxglove.start_server(
            name=name, host=HOST, port=int(port), context=context, server_listener=watchers
        )
    except RuntimeError as exc:
        reason = str(exc).removeprefix("FoxgloveError: ")
        raise InputError(
            f"--live: cannot listen on {HOST}:{port} ({reason}); expected a free port "
            "this user may open (e.g. --live 8766)"
        ) from None
    _batch_scheduling(_threads() - threads)
    return LiveServer(server, context, int(server.port), watchers)


def _threads() -> set[int]:
    """The ids of this process's threads (Linux; empty elsewhere)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _batch_scheduling(tids: set[int]) -> None:
    """The server's threads as ``SCHED_BATCH``: waking them never preempts the run's thread.

    Each message handed over wakes the server's sending thread; Linux runs it on the caller's
    core, and on a busy machine the run would wait its turn again. Batch threads get the
    same share of the CPU, only no wake-up preemption (a viewer's frames a millisecond later).
    """
    policy = getattr(os, "SCHED_BATCH", None)
    if policy is None:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(0))
        except OSError as exc:  # ended meanwhile, or not allowed: the default policy stays
            log.debug("live: thread %d keeps its scheduling (%s)", tid, exc)


# -- scene to Foxglove -------------------------------------------------------------------------
def _colour(c: sc.Rgba) -> Color:
    return Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _points(a: FloatArray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(a).reshape(-1, 3).tolist()]


_IDENTITY = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(w=1.0))


def _pose_at(x: float, y: float, z: float) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(w=1.0))


def to_scene_entity(e: sc.Entity, stamp: Timestamp, frame_locked: bool = False) -> SceneEntity:
    """One :class:`testbed.live.scene.Entity` as a ``foxglove.SceneEntity``.

    ``frame_locked``: the entity follows its frame as ``/tf`` moves it (a hull sent once),
    instead of staying where its frame was at ``stamp``.
    """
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
        frame_locked=frame_locked,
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

    The recorder (:class:`testbed.recorder.Recorder`) hands every call on to it. A call only
    keeps what it was given (no copy: the callers' arrays are fresh each tick); at most
    :data:`PUBLISH_HZ` times a wall-clock second, everything due goes out in one burst: the
    latest value of each plottable topic, every decision since the last burst, ``/tf``, and
    the scene when due. One burst, not a message per call: each hand-off that wakes the
    server's sending thread costs the caller far more than the message (on a busy machine, a
    scheduler switch), so the hand-offs are made few and back to back.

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
        self._static_entities = sc.static_entities(scenario)
        self._static: list[SceneEntity] | None = None  # as messages, built once
        self._hulls: dict[str, SceneEntity] = {}
        self._next_burst = 0.0
        self._next_scene = 0.0
        self._next_full = 0.0
        self._subscriptions_seen = -1
        self._t_s = 0.0
        # Kept as given since the last burst (the latest wins; every decision is sent).
        self._frames: list[FrameBatch] = []
        self._commands: list[tuple[float, Sequence[str], FloatArray]] = []
        self._decisions: list[
            tuple[float, dict[str, int | float], NDArray[np.int64], tuple[str, ...]]
        ] = []
        self._latest_estimate: tuple[float, Estimate] | None = None
        self._truth: tuple[tuple[str, ...], FloatArray, FloatArray] | None = None
        self._estimate: tuple[tuple[str, ...], FloatArray, FloatArray] | None = None
        self._waypoints: dict[str, tuple[float, float, float]] = {}
        self._paths = PathChunks()
        # (channel, message, log time ns) of the burst being built.
        self._batch: list[tuple[Any, Any, int]] = []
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

    def _log_json(self, topic: str, t_s: float, msg: dict[str, Any]) -> None:
        ch = self._channel(topic)
        if ch.has_sinks():  # nothing encoded for a topic nobody plots
            self._batch.append(
                (ch, json.dumps(msg).encode(), self.epoch_ns + round(t_s * NS_PER_S))
            )

    # -- the recorder's calls: kept, published by the next burst ------------------------------
    def frames(self, frames: FrameBatch) -> None:
        """Mocap frames: each body's latest on ``/mocap/<name>``."""
        self._frames.append(frames)

    def estimates(self, t_s: float, est: Estimate) -> None:
        """Filter estimates: ``/estimate/<name>`` and the estimated frames on ``/tf``."""
        self._latest_estimate = (t_s, est)
        self._tick(t_s)

    def ground_truth(
        self, t_s: float, names: Sequence[str], pos: FloatArray, q: FloatArray
    ) -> None:
        """The true poses (n, 3) and (n, 4) quaternions (x, y, z, w) of ``names``."""
        self._truth = (tuple(names), pos, q)
        self._tick(t_s)

    def commands(self, t_s: float, names: Sequence[str], cmd: FloatArray) -> None:
        """Commands (n, 4) in ardrone_autonomy's order: each drone's latest on ``/cmd/<name>``."""
        self._commands.append((t_s, names, cmd))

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
        """A learner step: ``/decision`` (every one); its cells become the waypoints drawn."""
        values = {
            "episode": int(episode),
            "step": int(step),
            "reward": float(reward),
            "coverage": int(coverage),
            "overlap": int(overlap),
        }
        self._decisions.append((float(t_s), values, next_state, tuple(uavs)))

    # -- publishing ---------------------------------------------------------------------------
    def _tick(self, t_s: float) -> None:
        if t_s > self._t_s:
            self._t_s = t_s
        now = self._clock()
        if now >= self._next_burst:
            self._next_burst = now + 1.0 / PUBLISH_HZ
            self._burst(now)

    def _burst(self, now: float) -> None:
        """Everything due, back to back (see the class doc)."""
        self._publish_decisions()
        self._publish_frames()
        self._publish_commands()
        self._publish_estimates()
        self._publish_poses()
        if now >= self._next_scene:
            self._next_scene = now + 1.0 / SCENE_HZ
            self._publish_scene(now)
        # Built first, handed over back to back: the server's thread wakes once per burst.
        batch, self._batch = self._batch, []
        for channel, message, log_time in batch:
            channel.log(message, log_time=log_time)

    def _publish_decisions(self) -> None:
        pending, self._decisions = self._decisions, []
        for t_s, values, next_state, uavs in pending:
            self._waypoints.update(sc.decision_waypoints(self.scenario, next_state, uavs))
            self._log_json("/decision", t_s, values)

    def _publish_frames(self) -> None:
        """Each body's latest frame since the last burst on ``/mocap/<name>``."""
        pending, self._frames = self._frames, []
        done: set[int] = set()
        for frames in reversed(pending):
            rows = frames.body_index.tolist()
            for k in range(len(rows) - 1, -1, -1):
                i = rows[k]
                if i in done:
                    continue
                done.add(i)
                t = float(frames.capture_time_s[k])
                p = frames.position_m[k].tolist()
                self._log_json(
                    f"/mocap/{frames.bodies[i]}", t, {"x": p[0], "y": p[1], "z": p[2], "t_s": t}
                )
            if len(done) == len(frames.bodies):
                break

    def _publish_commands(self) -> None:
        """Each drone's latest command since the last burst on ``/cmd/<name>``."""
        pending, self._commands = self._commands, []
        done: set[str] = set()
        for t_s, names, cmd in reversed(pending):
            if done.issuperset(names):  # older than each of its drones' latest (most calls)
                continue
            rows = np.asarray(cmd).reshape(-1, 4).tolist()
            for n, c in zip(names, rows, strict=True):
                if n in done:
                    continue
                done.add(n)
                self._log_json(
                    f"/cmd/{n}",
                    t_s,
                    {"linear_y": c[0], "linear_x": c[1], "linear_z": c[2], "yaw": c[3]},
                )

    def _publish_estimates(self) -> None:
        """The latest estimates on ``/estimate/<name>``; they place ``<name>/estimate``."""
        latest, self._latest_estimate = self._latest_estimate, None
        if latest is None:
            return
        t_s, est = latest
        valid = np.asarray(est.valid, dtype=bool)
        if not valid.any():
            return
        names = tuple(b for b, ok in zip(est.bodies, valid.tolist(), strict=True) if ok)
        pos = np.asarray(est.position_m)[valid]
        yaw = np.asarray(est.yaw_rad)[valid]
        self._estimate = (names, pos, sc.yaw_quaternions(yaw))
        vel = np.asarray(est.velocity_m_s)[valid]
        for n, p, y, v in zip(names, pos.tolist(), yaw.tolist(), vel.tolist(), strict=True):
            self._log_json(
                f"/estimate/{n}",
                t_s,
                {"x": p[0], "y": p[1], "z": p[2], "yaw": y, "vx": v[0], "vy": v[1], "vz": v[2]},
            )

    def _bodies(self) -> tuple[tuple[str, ...], FloatArray, FloatArray] | None:
        return self._truth if self._truth is not None else self._estimate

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
        self._batch.append((self._tf, to_frame_transforms(tfs, _stamp(ns)), ns))
        self.transforms_sent += 1

    def _publish_scene(self, now: float) -> None:
        """The scene's changes (all of it after a subscription and every FULL_SCENE_EVERY_S)."""
        if not self._scene.has_sinks():
            return
        ns = self._log_ns()
        stamp = _stamp(ns)
        subscriptions = self.live.watchers.scene_subscriptions
        full = now >= self._next_full or subscriptions != self._subscriptions_seen
        if full:
            self._next_full = now + FULL_SCENE_EVERY_S
            self._subscriptions_seen = subscriptions
        entities: list[SceneEntity] = []
        if full:
            if self._static is None:
                self._static = [to_scene_entity(e, stamp) for e in self._static_entities]
            entities += self._static
        bodies = self._bodies()
        if bodies is not None:
            names, pos = bodies[0], bodies[1]
            moving = sc.dynamic_entities(self.scenario, names, pos, self._waypoints, hulls=False)
            entities += [to_scene_entity(e, stamp) for e in moving]
            if full or any(n not in self._hulls for n in names):
                entities += self._hull_messages(names, full)
        colours = self._colours()
        chunks = self._paths.all_chunks() if full else self._paths.changed_chunks()
        entities += [
            to_scene_entity(sc.Entity(cid, lines=(sc.Line(pts, colours(n), 0.01),)), stamp)
            for n, cid, pts in chunks
        ]
        deletions = [
            SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.MatchingId, id=cid)
            for cid in self._paths.dropped()
        ]
        if not entities and not deletions:
            return
        self._batch.append((self._scene, SceneUpdate(deletions=deletions, entities=entities), ns))
        self.scenes_sent += 1

    def _hull_messages(self, names: Sequence[str], full: bool) -> list[SceneEntity]:
        """The hulls (frame-locked, built once): all of ``names`` when ``full``, else new ones."""
        new = [n for n in names if n not in self._hulls]
        for e in sc.hull_entities(self.scenario, new):
            self._hulls[e.frame_id] = to_scene_entity(e, _stamp(self._log_ns()), frame_locked=True)
        return [self._hulls[n] for n in (names if full else new)]

    def _colours(self) -> Any:
        order = {u.name: i for i, u in enumerate(self.scenario.uavs)}
        return lambda n: sc.uav_colour(order.get(n, len(order)))

    def flush(self) -> None:
        """Publish the latest state now, whatever the rates (at the end of a run)."""
        self._next_full = 0.0
        now = self._clock()
        self._next_scene = now
        self._next_burst = now + 1.0 / PUBLISH_HZ
        self._burst(now)


class PathChunks:
    """The flown paths as chunks of at most :data:`PATH_CHUNK_POINTS` points, one entity each.

    Per UAV, a position joins its path once :data:`testbed.live.scene.PATH_STEP_M` from the
    last; the open chunk is re-sent while it grows, a full one once more and never again (its
    entity stays in the viewer), and the oldest chunks are dropped beyond
    :data:`testbed.live.scene.PATH_POINTS` points (their entities deleted). Entity ids
    ``<name>/path/<k>``; each chunk starts where the last one ended.
    """

    def __init__(self) -> None:
        self._open: dict[str, list[tuple[float, float, float]]] = {}
        self._index: dict[str, int] = {}
        self._closed: dict[str, deque[tuple[str, FloatArray]]] = {}
        self._unsent: list[tuple[str, str, FloatArray]] = []  # closed since the last call
        self._changed: set[str] = set()
        self._dropped: list[str] = []

    def add(self, names: Sequence[str], position_m: FloatArray) -> None:
        """Append one (n, 3) position per UAV of ``names`` (metres, ``world``)."""
        for name, p in zip(names, np.asarray(position_m).reshape(-1, 3).tolist(), strict=True):
            pts = self._open.setdefault(name, [])
            if pts and math.dist(pts[-1], p) < sc.PATH_STEP_M:
                continue
            pts.append((p[0], p[1], p[2]))
            self._changed.add(name)
            if len(pts) >= PATH_CHUNK_POINTS:
                self._close(name)

    def _close(self, name: str) -> None:
        pts = self._open[name]
        k = self._index.get(name, 0)
        chunk = (f"{name}/path/{k}", np.array(pts, dtype=np.float64))
        closed = self._closed.setdefault(name, deque())
        closed.append(chunk)
        self._unsent.append((name, *chunk))
        self._index[name] = k + 1
        self._open[name] = [pts[-1]]
        while len(closed) * PATH_CHUNK_POINTS > sc.PATH_POINTS:
            cid = closed.popleft()[0]
            self._dropped.append(cid)
            self._unsent = [c for c in self._unsent if c[1] != cid]

    def _open_chunk(self, name: str) -> tuple[str, str, FloatArray] | None:
        pts = self._open.get(name, [])
        if len(pts) < 2:
            return None
        return name, f"{name}/path/{self._index.get(name, 0)}", np.array(pts, dtype=np.float64)

    def changed_chunks(self) -> list[tuple[str, str, FloatArray]]:
        """(name, entity id, (k, 3) points) of the chunks changed since the last call."""
        out, self._unsent = self._unsent, []
        out += [c for n in sorted(self._changed) if (c := self._open_chunk(n)) is not None]
        self._changed.clear()
        return out

    def all_chunks(self) -> list[tuple[str, str, FloatArray]]:
        """Every chunk kept (for a viewer that just subscribed)."""
        out = [(n, cid, pts) for n, chunks in self._closed.items() for cid, pts in chunks]
        out += [c for n in self._open if (c := self._open_chunk(n)) is not None]
        self._unsent = []
        self._changed.clear()
        return out

    def dropped(self) -> list[str]:
        """The ids of the chunks dropped since the last call (to delete in the viewer)."""
        out, self._dropped = self._dropped, []
        return out
