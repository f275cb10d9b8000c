"""The bag written by a writer process (mocap.bags.writer_process): the same bag as the in-process
writer, its errors raised in the parent as the in-process writer raises them, and a bag that
stays readable when the recording process is interrupted or killed. Real processes, real bags."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mocap.bags import messages as msgs
from mocap.bags.bagfile import BAG_FORMATS, BagError, BagWriter, bag_path, open_bag
from mocap.bags.rosmsg import POSE_MSGTYPE
from mocap.bags.writer_process import ProcessBagWriter
from mocap.emulator import MocapEmulator, mocap_rng
from mocap.filters import FilterBank
from scenarios import InputError, ScenarioError, load_scenario, with_overrides
from testbed.drone import LabWorld
from testbed.recorder import Recorder, open_recorder

NAMES = ("ardrone1", "ardrone2")


def _contents(path: Path) -> tuple[dict[str, str], list[tuple[str, int, bytes]]]:
    """({topic: type}, every (topic, stamp_ns, raw bytes) in the bag's order)."""
    with open_bag(path) as bag:
        types = {t: i.msgtype for t, i in bag.topics.items()}
        rows = [(m.topic, m.stamp_ns, bytes(m.message)) for m in bag.messages(deserialize=False)]
    return types, rows


def _definitions(path: Path) -> dict[str, tuple[str, str, str]]:
    """{topic: (type, message definition text, digest)} as the bag stores them."""
    with open_bag(path) as bag:
        return {c.topic: (c.msgtype, c.msgdef.data, c.digest) for c in bag._reader.connections}


def _per_topic(rows: list[tuple[str, int, bytes]]) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    for topic, stamp, data in rows:
        out.setdefault(topic, []).append((stamp, data))
    return out


def _inline(scenario):
    return with_overrides(scenario, {"recording.writer": "inline"})


@pytest.mark.parametrize("fmt", BAG_FORMATS)
def test_a_flight_recorded_through_both_writers_gives_the_same_bag(tmp_path, fmt):
    """Two drones flown 0.6 s (physics, mocap, filters, commands), every tick's recorder calls
    made on an inline and a process recorder alike: the same topics, types, stamps and bytes."""
    # One start time for both (recording.start_time: bags that repeat byte for byte).
    scenario = with_overrides(
        load_scenario("lab_2drone"), {"recording.start_time": "2026-05-04T10:00:00Z"}
    )
    assert scenario.recording.writer == "process"  # the default
    emu = MocapEmulator(
        scenario.mocap, NAMES, scenario.world.capture_volume, mocap_rng(scenario.seed)
    )
    bank = FilterBank.from_scenario(scenario, NAMES)
    pads = np.array([[-0.6, 0.0, 0.9], [0.6, 0.0, 0.9]])
    cmd = np.zeros((2, 4))
    with (
        LabWorld.create(scenario, NAMES, initial_positions=pads, airborne=True) as w,
        open_recorder(tmp_path / "inline", _inline(scenario), fmt=fmt) as a,
        open_recorder(tmp_path / "process", scenario, fmt=fmt) as b,
    ):
        assert isinstance(a.writer, BagWriter)
        assert isinstance(b.writer, ProcessBagWriter)
        b.writer.batch_messages = 7  # many batches, most of them ending mid-call
        recs = (a, b)
        for r in recs:
            r.record_request(0.0, NAMES, "takeoff")
        while w.t_s < 0.6:
            t, st = w.t_s, w.state()
            if w.is_tick("mocap"):
                emu.capture(t, st.position_m, st.quaternion_xyzw)
            frames = emu.arrived(t)
            if len(frames):
                bank.update(frames)
            for r in recs:
                r.record_frames(frames)
                r.record_ground_truth(t, st)
            if w.is_tick("control"):
                est = bank.estimate(t)
                cmd[:, 2] = 0.1 * np.sin(5 * t)
                w.send_command(cmd)
                for r in recs:
                    r.record_commands(t, NAMES, cmd)
                    r.record_estimates(t, est)
            w.step()
        for r in recs:
            r.record_decision(
                0.6, 1, np.array([[1, 2, 0], [3, 4, 1]]), np.array([2, 5]),
                np.array([[1, 3, 0], [3, 4, 2]]), 7.5, 11, 1, episode=2, uavs=NAMES,
            )  # fmt: skip
            r.record_request(0.6, NAMES[:1], "land")
        assert a.counts == b.counts
        assert a.path is not None and b.path is not None
        paths = (a.path, b.path)
    (types_a, rows_a), (types_b, rows_b) = (_contents(p) for p in paths)
    assert types_a == types_b
    # The same definitions (the child registers the parent's in an empty typestore).
    defs = _definitions(paths[0])
    assert defs == _definitions(paths[1])
    assert "int32[] joint_state" in defs[msgs.DECISION_TOPIC][1]
    assert {msgs.estimate_topic("ardrone2"), msgs.DECISION_TOPIC} <= set(types_a)
    assert len(rows_a) > 300
    per_a, per_b = _per_topic(rows_a), _per_topic(rows_b)
    assert per_a.keys() == per_b.keys()
    # The resolved scenario differs in the one setting that chose the writer.
    (s_a,), (s_b,) = per_a.pop(msgs.SCENARIO_TOPIC), per_b.pop(msgs.SCENARIO_TOPIC)
    text_a, text_b = (x[1][8:].decode() for x in (s_a, s_b))  # past encapsulation and length
    assert text_a.replace('writer = "inline"', 'writer = "process"') == text_b
    for topic in per_a:
        assert per_a[topic] == per_b[topic], topic


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_direct_calls_write_and_write_raw_match(tmp_path, fmt):
    """``write`` (objects serialised by the parent) and ``write_raw`` through both writers."""
    rng = np.random.default_rng(4)
    calls = []
    for k in range(40):
        calls.append(("raw", msgs.cmd_topic("a"), msgs.TWIST, 10 * k, rng.uniform(-1, 1, 4)))
        if k % 3 == 0:
            calls.append(("obj", "/b/text", msgs.STRING, 10 * k + 1, f"line {k}"))
        if k % 5 == 0:
            q = rng.normal(size=4)
            calls.append(("odo", msgs.ground_truth_topic("a"), msgs.ODOMETRY, 10 * k + 2, q))
    paths = []
    for name, cls in (("inline", BagWriter), ("process", ProcessBagWriter)):
        w = cls(bag_path(tmp_path / name, fmt), fmt, msgs.typestore())
        w.open()
        try:
            for kind, topic, msgtype, stamp, v in calls:
                if kind == "raw":
                    w.write_raw(topic, msgtype, stamp, msgs.twist_bytes(w.encoding, v))
                elif kind == "obj":
                    w.write(topic, msgtype, stamp, msgs.string_msg(v))
                else:
                    m = msgs.odometry_msg("a", stamp, v[:3], v / np.linalg.norm(v), v[1:], v[:3])
                    w.write(topic, msgtype, stamp, m)
            counts = dict(w.counts)
        finally:
            w.close()
        paths.append(w.path)
        assert counts == {msgs.cmd_topic("a"): 40, "/b/text": 14, msgs.ground_truth_topic("a"): 8}
    assert _contents(paths[0]) == _contents(paths[1])


def _error_of(fn):
    with pytest.raises(Exception) as err:
        fn()
    return type(err.value), str(err.value)


def test_bad_paths_and_types_fail_as_the_inline_writer_fails(tmp_path):
    """At open (a file in the way, an existing bag) and at the first message of a bad topic."""
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    (tmp_path / "taken").mkdir()
    for fmt in BAG_FORMATS:
        for path in (bag_path(blocker / "sub", fmt), tmp_path / "taken"):
            errs = [_error_of(cls(path, fmt, msgs.typestore()).open) for cls in (BagWriter, ProcessBagWriter)]  # fmt: skip
            assert errs[0] == errs[1]
            assert errs[0][0] in (NotADirectoryError, FileExistsError, InputError)
    for fmt in ("mcap", "ros1"):  # ROS 2 and ROS 1 check types differently
        errs = []
        for k, cls in enumerate((BagWriter, ProcessBagWriter)):
            w = cls(bag_path(tmp_path / f"t{fmt}{k}", fmt), fmt, msgs.typestore())
            w.open()
            try:
                w.write_raw("/x", msgs.TWIST, 1, msgs.twist_bytes(w.encoding, [0, 0, 0, 0]))
                errs.append(_error_of(lambda w=w: w.write_raw("/y", "foo_msgs/msg/Nope", 2, b"")))
                errs.append(_error_of(lambda w=w: w.write_raw("/x", msgs.EMPTY, 3, b"")))
            finally:
                w.close()
            with open_bag(w.path) as bag:
                assert {t: i.count for t, i in bag.topics.items()} == {"/x": 1}
        assert errs[:2] == errs[2:]
        assert errs[1] == (ValueError, f"topic /x carries {msgs.TWIST}, not {msgs.EMPTY}")


FULL_DISK_SCRIPT = """
import resource, sys
from pathlib import Path
from mocap.bags import messages as msgs
from mocap.bags.writer_process import ProcessBagWriter
from mocap.bags.bagfile import BagWriter, bag_path

# Files larger than 64 kB fail (EFBIG), like a full disk; the writer process inherits it.
resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, resource.RLIM_INFINITY))
fmt = sys.argv[2]
for name, cls in (("inline", BagWriter), ("process", ProcessBagWriter)):
    w = cls(bag_path(Path(sys.argv[1]) / name, fmt), fmt, msgs.typestore())
    w.open()
    try:
        for k in range(4000):
            w.write(msgs.SCENARIO_TOPIC, msgs.STRING, k, msgs.string_msg("x" * 400))
        w.close()
        print(name, "no error")
    except Exception as exc:
        print(name, type(exc).__name__, exc)
"""


@pytest.mark.parametrize("fmt", ["mcap"])
def test_a_full_disk_in_the_child_is_raised_in_the_parent(tmp_path, fmt):
    out = subprocess.run(
        [sys.executable, "-c", FULL_DISK_SCRIPT, str(tmp_path), fmt],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    inline, process = out.stdout.splitlines()
    assert inline.startswith("inline OSError") and "File too large" in inline
    assert process.replace("process", "inline", 1) == inline


CHILD_SIGNALS_SCRIPT = """
import os, signal, sys, time
from pathlib import Path
from mocap.bags import messages as msgs
from mocap.bags.writer_process import ProcessBagWriter

def ignored(pid):  # the signals the process ignores, from /proc (bit n - 1 for signal n)
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            mask = int(line.split()[1], 16)
            return {s for s in (signal.SIGINT, signal.SIGTERM) if mask >> (s - 1) & 1}
    return set()


w = ProcessBagWriter(Path(sys.argv[1]) / "bag", "mcap")
w.open()
t0 = time.monotonic()
while ignored(w.pid) != {signal.SIGINT, signal.SIGTERM}:  # its first lines, within ms
    assert time.monotonic() - t0 < 30
    time.sleep(0.001)
data = msgs.twist_bytes("cdr", [0.1, 0.2, 0.3, 0.4])
for k in range(6000):
    w.write_raw("/a/cmd_vel", msgs.TWIST, k, data)
    if k in (1000, 3000):
        w.flush()
        os.kill(w.pid, signal.SIGINT if k == 1000 else signal.SIGTERM)
        time.sleep(0.1)
w.close()
print(w.counts["/a/cmd_vel"])
"""


def test_the_writer_process_ignores_sigint_and_sigterm(tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", CHILD_SIGNALS_SCRIPT, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["6000"]
    with open_bag(tmp_path / "bag") as bag:
        assert bag.topics["/a/cmd_vel"].count == 6000


KILLED_SCRIPT = """
import json, sys, time
from pathlib import Path
import numpy as np
from scenarios import load_scenario
from mocap.bags.writer_process import FLUSH_AFTER_S
from testbed.recorder import open_recorder

with open_recorder(Path(sys.argv[1]), load_scenario("lab_2drone"), fmt=sys.argv[2]) as rec:
    k = 0
    while True:
        rec.record_commands(k / 48, ("ardrone1", "ardrone2"), np.full((2, 4), 0.1))
        k += 1
        if k == 3000:
            # Fewer than a batch since the last hand-over: the next call after
            # FLUSH_AFTER_S hands them over anyway.
            time.sleep(FLUSH_AFTER_S + 0.1)
        if k == 3001:
            print(json.dumps(rec.counts), flush=True)
        if k > 3000:
            time.sleep(0.0005)
"""


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_a_killed_recorder_leaves_a_readable_bag(tmp_path, fmt):
    """SIGKILL to the recording process: the writer process sees the end of the connection
    and closes the bag, which holds everything handed over before the kill, the messages of
    a batch not yet full included once FLUSH_AFTER_S has passed."""
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_SCRIPT, str(tmp_path), fmt],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        handed = json.loads(proc.stdout.readline())
        proc.kill()
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert handed[msgs.cmd_topic("ardrone1")] == 3001
    path = bag_path(tmp_path, fmt)
    deadline = time.monotonic() + 60
    while True:  # the orphaned writer process closes the bag shortly after the kill
        try:
            with open_bag(path) as bag:
                counts = {t: i.count for t, i in bag.topics.items()}
                n = sum(1 for _ in bag.messages())
            break
        except BagError:  # not created yet (the child imports first), or not closed yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    assert counts[msgs.cmd_topic("ardrone1")] >= 3001
    assert counts[msgs.cmd_topic("ardrone2")] >= 3001
    assert n == sum(counts.values())


def test_the_writer_is_chosen_in_the_scenario_and_validated(tmp_path):
    scenario = load_scenario("lab_2drone")
    with pytest.raises(ScenarioError, match="recording.writer"):
        with_overrides(scenario, {"recording.writer": "thread"})
    with open_recorder(tmp_path, _inline(scenario)) as rec:
        assert isinstance(rec.writer, BagWriter)
        rec.record_frames  # noqa: B018 (the recorder is usable either way)
    assert Recorder(None, scenario.recording).counts == {}
    with open_bag(rec.path) as bag:
        (s,) = list(bag.messages([msgs.SCENARIO_TOPIC]))
    assert 'writer = "inline"' in s.message.data
    assert POSE_MSGTYPE not in {i.msgtype for i in bag.topics.values()}


def test_a_signal_during_a_hand_over_takes_effect_after_it():
    """A signal inside ``signals_deferred`` (as during a batch's send) raises at its end,
    through the handler in place before, which is back afterwards."""
    import signal

    from scenarios.stop_signals import signals_deferred

    seen = []

    def handler(signum, _frame):
        seen.append(signum)
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGINT, handler)
    try:
        with pytest.raises(KeyboardInterrupt), signals_deferred():
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)  # the same interruption, noted once
            with signals_deferred():  # nested: no-op
                pass
            seen.append("finished")
        assert seen == ["finished", signal.SIGINT]
        assert signal.getsignal(signal.SIGINT) is handler
        assert signal.getsignal(signal.SIGTERM) is not None
        with signals_deferred():
            pass  # nothing noted: nothing raised
    finally:
        signal.signal(signal.SIGINT, before)
