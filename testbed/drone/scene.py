"""The lab scene in PyBullet: floor, field markers, the drones' bodies, and GUI drawings.

Every call names its own ``physicsClientId``: several worlds may live in one process and none
uses PyBullet's global default client.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from scenarios import InputError, Scenario
from testbed.drone.airframe import Airframe


@contextlib.contextmanager
def _quiet_fds() -> Iterator[None]:
    """Silence file descriptors 1 and 2: pybullet's C code prints its build line on import."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.dup2(null, 2)
        os.close(null)
        yield
    finally:
        # The C library may buffer the line; flush it while the fds still point at /dev/null.
        ctypes.CDLL(None).fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


with _quiet_fds(), contextlib.redirect_stdout(io.StringIO()):
    import pybullet as pb

FloatArray = NDArray[np.float64]

MARKER_FRACTION = 0.6  # a marker covers this fraction of its cell's side
MARKER_THICKNESS_M = 0.002
DRONE_COLOURS = (
    (0.85, 0.2, 0.1, 1.0),
    (0.1, 0.35, 0.85, 1.0),
    (0.1, 0.6, 0.2, 1.0),
    (0.7, 0.5, 0.1, 1.0),
)


def connect(gui: bool) -> int:
    """A new PyBullet client (DIRECT unless ``gui``); returns its id.

    PyBullet's GUI ends the whole process when there is no X display, so that case is refused
    here first, as a user mistake.
    """
    if gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise InputError(
            "--gui: no X display (DISPLAY is not set); expected a desktop session, "
            "or run headless without --gui"
        )
    client = pb.connect(pb.GUI if gui else pb.DIRECT)
    if client < 0:
        raise RuntimeError("PyBullet could not connect (is a GUI already open in this process?)")
    return int(client)


def configure(client: int, physics_hz: int, gravity_m_s2: float) -> None:
    """Reset the client's simulation: gravity, the physics step and one substep per tick."""
    pb.resetSimulation(physicsClientId=client)
    pb.setGravity(0.0, 0.0, -gravity_m_s2, physicsClientId=client)
    pb.setTimeStep(1.0 / physics_hz, physicsClientId=client)
    # One substep per tick: the firmware and link run in lock step with physics.
    pb.setPhysicsEngineParameter(numSubSteps=0, physicsClientId=client)


def add_floor(client: int) -> int:
    """The lab floor: a static plane at z = 0."""
    shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=[4.0, 4.0, 0.001],
        rgbaColor=[0.85, 0.85, 0.8, 1.0],
        physicsClientId=client,
    )
    return int(
        pb.createMultiBody(0.0, shape, visual, basePosition=[0.0, 0.0, 0.0], physicsClientId=client)
    )


def cell_centres_m(s: Scenario, cells: Sequence[tuple[int, int]]) -> FloatArray:
    """Floor centres (k, 2) in metres of grid cells (x, y)."""
    c = np.asarray(cells, dtype=float).reshape(-1, 2)
    return np.asarray(s.grid.origin_m) + (c + 0.5) * s.grid.cell_size_m


def add_field_markers(client: int, s: Scenario) -> list[int]:
    """Black markers on the floor at the field's cells (visual only: they do not collide)."""
    centres = cell_centres_m(s, s.field_cells())
    half = 0.5 * MARKER_FRACTION * s.grid.cell_size_m
    visual = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=[half, half, MARKER_THICKNESS_M],
        rgbaColor=[0.05, 0.05, 0.05, 1.0],
        physicsClientId=client,
    )
    ids = []
    for x, y in centres:
        ids.append(
            int(
                pb.createMultiBody(
                    0.0,
                    -1,
                    visual,
                    basePosition=[float(x), float(y), MARKER_THICKNESS_M],
                    physicsClientId=client,
                )
            )
        )
    return ids


