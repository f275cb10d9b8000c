"""Replay applies recorded take-off and land requests: a trial-like flight re-simulates truly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_replay_flight import sense_and_record

from mocap.bags.bagfile import open_bag
from mocap.bags.recorded import read_recorded
from mocap.emulator import MocapEmulator, mocap_rng
from mocap.filters import FilterBank
from scenarios import load_scenario
from testbed.drone import LabWorld, Mode
from testbed.recorder import open_recorder
from testbed.replay.pipeline import resimulate, starts_landed

SCENARIO = load_scenario("lab_2drone")
NAMES = ("ardrone1", "ardrone2")
TAKEOFF_S = (0.0, 0.5)  # per drone: the second one takes off later
LAND_S = 5.5
END_S = 8.5


def _moves(t: float, i: int) -> np.ndarray:
    """Hover, then a few steps (drone column order), then hover before the landing."""
    if t < 2.5 or t >= 4.75:
        return np.zeros(4)
    k = int((t - 2.5) / 0.75) + i
    steps = np.array([[0.3, 0.0, 0.0, 0.0], [0.0, -0.3, 0.2, 0.4], [-0.2, 0.2, -0.2, 0.0]])
    return steps[k % len(steps)]


def fly_trial_like(folder: Path, fmt: str = "mcap") -> Path:
    """From the pads: take-off requests, a few moves, a land request; everything recorded."""
    emu = MocapEmulator(
        SCENARIO.mocap, NAMES, SCENARIO.world.capture_volume, mocap_rng(SCENARIO.seed)
    )
    bank = FilterBank.from_scenario(SCENARIO, NAMES)
    pads = np.array([[-0.6, 0.0], [0.6, 0.0]])
    pending_takeoff = list(TAKEOFF_S)
    landed_sent = False
    with (
        LabWorld.create(SCENARIO, NAMES, initial_positions=pads, geofence=False) as w,
        open_recorder(folder, SCENARIO, fmt=fmt) as rec,
    ):
        while w.t_s < END_S:
            t = w.t_s
            for i, ts in enumerate(pending_takeoff):
                if ts is not None and t >= ts:
                    mask = np.arange(len(NAMES)) == i
                    w.takeoff(mask)
                    rec.record_request(t, (NAMES[i],), "takeoff")
                    pending_takeoff[i] = None
            if not landed_sent and t >= LAND_S:
                w.land()
                rec.record_request(t, NAMES, "land")
                landed_sent = True
            sense_and_record(w, emu, bank, rec)
            if w.is_tick("control") and t >= 1.0 and not landed_sent:
                cmd = np.array([_moves(t, i) for i in range(len(NAMES))])
                w.send_command(cmd)
                rec.record_commands(t, NAMES, cmd)
                rec.record_estimates(t, bank.estimate(t))
            w.step()
        final = w.state()
        assert (final.mode == int(Mode.LANDED)).all(), final.mode
        assert rec.path is not None
        return rec.path


@pytest.fixture(scope="module")
def trial_bag(tmp_path_factory) -> Path:
    return fly_trial_like(tmp_path_factory.mktemp("triallike"))


def test_trial_like_flight_replays_below_a_centimetre(trial_bag):
    with open_bag(trial_bag) as bag:
        rec = read_recorded(bag)
    assert all(starts_landed(b) for b in rec.bodies)
    assert rec.body("ardrone2").requests.kinds == ("takeoff", "land")
    resim = resimulate(SCENARIO, rec)
    assert set(resim) == set(NAMES)
    for name, r in resim.items():
        assert r.reference == "ground_truth"
        # Compared from the first take-off on (stamps on the bag's epoch clock).
        first = min(float(b.requests.t_s[0]) for b in rec.bodies)
        assert r.t_s[0] == pytest.approx(first, abs=1e-6)
        assert np.all(r.rmse_m < 0.01), (name, r.rmse_m)
        # The re-flight really took off and landed: it climbed to take-off altitude and
        # ended on the floor, as recorded.
        z = r.simulated_m[:, 2]
        assert z.max() > 0.8 * SCENARIO.firmware.takeoff_altitude_m
        assert z[-1] < 0.1 and z[0] < 0.1


def test_without_requests_a_trial_like_bag_is_flown_from_the_air(trial_bag):
    """The same bag read with the request topics mapped away: today's behaviour (starts
    hovering at the first command), which cannot follow the landing."""
    from mocap.bags.recorded import TopicMap

    with open_bag(trial_bag) as bag:
        rec = read_recorded(
            bag, TopicMap(takeoff="/none/{body}/t", land="/none/{body}/l", reset="/none/{body}/r")
        )
    assert not any(len(b.requests) for b in rec.bodies)
    resim = resimulate(SCENARIO, rec)
    for r in resim.values():
        assert r.t_s[0] >= 1.0 - 1e-9  # from the first command, not the take-off
        assert r.rmse_m[2] > 0.05  # it never lands
