"""A full disk ends a run as ``rosbag record --min-space`` does: recording stops while there is
room left, the bag is closed readable, the summary says failed with reason "disk full", exit
1, one line on stderr, no traceback. On a real 3 MB tmpfs (needs root to mount; skipped else)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from mocap.bags import DiskFullError, open_bag
from mocap.bags.bagfile import SpaceGuard

TESTBED = str(Path(sys.executable).with_name("testbed"))


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    """A real 3 MB file system (tmpfs), unmounted afterwards."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a 3 MB tmpfs needs root")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _scenario(folder: Path, fmt: str, writer: str) -> Path:
    path = folder / f"small_{fmt}.toml"
    path.write_text(
        'extends = "lab_2drone"\nname = "small"\n[trial]\ntrain_episodes = 30\n'
        f'[recording]\nbag_format = "{fmt}"\nwriter = "{writer}"\n'
    )
    return path


@pytest.mark.parametrize(
    ("fmt", "writer"), [("mcap", "process"), ("ros1", "inline"), ("sqlite3", "process")]
)
def test_trial_on_a_full_disk_fails_cleanly(
    tmp_path: Path, small_fs: Path, fmt: str, writer: str
) -> None:
    out = small_fs / "o"
    argv = [TESTBED, "trial", str(_scenario(tmp_path, fmt, writer)), "--episodes", "3"]
    done = subprocess.run(
        [*argv, "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == ["testbed trial: failed: disk full"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["reason"] == "disk full"
    assert "MiB left" in summary["disk_full"]
    assert summary["goal_reached"] is False
    # What was learned is kept; no half-written file is left behind.
    assert (out / "policy_after_trial.npz").is_file()
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]
    bag = out / summary["bag"]
    if fmt == "mcap":
        assert (bag / "metadata.yaml").is_file()
    with open_bag(bag) as reader:  # closed readable, indexed
        assert reader.message_count > 100
        assert "/testbed/scenario" in reader.topics


def test_space_guard_refuses_below_its_reserve(tmp_path: Path) -> None:
    guard = SpaceGuard(tmp_path, check_every_bytes=10)
    guard.check()  # the test folder has more than the default reserve
    greedy = SpaceGuard(tmp_path, min_space_bytes=guard.free_bytes() * 4, check_every_bytes=10)
    greedy.wrote(5)  # below check_every_bytes: not looked at yet
    with pytest.raises(DiskFullError, match="disk full") as info:
        greedy.wrote(5)
    assert info.value.errno == 28
