"""The scene of :mod:`testbed.live.scene` in a bag: MarkerArray on ``/testbed/scene``.

``visualization_msgs/MarkerArray`` on ``/testbed/scene`` and ``tf2_msgs/TFMessage`` on ``/tf``
(written by :class:`testbed.recorder.Recorder`): RViz and Foxglove show both.

:class:`BagScene` keeps what the recorder saw (true or estimated poses, the waypoints of
the decisions, the flown paths) and says when a scene is due, on the run's clock: the moving
parts every :data:`SCENE_PERIOD_S`, the static parts every :data:`STATIC_PERIOD_S` (a viewer
that seeks into the bag finds them), and each drone's flown path as one more line strip
per :data:`PATH_PERIOD_S` (markers stay until replaced: the path grows without re-sending it).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from mocap.bags import messages as msgs
from mocap.bags.messages import MarkerSpec
from scenarios import Scenario
from testbed.live import scene as sc

FloatArray = NDArray[np.float64]
SCENE_PERIOD_S = 0.2
STATIC_PERIOD_S = 5.0
PATH_PERIOD_S = 1.0
LABEL_HEIGHT_M = 0.12


def _pts(a: FloatArray, close: bool = False) -> tuple[tuple[float, float, float], ...]:
    rows = [(p[0], p[1], p[2]) for p in np.asarray(a).reshape(-1, 3).tolist()]
    if close and rows:
        rows.append(rows[0])
    return tuple(rows)


def entity_markers(e: sc.Entity) -> list[MarkerSpec]:
    """One scene entity as Markers (name space: the entity's id; ids in primitive order)."""
    out: list[MarkerSpec] = []
    origin = (0.0, 0.0, 0.0)

    def add(kind: int, scale: tuple[float, float, float], rgba: sc.Rgba, **kw: object) -> None:
        position = kw.pop("position", origin)
        out.append(MarkerSpec(e.id, len(out), kind, e.frame_id, position, scale, rgba, **kw))  # type: ignore[arg-type]

    for ln in e.lines:
        add(
            msgs.MARKER_LINE_STRIP,
            (ln.thickness_m, 0.0, 0.0),
            ln.colour,
            points=_pts(ln.points, ln.closed),
        )
    for sg in e.segments:
        add(msgs.MARKER_LINE_LIST, (sg.thickness_m, 0.0, 0.0), sg.colour, points=_pts(sg.points))
    if len(e.boxes) == 1:
        b = e.boxes[0]
        add(msgs.MARKER_CUBE, b.size, b.colour, position=b.centre)
    elif e.boxes:  # many alike (the field's markers): one cube list
        b = e.boxes[0]
        add(msgs.MARKER_CUBE_LIST, b.size, b.colour, points=tuple(x.centre for x in e.boxes))
    for tr in e.triangles:
        add(msgs.MARKER_TRIANGLE_LIST, (1.0, 1.0, 1.0), tr.colour, points=_pts(tr.points))
    if e.label:
        add(
            msgs.MARKER_TEXT,
            (0.0, 0.0, LABEL_HEIGHT_M),
            (1.0, 1.0, 1.0, 1.0),
            position=e.label_at,
            text=e.label,
        )
    return out


class BagScene:
    """The scene's state over a recording, and the markers due at each time (see the module doc).

    Args:
        scenario: the run's scenario.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._static = [m for e in sc.static_entities(scenario) for m in entity_markers(e)]
        self._bodies: tuple[tuple[str, ...], FloatArray] | None = None
        self._truth = False
        self._waypoints: dict[str, tuple[float, float, float]] = {}
        self._next_s = -np.inf
        self._next_static_s = -np.inf
        self._next_path_s = -np.inf
        self._pending: dict[str, list[tuple[float, float, float]]] = {}
        self._chunks: dict[str, int] = {}
        self._hulls: dict[str, list[MarkerSpec]] = {}

    @property
    def follows_truth(self) -> bool:
        """Whether a true pose was given: the estimates no longer place the scene."""
        return self._truth

    def truth(self, names: Sequence[str], position_m: FloatArray) -> None:
        """The true positions (n, 3) of ``names``: the scene follows them from now on."""
        self._bodies = (tuple(names), np.asarray(position_m, dtype=np.float64))
        self._truth = True

    def estimate(self, names: Sequence[str], position_m: FloatArray) -> None:
        """The estimated positions: the scene follows them while no truth is known."""
        if not self._truth:
            self._bodies = (tuple(names), np.asarray(position_m, dtype=np.float64))

    def decision(self, next_state: NDArray[np.int64], uavs: Sequence[str]) -> None:
        """A decision's cells reached: the waypoints drawn."""
        self._waypoints.update(sc.decision_waypoints(self.scenario, next_state, uavs))

    def due(self, t_s: float) -> list[MarkerSpec] | None:
        """The markers to write at ``t_s`` (seconds of the run), or None when none is due."""
        if t_s < self._next_s or self._bodies is None:
            return None
        self._next_s = t_s + SCENE_PERIOD_S
        names, pos = self._bodies
        out: list[MarkerSpec] = []
        if t_s >= self._next_static_s:
            self._next_static_s = t_s + STATIC_PERIOD_S
            out += self._static
        moving = sc.dynamic_entities(self.scenario, names, pos, self._waypoints, hulls=False)
        for k, name in enumerate(names):  # each drone's hull (built once), then its markers
            out += self._hull(name, k)
            for e in moving:
                if e.id.rsplit("/", 1)[0] == name:
                    out += entity_markers(e)
        for n, p in zip(names, pos.tolist(), strict=True):
            self._pending.setdefault(n, []).append((p[0], p[1], p[2]))
        if t_s >= self._next_path_s:
            self._next_path_s = t_s + PATH_PERIOD_S
            out += self._path_chunks()
        return out

    def _hull(self, name: str, k: int) -> list[MarkerSpec]:
        """The hull markers of ``name``, the ``k``-th body drawn (its own frame: never change)."""
        markers = self._hulls.get(name)
        if markers is None:
            order = {u.name: i for i, u in enumerate(self.scenario.uavs)}
            d = self.scenario.drone
            colour = sc.uav_colour(order.get(name, k))
            hull = sc.hull_entity(name, colour, d.hull_size_m, d.hull_height_m)
            markers = self._hulls[name] = entity_markers(hull)
        return markers

    def _path_chunks(self) -> list[MarkerSpec]:
        """Each drone's path since the last chunk, as one more line strip (a new id)."""
        order = {u.name: i for i, u in enumerate(self.scenario.uavs)}
        out = []
        for k, (n, pts) in enumerate(self._pending.items()):
            if len(pts) >= 2:
                chunk = self._chunks.get(n, 0)
                self._chunks[n] = chunk + 1
                colour = sc.uav_colour(order.get(n, k))
                out.append(
                    MarkerSpec(
                        f"{n}/path",
                        chunk,
                        msgs.MARKER_LINE_STRIP,
                        sc.WORLD_FRAME,
                        (0.0, 0.0, 0.0),
                        (0.01, 0.0, 0.0),
                        colour,
                        tuple(pts),
                    )
                )
                self._pending[n] = [pts[-1]]  # the next chunk starts where this one ends
        return out
