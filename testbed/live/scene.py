"""The lab's 3-D scene as plain data: pure functions from a scenario and a state to entities.

One scene for every viewer: the live Foxglove server (:mod:`testbed.live.server`, as
``foxglove.SceneUpdate``) and the bags (:mod:`testbed.live.markers`, as
``visualization_msgs/MarkerArray`` and ``tf2_msgs/TFMessage``) draw the same entities.

All positions are metres in the ENU world frame ``world`` (the mocap's frame, z up); colours
are RGBA in [0, 1]. The static part (:func:`static_entities`) is the capture volume, the
grid's floor lines and its altitude levels, and the field's markers; the moving part
(:func:`dynamic_entities`) is each drone's hull (in its own frame ``<name>``, placed by
``/tf``), its camera's FOV pyramid and its footprint on the floor (coloured by UAV, red where
it overlaps another's), the current waypoints and the flown paths.

The footprint is the paper's: a UAV at altitude ``h`` sees the floor rectangle of half-sizes
``h tan(theta_1)`` by ``h tan(theta_2)`` centred below it (the camera points down).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from scenarios import Scenario

FloatArray = NDArray[np.float64]
Rgba = tuple[float, float, float, float]
WORLD_FRAME = "world"
# A colour per UAV (Okabe-Ito, readable by colour-blind viewers), in the scenario's order.
UAV_COLOURS: tuple[Rgba, ...] = (
    (0.0, 0.45, 0.70, 1.0),
    (0.90, 0.62, 0.0, 1.0),
    (0.0, 0.62, 0.45, 1.0),
    (0.80, 0.47, 0.65, 1.0),
    (0.34, 0.71, 0.91, 1.0),
    (0.84, 0.37, 0.0, 1.0),
)
OVERLAP_COLOUR: Rgba = (0.85, 0.1, 0.1, 0.55)
FOOTPRINT_ALPHA = 0.35
MARKER_COLOUR: Rgba = (0.05, 0.05, 0.05, 1.0)
GRID_COLOUR: Rgba = (0.6, 0.6, 0.6, 1.0)
LEVEL_COLOUR: Rgba = (0.6, 0.6, 0.9, 0.35)
VOLUME_COLOUR: Rgba = (0.2, 0.8, 0.2, 1.0)
# Field markers: 60 % of a cell, 2 mm thick (as the PyBullet scene's).
MARKER_FRACTION = 0.6
MARKER_THICKNESS_M = 0.002
# Points kept per flown path (older ones are dropped: a long trial stays light to draw), and
# the distance a drone moves before its path gets a new point (hovering adds none).
PATH_POINTS = 600
PATH_STEP_M = 0.03


@dataclass(frozen=True)
class Line:
    """A polyline: ``points`` (k, 3) metres; ``closed`` joins the last point to the first."""

    points: FloatArray
    colour: Rgba
    thickness_m: float = 0.01
    closed: bool = False


@dataclass(frozen=True)
class Segments:
    """Separate line segments: ``points`` (2k, 3) metres, each pair one segment."""

    points: FloatArray
    colour: Rgba
    thickness_m: float = 0.005


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: ``centre`` (3,) and ``size`` (3,) metres in the entity's frame."""

    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    colour: Rgba


@dataclass(frozen=True)
class Triangles:
    """A filled triangle list: ``points`` (3k, 3) metres."""

    points: FloatArray
    colour: Rgba


@dataclass(frozen=True)
class Entity:
    """One named thing in the scene, in ``frame_id``.

    Attributes:
        id: unique and stable over the run (a later entity of the same id replaces it).
        frame_id: the frame its coordinates are in (``world`` or a body's name).
        lines, segments, boxes, triangles: its primitives.
        label: a short text drawn at ``label_at`` (metres, in ``frame_id``), or "".
    """

    id: str
    frame_id: str = WORLD_FRAME
    lines: tuple[Line, ...] = ()
    segments: tuple[Segments, ...] = ()
    boxes: tuple[Box, ...] = ()
    triangles: tuple[Triangles, ...] = ()
    label: str = ""
    label_at: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Transform:
    """``parent`` to ``child``: translation (3,) metres and rotation quaternion (x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]


def uav_colour(i: int) -> Rgba:
    """The colour of the ``i``-th UAV of the scenario."""
    return UAV_COLOURS[i % len(UAV_COLOURS)]


def cell_centre_m(s: Scenario, x: int, y: int, level: int) -> tuple[float, float, float]:
    """The centre of cell (x, y) at altitude ``level`` (the grid's convention), metres."""
    g = s.grid
    return (
        g.origin_m[0] + (x + 0.5) * g.cell_size_m,
        g.origin_m[1] + (y + 0.5) * g.cell_size_m,
        (level + 1) * g.level_height_m,
    )


def decision_waypoints(
    s: Scenario, next_state: NDArray[np.int64], uavs: Sequence[str]
) -> dict[str, tuple[float, float, float]]:
    """Each UAV's waypoint after a decision: the centre of its cell in ``next_state``, metres.

    Args:
        s: the scenario (its grid; its UAVs' names when ``uavs`` is empty).
        next_state: the decision's cells, (m, 3) ``(x, y, level)`` or flat (3 m,).
        uavs: the UAVs of the rows, in order (empty: the scenario's first m).
    """
    cells = np.asarray(next_state, dtype=np.int64).reshape(-1, 3).tolist()
    names = list(uavs) or [u.name for u in s.uavs][: len(cells)]
    return {n: cell_centre_m(s, x, y, lv) for n, (x, y, lv) in zip(names, cells, strict=False)}


def _rectangle(x0: float, y0: float, x1: float, y1: float, z: float) -> FloatArray:
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)