def add_drone(
    client: int, airframe: Airframe, position_m: FloatArray, quaternion_xyzw: FloatArray, index: int
) -> int:
    """One AR.Drone body: a box the size of the indoor hull, with the airframe's mass and inertia."""
    half = [airframe.hull_half_size_m, airframe.hull_half_size_m, airframe.hull_half_height_m]
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=half,
        rgbaColor=list(DRONE_COLOURS[index % len(DRONE_COLOURS)]),
        physicsClientId=client,
    )
    body = int(
        pb.createMultiBody(
            airframe.mass_kg,
            shape,
            visual,
            basePosition=[float(v) for v in position_m],
            baseOrientation=[float(v) for v in quaternion_xyzw],
            physicsClientId=client,
        )
    )
    pb.changeDynamics(
        body,
        -1,
        localInertiaDiagonal=[float(v) for v in airframe.inertia_kg_m2],
        # Drag comes from the airframe model only, not from Bullet's default damping.
        linearDamping=0.0,
        angularDamping=0.0,
        activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
        physicsClientId=client,
    )
    return body


class GuiOverlay:
    """GUI-only drawings: the grid, the capture volume, each drone's FOV footprint, targets."""

    def __init__(self, client: int, s: Scenario, n: int) -> None:
        self.client = client
        self.tan = np.tan(np.radians(np.asarray(s.fov.half_angle_deg)))
        self._fov_items = [[-1] * 4 for _ in range(n)]
        self._target_items: list[int] = []
        g = s.grid
        x0, y0 = g.origin_m
        x1, y1 = x0 + g.nx * g.cell_size_m, y0 + g.ny * g.cell_size_m
        for i in range(g.nx + 1):
            x = x0 + i * g.cell_size_m
            pb.addUserDebugLine(
                [x, y0, 0.003], [x, y1, 0.003], [0.4, 0.4, 0.4], 1.0, physicsClientId=client
            )
        for j in range(g.ny + 1):
            y = y0 + j * g.cell_size_m
            pb.addUserDebugLine(
                [x0, y, 0.003], [x1, y, 0.003], [0.4, 0.4, 0.4], 1.0, physicsClientId=client
            )
        lo = s.world.capture_volume.min_m
        hi = s.world.capture_volume.max_m
        corners = [
            (x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])
        ]
        for a in range(8):
            for b in range(a + 1, 8):
                if sum(corners[a][k] != corners[b][k] for k in range(3)) == 1:  # a box edge
                    pb.addUserDebugLine(
                        list(corners[a]),
                        list(corners[b]),
                        [0.2, 0.6, 0.9],
                        1.0,
                        physicsClientId=client,
                    )
        pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=client)
        pb.resetDebugVisualizerCamera(4.0, 0.0, -60.0, [0.0, 0.0, 0.0], physicsClientId=client)

    def draw_fov(self, position_m: FloatArray) -> None:
        """Each drone's square FOV footprint on the floor from its altitude (level camera)."""
        for i, (x, y, z) in enumerate(position_m):
            hx, hy = max(z, 0.0) * self.tan[0], max(z, 0.0) * self.tan[1]
            corners = [(x - hx, y - hy), (x + hx, y - hy), (x + hx, y + hy), (x - hx, y + hy)]
            for k in range(4):
                a, b = corners[k], corners[(k + 1) % 4]
                self._fov_items[i][k] = pb.addUserDebugLine(
                    [a[0], a[1], 0.004],
                    [b[0], b[1], 0.004],
                    list(DRONE_COLOURS[i % len(DRONE_COLOURS)][:3]),
                    2.0,
                    replaceItemUniqueId=self._fov_items[i][k],
                    physicsClientId=self.client,
                )

    def draw_targets(self, targets_m: FloatArray) -> None:
        """Target points (k, 3) as small crosses."""
        for item in self._target_items:
            pb.removeUserDebugItem(item, physicsClientId=self.client)
        self._target_items = []
        d = 0.08
        for x, y, z in np.asarray(targets_m, dtype=float).reshape(-1, 3):
            for a, b in (((x - d, y, z), (x + d, y, z)), ((x, y - d, z), (x, y + d, z))):
                self._target_items.append(
                    pb.addUserDebugLine(
                        list(a), list(b), [1.0, 0.8, 0.0], 3.0, physicsClientId=self.client
                    )
                )


def tilt_deg(rot: FloatArray) -> FloatArray:
    """Tilt of the body z axis from vertical, degrees, (n,)."""
    return np.degrees(np.arccos(np.clip(rot[:, 2, 2], -1.0, 1.0)))


__all__ = [
    "GuiOverlay",
    "add_drone",
    "add_field_markers",
    "add_floor",
    "configure",
    "connect",
    "pb",
]
