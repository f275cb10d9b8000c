"""The lab world: hover, take-off and landing, watchdog, link, independence, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios import InputError, load_scenario, with_overrides
from testbed.drone import DroneStart, LabWorld, Mode


@pytest.fixture(scope="module")
def lab():
    return load_scenario("lab_2drone")


def _hold(world: LabWorld, seconds: float, cmd: np.ndarray | None = None) -> None:
    """Fly ``cmd`` (zeros = hover) for ``seconds``, sending it at every command tick."""
    command = np.zeros((world.n, 4)) if cmd is None else cmd
    for _ in range(round(seconds * world.clock.physics_hz)):
        if world.is_tick("command"):
            world.send_command(command)
        world.step()


def test_hover_holds_altitude_and_position(lab) -> None:
    start = np.array([[-0.5, 0.0, 0.8], [0.5, 0.0, 1.1]])
    with LabWorld.create(lab, initial_positions=start, airborne=True) as w:
        _hold(w, 3.0)
        s = w.state()
        assert s.modes() == (Mode.HOVERING, Mode.HOVERING)
        np.testing.assert_allclose(s.position_m, start, atol=0.02)
        assert np.abs(s.velocity_m_s).max() < 0.02
        assert not s.crashed.any()
        assert s.position_m.flags.writeable is False


def test_worlds_use_their_own_clients(lab) -> None:
    with LabWorld.create(lab, 1) as a, LabWorld.create(lab, 1) as b:
        assert a.client_id != b.client_id
        assert a.names == ("ardrone1",) and b.n == 1


def test_takeoff_then_land(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0]]) as w:
        assert w.modes() == (Mode.LANDED,)
        z0 = w.state().position_m[0, 2]
        w.takeoff()
        _hold(w, 3.0)
        s = w.state()
        assert s.modes() == (Mode.HOVERING,)
        assert s.position_m[0, 2] == pytest.approx(lab.firmware.takeoff_altitude_m, abs=0.05)
        w.land()
        _hold(w, 3.0)
        s = w.state()
        assert s.modes() == (Mode.LANDED,)
        assert s.position_m[0, 2] == pytest.approx(z0, abs=0.01)
        assert not s.crashed.any()


def test_watchdog_lands_a_silent_drone(lab) -> None:
    with LabWorld.create(lab, 2, airborne=True) as w:
        mask = np.array([True, False])
        for _ in range(round(2.5 * w.clock.physics_hz)):
            if w.is_tick("command"):
                w.send_command(np.zeros((2, 4)), mask=~mask)  # only drone 1 hears the station
            w.step()
        assert w.modes() == (Mode.LANDING, Mode.HOVERING)
        _hold(w, 0.0)
        for _ in range(round(2.0 * w.clock.physics_hz)):
            if w.is_tick("command"):
                w.send_command(np.zeros((2, 4)), mask=~mask)
            w.step()
        assert w.modes() == (Mode.LANDED, Mode.HOVERING)
        assert not w.state().crashed.any()


def test_command_signs_in_enu(lab) -> None:
    """+roll (linear.y) flies left, +pitch (linear.x) forward, +vz up, +yaw counter-clockwise."""
    cases = {0: (1, +1), 1: (0, +1), 2: (2, +1)}
    for col, (axis, sign) in cases.items():
        with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 0.8]], airborne=True) as w:
            cmd = np.zeros((1, 4))
            cmd[0, col] = 0.5
            _hold(w, 0.6, cmd)
            v = w.state().velocity_m_s[0]
            assert np.sign(v[axis]) == sign and abs(v[axis]) > 0.1, (col, v)
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 0.8]], airborne=True) as w:
        _hold(w, 0.5, np.array([[0.0, 0.0, 0.0, 0.5]]))
        assert w.state().yaw_rad[0] > 0.2


def test_drones_are_independent(lab) -> None:
    """A drone's flight does not depend on what another drone in the same world does."""
    start = np.array([[-1.0, 0.0, 0.8], [1.0, 0.0, 0.8]])
    cmd = np.array([[0.3, -0.2, 0.2, 0.4], [0.0, 0.0, 0.0, 0.0]])
    with LabWorld.create(lab, initial_positions=start, airborne=True) as w:
        _hold(w, 1.5, cmd)
        both = w.state()
    with LabWorld.create(lab, ["ardrone1"], initial_positions=start[:1], airborne=True) as w:
        _hold(w, 1.5, cmd[:1])
        alone = w.state()
    np.testing.assert_allclose(both.position_m[0], alone.position_m[0], atol=1e-9)
    np.testing.assert_allclose(both.position_m[1], start[1], atol=0.01)
    assert both.modes() == (Mode.FLYING, Mode.HOVERING)


def _lossy_flight(lab, seed: int) -> np.ndarray:
    s = with_overrides(lab, {"link.loss_prob": 0.4, "link.latency_s": 0.05})
    with LabWorld.create(s, 1, airborne=True, seed=seed) as w:
        traj = []
        for k in range(240):
            if w.is_tick("command"):
                w.send_command(np.array([[np.sin(k / 20.0), 0.0, 0.0, 0.0]]))
            w.step()
            traj.append(w.state().position_m[0].copy())
        assert w.link.lost > 0
        return np.array(traj)