def _box_edges(lo: Sequence[float], hi: Sequence[float]) -> FloatArray:
    """The 12 edges of a box as (24, 3) segment end points."""
    bottom = _rectangle(lo[0], lo[1], hi[0], hi[1], lo[2])
    top = _rectangle(lo[0], lo[1], hi[0], hi[1], hi[2])
    pts = []
    for i in range(4):
        j = (i + 1) % 4
        pts += [bottom[i], bottom[j], top[i], top[j], bottom[i], top[i]]
    return np.array(pts, dtype=np.float64)


def static_entities(s: Scenario) -> tuple[Entity, ...]:
    """The parts that never move: capture volume, grid and levels, field markers."""
    vol = s.world.capture_volume
    g = s.grid
    x0, y0 = g.origin_m
    x1, y1 = x0 + g.nx * g.cell_size_m, y0 + g.ny * g.cell_size_m
    grid_pts = []
    for i in range(g.nx + 1):
        x = x0 + i * g.cell_size_m
        grid_pts += [(x, y0, 0.0), (x, y1, 0.0)]
    for j in range(g.ny + 1):
        y = y0 + j * g.cell_size_m
        grid_pts += [(x0, y, 0.0), (x1, y, 0.0)]
    levels = tuple(
        Line(_rectangle(x0, y0, x1, y1, (k + 1) * g.level_height_m), LEVEL_COLOUR, 0.005, True)
        for k in range(g.nz)
    )
    side = MARKER_FRACTION * g.cell_size_m
    markers = tuple(
        Box(
            (*cell_centre_m(s, cx, cy, 0)[:2], MARKER_THICKNESS_M / 2),
            (side, side, MARKER_THICKNESS_M),
            MARKER_COLOUR,
        )
        for cx, cy in s.field_cells()
    )
    return (
        Entity(
            "capture_volume",
            segments=(Segments(_box_edges(vol.min_m, vol.max_m), VOLUME_COLOUR, 0.01),),
            label="capture volume",
            label_at=(float(vol.min_m[0]), float(vol.min_m[1]), float(vol.max_m[2])),
        ),
        Entity("grid", segments=(Segments(np.array(grid_pts, dtype=np.float64), GRID_COLOUR),)),
        Entity("levels", lines=levels),
        Entity("field", boxes=markers),
    )


def footprints_m(s: Scenario, position_m: FloatArray) -> FloatArray:
    """Each UAV's camera footprint on the floor: (n, 4) ``[x_min, y_min, x_max, y_max]``, metres.

    Args:
        s: the scenario (its FOV half-angles).
        position_m: (n, 3) positions; a UAV on or below the floor sees a point.
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    h = np.maximum(p[:, 2], 0.0)
    tx, ty = (math.tan(math.radians(a)) for a in s.fov.half_angle_deg)
    hx, hy = h * tx, h * ty
    return np.stack([p[:, 0] - hx, p[:, 1] - hy, p[:, 0] + hx, p[:, 1] + hy], axis=1)


def overlapping(rects: FloatArray) -> NDArray[np.bool_]:
    """(n,) whether each footprint's area meets another's (edges touching do not count)."""
    r = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
    ix = np.minimum(r[:, None, 2], r[None, :, 2]) - np.maximum(r[:, None, 0], r[None, :, 0])
    iy = np.minimum(r[:, None, 3], r[None, :, 3]) - np.maximum(r[:, None, 1], r[None, :, 1])
    meet = (ix > 1e-9) & (iy > 1e-9)
    np.fill_diagonal(meet, False)
    return np.asarray(meet.any(axis=1))


@dataclass
class Paths:
    """The flown paths: per UAV, positions :data:`PATH_STEP_M` apart (the last :data:`PATH_POINTS`)."""

    points: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)

    def add(self, names: Sequence[str], position_m: FloatArray) -> None:
        """Append one (n, 3) position per UAV of ``names``."""
        for name, p in zip(names, np.asarray(position_m).reshape(-1, 3).tolist(), strict=True):
            pts = self.points.setdefault(name, [])
            if pts and math.dist(pts[-1], p) < PATH_STEP_M:
                continue
            pts.append((p[0], p[1], p[2]))
            if len(pts) > PATH_POINTS:
                del pts[: len(pts) - PATH_POINTS]


def _quad(rect: Sequence[float], z: float) -> FloatArray:
    """Two triangles (6, 3) filling the rectangle ``[x0, y0, x1, y1]`` at height ``z``."""
    x0, y0, x1, y1 = rect
    c = _rectangle(x0, y0, x1, y1, z)
    return np.array([c[0], c[1], c[2], c[0], c[2], c[3]], dtype=np.float64)


def hull_entity(name: str, colour: Rgba, size_m: float, height_m: float) -> Entity:
    """``<name>/hull``: a box ``size_m`` square, ``height_m`` high, in the drone's frame ``name``."""
    return Entity(
        f"{name}/hull",
        frame_id=name,
        boxes=(Box((0.0, 0.0, 0.0), (size_m, size_m, height_m), colour),),
        label=name,
        label_at=(0.0, 0.0, height_m),
    )


