"""The paced loop: one wake-up per published batch, each tick's messages within one tick
before their time, commands handed to the first tick that started after they arrived.

The loop runs in a subprocess (serve's node is one rospy node per process) on the session
master: the real world, mocap emulator, bridge and recorder, driven by
``serve_node._serve_until`` at real time; the script records what the loop did.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    from mocap import MocapEmulator, mocap_rng
    from scenarios import load_scenario
    from scenarios.streams import Stream
    from testbed.drone import LabWorld
    from testbed.recorder import open_recorder
    from testbed.ros import serve_node as sn
    from testbed.ros.topics import driver_topics, resolve_topic_map

    s = load_scenario("lab_2drone")
    names = [u.name for u in s.uavs]
    topics = driver_topics(resolve_topic_map(s, None), names)
    stats = sn.ServeStats()
    world = LabWorld.create(s, names, seed=s.seed)
    emulator = MocapEmulator(
        s.mocap, names, s.world.capture_volume, mocap_rng(s.seed, Stream.TRIAL_MOCAP)
    )
    bridge = sn.DriverBridge(topics, False, False)
    with open_recorder(Path(sys.argv[1]), s) as rec:
        served = sn._Served(s, world, emulator, bridge, rec, sn.ServeOptions(), stats)
        served.capture_if_due()
        # A take-off that arrived before the pace started (as one sent on the ready
        # parameter): the first tick takes it.
        bridge.inbox.put("takeoff", 0, None)
        pacer = sn._Pacer(1.0, stats, 0.0)
        wakes, published, inbox_after = [], [], []
        wait, tick = pacer.wait, served.tick

        def observed_wait(t_s):  # the simulated time each wake-up waits for
            wakes.append(round(t_s / served.dt))
            wait(t_s)

        def observed_tick(until):
            before = sum(stats.published.values())
            tick(until)
            inbox_after.append(len(bridge.inbox.items))
            if sum(stats.published.values()) > before:
                published.append((world.tick, len(wakes)))

        pacer.wait, served.tick = observed_wait, observed_tick
        sn._serve_until(served, pacer, served.first_tick_at(1.0))
        ticks = world.tick
        served.tick = tick
        # A command stamped after a tick's start waits for a tick that starts after it.
        bridge.inbox.put("land", 0, None)
        late = bridge.inbox.items[0][0]
        served.tick(late - 1e-6)
        kept = len(bridge.inbox.items)
        served.tick(late)
        print(json.dumps({
            "wakes": wakes, "published": published, "ticks": ticks,
            "first_tick_inbox": inbox_after[0], "kept": kept,
            "left": len(bridge.inbox.items),
            "received": dict(stats.received),
        }))
    bridge.shutdown("test done")
    world.close()
    """
)


def test_one_wake_up_per_batch_and_commands_by_arrival(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads(done.stdout.strip().splitlines()[-1])
    assert r["ticks"] == 400  # 1 s at 400 Hz
    wakes, published = r["wakes"], r["published"]
    # Mocap at 100 Hz, navdata at 50 Hz: one wake-up per capture's frames, not per tick.
    assert 90 <= len(wakes) <= 110
    assert len({t for t, _ in published}) > len(wakes)  # batches of two publishing ticks
    for tick, wake in published:
        # Published in the batch of wake-up `wake`, which waited for the time of tick
        # wakes[wake - 1]: the tick's own time or the one before (as a per-tick loop).
        assert wakes[wake - 1] in (tick - 1, tick), (tick, wakes[wake - 1])
    assert r["first_tick_inbox"] == 0  # the take-off went to the first tick
    topic = "/ardrone1/ardrone/takeoff"
    assert r["received"][topic] == 1
    assert r["kept"] == 1 and r["left"] == 0  # the late land: not before its arrival
    assert r["received"]["/ardrone1/ardrone/land"] == 1
