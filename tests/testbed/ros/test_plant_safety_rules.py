"""The ROS plant's safety rules as decisions (no ROS needed): silence -> hover then land,
low battery -> land, geofence -> land, an unanswered take-off -> abort; each fires once."""

from __future__ import annotations

import math

import numpy as np

from scenarios import load_scenario
from testbed.drone import Mode
from testbed.ros.safety import SafetyMonitor, SafetyRules

S = load_scenario("lab_2drone")
NAMES = ("ardrone1", "ardrone2")
TOPICS = ("/vrpn_client_node/ardrone1/pose", "/vrpn_client_node/ardrone2/pose")
FLYING = np.array([int(Mode.FLYING)] * 2, np.int8)
INSIDE = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
FULL = np.array([90.0, 90.0])


def _monitor() -> SafetyMonitor:
    return SafetyMonitor(SafetyRules.from_scenario(S), NAMES, TOPICS)


def test_a_silent_drone_hovers_for_the_hover_time_then_lands_once() -> None:
    m = _monitor()
    limit, hover = S.trial.mocap_silence_s, S.trial.silence_hover_s
    seen = np.array([10.0, 10.0])
    v = m.check(10.0 + 0.9 * limit, seen, INSIDE, FLYING, FULL)
    assert not v.hold.any() and not v.land.any() and v.stop is None
    t_blind = 10.0 + 1.1 * limit

    def seen1(t: float) -> np.ndarray:
        return np.array([t, 10.0])  # ardrone1 is seen, ardrone2 stays silent

    v = m.check(t_blind, seen1(t_blind), INSIDE, FLYING, FULL)
    np.testing.assert_array_equal(v.hold, [False, True])
    assert not v.land.any() and v.stop is None
    v = m.check(t_blind + 0.9 * hover, seen1(t_blind + 0.9 * hover), INSIDE, FLYING, FULL)
    np.testing.assert_array_equal(v.hold, [False, True])
    assert not v.land.any() and v.stop is None
    v = m.check(t_blind + hover, seen1(t_blind + hover), INSIDE, FLYING, FULL)
    np.testing.assert_array_equal(v.land, [False, True])
    assert v.stop is not None and v.stop.startswith("ardrone2: no mocap pose on " + TOPICS[1])
    v = m.check(t_blind + hover + 0.1, seen1(t_blind + hover + 0.1), INSIDE, FLYING, FULL)
    assert not v.land.any() and v.stop is None  # once
    assert len(m.events) == 1


def test_a_landed_drone_may_be_out_of_view() -> None:
    m = _monitor()
    landed = np.array([int(Mode.LANDED)] * 2, np.int8)
    v = m.check(100.0, np.array([-math.inf, -math.inf]), INSIDE, landed, FULL)
    assert not v.hold.any() and not v.land.any() and v.stop is None


def test_low_battery_and_the_geofence_land_the_drone() -> None:
    m = _monitor()
    low = np.array([90.0, S.trial.battery_land_percent - 1.0])
    v = m.check(1.0, np.array([1.0, 1.0]), INSIDE, FLYING, low)
    np.testing.assert_array_equal(v.land, [False, True])
    assert v.stop is not None and "battery" in v.stop
    m = _monitor()
    out = INSIDE.copy()
    out[0, 0] = S.world.capture_volume.max_m[0] + 0.05
    v = m.check(1.0, np.array([1.0, 1.0]), out, FLYING, FULL)
    np.testing.assert_array_equal(v.land, [True, False])
    assert v.stop is not None and "geofence" in v.stop and v.stop.startswith("ardrone1")


def test_a_take_off_left_unanswered_aborts() -> None:
    m = _monitor()
    wait = S.trial.takeoff_answer_s
    m.takeoff_requested(5.0, np.array([True, True]))
    modes = np.array([int(Mode.TAKING_OFF), int(Mode.LANDED)], np.int8)
    seen = np.array([5.0, 5.0])
    assert m.check(5.0 + 0.9 * wait, seen + 0.9 * wait, INSIDE, modes, FULL).stop is None
    v = m.check(5.0 + 1.1 * wait, seen + 1.1 * wait, INSIDE, modes, FULL)
    assert v.stop is not None and v.stop.startswith("ardrone2: did not answer take-off")
    assert m.check(5.0 + 2 * wait, seen + 2 * wait, INSIDE, modes, FULL).stop is None