def hull_entities(s: Scenario, names: Sequence[str]) -> tuple[Entity, ...]:
    """The hulls of the UAVs ``names`` (coloured by their order in the scenario)."""
    order = {u.name: i for i, u in enumerate(s.uavs)}
    hull, height = s.drone.hull_size_m, s.drone.hull_height_m
    return tuple(
        hull_entity(n, uav_colour(order.get(n, k)), hull, height) for k, n in enumerate(names)
    )


def dynamic_entities(
    s: Scenario,
    names: Sequence[str],
    position_m: FloatArray,
    waypoints_m: dict[str, tuple[float, float, float]] | None = None,
    paths: Paths | None = None,
    *,
    hulls: bool = True,
) -> tuple[Entity, ...]:
    """The moving parts for the UAVs ``names`` at ``position_m`` (n, 3).

    Args:
        s: the scenario (hull size, FOV, UAV order for the colours).
        names: the UAVs drawn, in the rows' order.
        position_m: (n, 3) their positions (true, or estimated when no truth is known).
        waypoints_m: the current waypoint of each UAV (absent: none drawn).
        paths: the flown paths (None: none drawn).
        hulls: whether the hulls are included (a viewer that follows ``/tf`` needs them once).

    Returns:
        Per UAV: ``<name>/hull`` (in frame ``<name>``), ``<name>/fov``, ``<name>/footprint``,
        ``<name>/waypoint`` and ``<name>/path`` (in ``world``).
    """
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    order = {u.name: i for i, u in enumerate(s.uavs)}
    rects = footprints_m(s, p)
    over = overlapping(rects)
    hull, height = s.drone.hull_size_m, s.drone.hull_height_m
    out: list[Entity] = []
    for k, name in enumerate(names):
        colour = uav_colour(order.get(name, k))
        if hulls:
            out.append(hull_entity(name, colour, hull, height))
        rect = rects[k].tolist()
        corners = _rectangle(rect[0], rect[1], rect[2], rect[3], 0.005)
        apex = p[k]
        pyramid = np.array(
            [q for c in corners for q in (apex, c)], dtype=np.float64
        )  # apex to each corner
        fill: Rgba = OVERLAP_COLOUR if over[k] else (*colour[:3], FOOTPRINT_ALPHA)
        out.append(
            Entity(
                f"{name}/fov",
                segments=(Segments(pyramid, colour, 0.005),),
                lines=(Line(corners, colour, 0.01, True),),
            )
        )
        out.append(Entity(f"{name}/footprint", triangles=(Triangles(_quad(rect, 0.004), fill),)))
        wp = (waypoints_m or {}).get(name)
        if wp is not None:
            out.append(Entity(f"{name}/waypoint", boxes=(Box(wp, (0.08, 0.08, 0.08), colour),)))
        pts = None if paths is None else paths.points.get(name)
        if pts is not None and len(pts) >= 2:
            out.append(
                Entity(f"{name}/path", lines=(Line(np.array(pts, dtype=np.float64), colour, 0.01),))
            )
    return tuple(out)


def body_transforms(
    names: Sequence[str],
    position_m: FloatArray,
    quaternion_xyzw: FloatArray,
    suffix: str = "",
) -> tuple[Transform, ...]:
    """``world`` to each body ``<name><suffix>`` (``suffix`` ``""`` true, ``/estimate`` estimated)."""
    p = np.asarray(position_m, dtype=np.float64).reshape(-1, 3).tolist()
    q = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1, 4).tolist()
    return tuple(
        Transform(WORLD_FRAME, f"{n}{suffix}", (pi[0], pi[1], pi[2]), (qi[0], qi[1], qi[2], qi[3]))
        for n, pi, qi in zip(names, p, q, strict=True)
    )


def yaw_quaternions(yaw_rad: FloatArray) -> FloatArray:
    """(n, 4) quaternions (x, y, z, w) of rotations by ``yaw_rad`` (n,) about +z."""
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64).ravel()
    z = np.zeros_like(half)
    return np.stack([z, z, np.sin(half), np.cos(half)], axis=1)
