"""The simulated plant behind the trial's Plant interface (real PyBullet, mocap emulator):
its events fall on the mocap, control and ground-truth ticks, its deadlines on the physics
tick grid, and the flight loop built around it is the one ``FlightLoop.create`` builds."""

from __future__ import annotations

import numpy as np

from scenarios import load_scenario
from testbed.drone import Mode
from testbed.recorder import open_recorder
from testbed.trial.flight import FlightLoop
from testbed.trial.plant import SimPlant

S = load_scenario("lab_2drone")


def test_sim_plant_events_are_the_loops_ticks_and_deadlines_whole_ticks() -> None:
    truths: list[float] = []
    plant = SimPlant.create(S, on_truth=lambda t, _st: truths.append(t))
    try:
        plant.start()
        controls: list[float] = []
        events = 0
        end = plant.deadline_s(0.5)
        while plant.t_s < end:
            t = plant.sense()
            events += 1
            if t is not None:
                controls.append(t)
                plant.arrived()
            plant.advance()
        rate = S.physics.rate_hz
        assert plant.event == round(0.5 * rate)  # the deadline is a whole number of ticks
        d_control = rate // S.controller.rate_hz
        d_mocap = rate // S.mocap.rate_hz
        d_gt = rate // S.recording.ground_truth_hz
        ticks = range(round(0.5 * rate))
        assert controls == [k / rate for k in ticks if k % d_control == 0]
        assert truths == [k / rate for k in ticks if k % d_gt == 0]
        due = [k for k in ticks if k % d_control == 0 or k % d_mocap == 0 or k % d_gt == 0]
        assert events == len(due)  # one event per tick of any loop, none between
        counts = plant.mocap_counts()
        assert counts["captured"] + counts["lost"] + counts["occluded"] == 2 * sum(
            1 for k in ticks if k % d_mocap == 0
        )
        nav = plant.navdata()
        assert (nav.mode == int(Mode.LANDED)).all() and np.isnan(nav.battery_percent).all()
        truth = plant.truth()
        np.testing.assert_array_equal(truth.position_m, plant.positions_m())
        assert plant.figures() == {"plant": "sim"}
    finally:
        plant.close()


def test_the_flight_loop_around_a_sim_plant_flies_as_the_one_create_builds(tmp_path) -> None:
    logs = []
    for build in ("create", "around"):
        with open_recorder(tmp_path / build, S) as rec:
            if build == "create":
                loop = FlightLoop.create(S, rec)
            else:
                on_truth = rec.record_ground_truth if S.recording.ground_truth else None
                loop = FlightLoop.around(S, SimPlant.create(S, on_truth=on_truth), rec)
            with loop:
                loop.takeoff()
                loop.run_for(1.0)
                assert loop.world is loop.plant.world  # type: ignore[attr-defined]
                logs.append(loop.log.arrays())
    for a, b in zip(logs[0], logs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    t, true_m, est_m, _ = logs[0]
    assert len(t) > 0 and np.isfinite(est_m[-1]).all()
    assert true_m[-1, :, 2].min() > 0.5 * S.firmware.takeoff_altitude_m
