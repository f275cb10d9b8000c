"""Fuzzing the bag readers (hypothesis, bounded): any bytes as a ROS 1 bag, a ROS 2 bag's
files (metadata.yaml, .mcap, .db3) damaged anywhere, give either what the bag holds or a
one-line :class:`scenarios.InputError`, never another exception."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocap.bags import messages as msgs
from mocap.bags import open_bag, read_recorded
from mocap.bags.bagfile import bag_path, bag_writer
from mocap.bags.rosmsg import POSE_MSGTYPE, frame_to_record
from mocap.frames import Frame
from scenarios import InputError

FUZZ = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)


def _small_bag(folder: Path, fmt: str) -> Path:
    path = bag_path(folder, fmt, "small")  # type: ignore[arg-type]
    with bag_writer(path, fmt, msgs.typestore()) as w:  # type: ignore[arg-type]
        for k in range(30):
            for body in ("ardrone1", "ardrone2"):
                f = Frame(
                    body,
                    k * 0.01,
                    k * 0.01 + 0.004,
                    np.array([0.1 * k, 0.0, 1.0]),
                    np.array([0.0, 0.0, 0.0, 1.0]),
                )
                topic, stamp, message = frame_to_record(f)
                w.write(topic, POSE_MSGTYPE, stamp, message)
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("fuzzbags")
    return {fmt: _small_bag(folder / fmt, fmt) for fmt in ("ros1", "mcap", "sqlite3")}


def _reads_or_one_line(path: Path) -> None:
    try:
        with open_bag(path) as bag:
            rec = read_recorded(bag)
        assert all(len(b.frames) <= 30 for b in rec.bodies)
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).strip(), str(exc)


def _damaged(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(data)
    for where, value in flips:
        out[where % len(out)] = value
    return bytes(out[: cut % (len(out) + 1)] if cut is not None else out)


damage = st.tuples(
    st.lists(st.tuples(st.integers(0, 2**31), st.integers(0, 255)), max_size=6),
    st.none() | st.integers(0, 2**31),
)


@FUZZ
@given(st.binary(max_size=3000))
def test_any_bytes_as_a_ros1_bag(data: bytes) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.bag"
        path.write_bytes(data)
        _reads_or_one_line(path)


@FUZZ
@given(damage)
def test_a_damaged_ros1_bag(bags: dict[str, Path], change: tuple[list, int | None]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "x.bag"
        path.write_bytes(_damaged(bags["ros1"].read_bytes(), *change))
        _reads_or_one_line(path)


@FUZZ
@given(st.sampled_from(["mcap", "sqlite3"]), st.booleans(), damage)
def test_a_damaged_ros2_bag(
    bags: dict[str, Path], fmt: str, metadata: bool, change: tuple[list, int | None]
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bag"
        shutil.copytree(bags[fmt], path)
        target = (
            path / "metadata.yaml"
            if metadata
            else next(p for p in path.iterdir() if p.name != "metadata.yaml")
        )
        target.write_bytes(_damaged(target.read_bytes(), *change))
        _reads_or_one_line(path)


@FUZZ
@given(st.text(max_size=300))
def test_any_text_as_metadata_yaml(bags: dict[str, Path], text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bag"
        shutil.copytree(bags["mcap"], path)
        (path / "metadata.yaml").write_text(text, encoding="utf-8")
        _reads_or_one_line(path)
