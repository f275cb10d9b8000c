"""Safety: geofence, flips, hard floor contact, drone collisions; bad parameters refused."""

from __future__ import annotations

import numpy as np
import pytest

from scenarios import ScenarioError, load_scenario, with_overrides
from testbed.drone import LabWorld, Mode, MultiRateClock, RateError
from testbed.drone.scene import pb


@pytest.fixture(scope="module")
def lab():
    return load_scenario("lab_2drone")


def _fly(world: LabWorld, seconds: float, cmd: np.ndarray) -> list:
    events = []
    for _ in range(round(seconds * world.clock.physics_hz)):
        if world.is_tick("command"):
            world.send_command(cmd)
        events.extend(world.step())
    return events


def test_leaving_the_capture_volume_crashes(lab) -> None:
    hi = lab.world.capture_volume.max_m
    with LabWorld.create(lab, 1, initial_positions=[[hi[0] - 0.3, 0.0, 0.8]], airborne=True) as w:
        events = _fly(w, 2.0, np.array([[0.0, 1.0, 0.0, 0.0]]))
        assert len(events) == 1 and "left the capture volume" in events[0].reason
        s = w.state()
        assert s.crashed[0] and s.modes() == (Mode.EMERGENCY,)
        assert "capture volume" in s.crash_reason[0]


def test_geofence_can_be_switched_off(lab) -> None:
    hi = lab.world.capture_volume.max_m
    start = [[hi[0] - 0.3, 0.0, 0.8]]
    with LabWorld.create(lab, 1, initial_positions=start, airborne=True, geofence=False) as w:
        assert _fly(w, 1.5, np.array([[0.0, 1.0, 0.0, 0.0]])) == []


def test_free_fall_hits_the_floor_hard(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 1.5]], airborne=True) as w:
        w.emergency()
        events = _fly(w, 1.0, np.zeros((1, 4)))
        assert len(events) == 1 and "hit the floor" in events[0].reason


def test_gentle_landing_is_not_a_crash(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 0.5]], airborne=True) as w:
        w.land()
        assert _fly(w, 2.0, np.zeros((1, 4))) == []
        assert w.modes() == (Mode.LANDED,)


def test_flip_past_the_limit_crashes(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 1.2]], airborne=True) as w:
        pb.resetBaseVelocity(w.body_ids[0], [0, 0, 0], [25.0, 0, 0], physicsClientId=w.client_id)
        events = _fly(w, 0.3, np.zeros((1, 4)))
        assert events and "flipped" in events[0].reason


def test_drones_colliding_crash_both(lab) -> None:
    start = np.array([[-0.4, 0.0, 0.8], [0.4, 0.0, 0.8]])
    with LabWorld.create(lab, initial_positions=start, airborne=True) as w:
        events = _fly(w, 2.0, np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]))
        assert {e.name for e in events} == {"ardrone1", "ardrone2"}
        assert all("collided with" in e.reason for e in events)
        assert w.state().crashed.all()


def test_crashed_drone_cannot_be_reset(lab) -> None:
    with LabWorld.create(lab, 1, initial_positions=[[0.0, 0.0, 1.5]], airborne=True) as w:
        w.emergency()
        _fly(w, 1.0, np.zeros((1, 4)))
        w.reset()
        w.step(2)
        assert w.modes() == (Mode.EMERGENCY,)


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("drone.mass_kg", -0.4, "drone.mass_kg"),
        ("drone.max_thrust_per_motor_n", 0.5, "does not lift"),
        ("firmware.rate_hz", 120, "does not divide the physics rate"),
        ("link.command_hz", 48, "does not divide the physics rate"),
        ("drone.tilt_tau_s", 0.0, "drone.tilt_tau_s"),
    ],
)
def test_bad_drone_parameters_are_refused(lab, key: str, value: float, words: str) -> None:
    with pytest.raises(ScenarioError) as err:
        with_overrides(lab, {key: value})
    message = str(err.value)
    assert words in message and "\n" not in message


def test_clock_refuses_rates_that_do_not_divide() -> None:
    clock = MultiRateClock(240, {"control": 48, "mocap": 120})
    assert clock.divisor("control") == 5 and clock.dt_s("mocap") == pytest.approx(1 / 120)
    assert [t for t in range(12) if clock.is_tick("mocap", t)] == [0, 2, 4, 6, 8, 10]
    with pytest.raises(RateError, match="50 Hz does not divide the physics rate 240 Hz"):
        MultiRateClock(240, {"control": 50})
    with pytest.raises(RateError, match="expected a positive"):
        clock.with_rate("mocap", 0)
    with pytest.raises(KeyError, match="no loop 'gps'"):
        clock.divisor("gps")