def test_same_seed_same_trajectory(lab) -> None:
    a, b, c = _lossy_flight(lab, 1), _lossy_flight(lab, 1), _lossy_flight(lab, 2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-4


def test_link_latency_delays_the_command(lab) -> None:
    s = with_overrides(lab, {"link.latency_s": 0.1})
    with LabWorld.create(s, 1, airborne=True) as w:
        w.send_command(np.array([[0.0, 0.5, 0.0, 0.0]]))  # sent at tick 0 (a command tick)
        arrived = None
        for _ in range(60):
            w.step()
            if arrived is None and w.state().command[0, 1] != 0.0:
                arrived = w.t_s
        assert arrived == pytest.approx(0.1, abs=1.5 / s.physics.rate_hz)


def test_gust_pushes_a_hovering_drone(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 0.8]], airborne=True) as w:
        w.set_external_force([0.3, 0.0, 0.0])
        _hold(w, 1.0)
        assert w.state().position_m[0, 0] > 0.02
        assert w.state().external_force_n[0, 0] == 0.3


def test_gui_overlay_draws_in_any_client(lab) -> None:
    """The GUI drawings (grid, FOV footprints, targets) run; headless they draw nothing."""
    from testbed.drone import scene

    client = scene.connect(False)
    try:
        overlay = scene.GuiOverlay(client, lab, 2)
        overlay.draw_fov(np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 0.8]]))
        overlay.draw_targets(np.array([[0.0, 0.0, 1.05], [0.3, 0.3, 0.7]]))
        assert len(overlay._target_items) == 4
    finally:
        scene.pb.disconnect(physicsClientId=client)


def test_field_markers_at_the_field_cells(lab) -> None:
    from testbed.drone.scene import cell_centres_m, pb

    with LabWorld.create(lab, 1) as w:
        cells = lab.field_cells()
        # floor, one marker per field cell, the drone
        assert pb.getNumBodies(physicsClientId=w.client_id) == 1 + len(cells) + 1
        markers = np.array(
            [
                pb.getBasePositionAndOrientation(
                    pb.getBodyUniqueId(i, physicsClientId=w.client_id), physicsClientId=w.client_id
                )[0]
                for i in range(1, 1 + len(cells))
            ]
        )
        np.testing.assert_allclose(markers[:, :2], cell_centres_m(lab, cells), atol=1e-9)
        # e.g. cell (4, 5) of lab_2drone: -2.45 + 4.5 * 0.7 = 0.7 m east, -2.45 + 5.5 * 0.7 = 1.4 m north
        assert (4, 5) in cells
        assert np.isclose(markers[:, :2], [0.7, 1.4], atol=1e-9).all(axis=1).any()


def test_reset_pose_places_the_drones(lab) -> None:
    with LabWorld.create(lab, 1, airborne=True) as w:
        w.reset_pose([[0.2, 0.3, 1.0]], yaw_rad=[1.0], velocity_m_s=[[0.5, 0.0, 0.0]])
        s = w.state()
        np.testing.assert_allclose(s.position_m[0], [0.2, 0.3, 1.0])
        assert s.yaw_rad[0] == pytest.approx(1.0)
        assert s.velocity_m_s[0, 0] == pytest.approx(0.5)
        _hold(w, 3.0)  # hover brakes the drift and holds the new altitude
        s = w.state()
        assert abs(s.velocity_m_s[0]).max() < 0.05
        assert s.position_m[0, 2] == pytest.approx(1.0, abs=0.03)


def test_gui_without_a_display_is_a_user_error(lab, monkeypatch) -> None:
    from scenarios import InputError

    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(InputError, match="no X display"):
        LabWorld.create(lab, 1, gui=True)


def test_per_drone_start_states(lab) -> None:
    start = [
        DroneStart((-0.5, 0.2, 1.0), yaw_rad=1.2, velocity_m_s=(0.3, -0.1, 0.0), airborne=True),
        DroneStart((0.5, -0.2, 0.0), yaw_rad=-2.0),  # landed: z raised to stand on the floor
    ]
    with LabWorld.create(lab, start=start) as w:
        s = w.state()
        assert s.modes() == (Mode.HOVERING, Mode.LANDED)
        np.testing.assert_allclose(s.position_m[0], [-0.5, 0.2, 1.0])
        np.testing.assert_allclose(s.position_m[1], [0.5, -0.2, w.airframe.hull_half_height_m])
        np.testing.assert_allclose(s.yaw_rad, [1.2, -2.0], atol=1e-12)
        np.testing.assert_allclose(s.velocity_m_s, [[0.3, -0.1, 0.0], [0.0, 0.0, 0.0]])
        hover = w.airframe.hover_thrust_n(lab.physics.gravity_m_s2)
        np.testing.assert_allclose(w.motor_thrust_n[0], hover)
        np.testing.assert_array_equal(w.motor_thrust_n[1], 0.0)
        _hold(w, 1.0)
        s = w.state()
        assert abs(s.position_m[0, 2] - 1.0) < 0.1  # the hovering one holds its altitude
        np.testing.assert_allclose(
            s.position_m[1], [0.5, -0.2, w.airframe.hull_half_height_m], atol=1e-3
        )


def test_start_states_are_checked(lab) -> None:
    one = [DroneStart((0.0, 0.0, 1.0), airborne=True)]
    with pytest.raises(InputError, match="start: 1 drone states; expected 2"):
        LabWorld.create(lab, 2, start=one)
    with pytest.raises(ValueError, match="not both"):
        LabWorld.create(lab, 1, start=one, airborne=True)
    with pytest.raises(ValueError, match="position_m"):
        DroneStart((0.0, float("nan"), 1.0))
