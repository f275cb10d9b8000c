"""Only a damaged bag is reported as one; a bug in the project's code is raised as it is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader, AnyReaderError

from mocap.bags import messages as msgs
from mocap.bags.bagfile import CorruptBagError, bag_path, bag_writer, is_damage, open_bag


def _bag(tmp_path: Path, fmt: str, n: int = 3000) -> Path:
    path = bag_path(tmp_path, fmt, stem=f"b_{fmt}")  # type: ignore[arg-type]
    with bag_writer(path, fmt, msgs.typestore()) as bag:  # type: ignore[arg-type]
        for k in range(n):
            bag.write(
                msgs.cmd_topic("d"), msgs.TWIST, k * 1000, msgs.twist_from_command(np.zeros(4))
            )
    return path


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_a_truncated_bag_is_a_corrupt_bag(tmp_path: Path, fmt: str) -> None:
    path = _bag(tmp_path, fmt)
    data = path / f"{path.name}.mcap" if fmt == "mcap" else path
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    with pytest.raises(CorruptBagError, match="truncated or damaged"), open_bag(path):
        pass


class _BugError(Exception):
    """Stands for a mistake in the project's code."""


def test_a_bug_while_opening_is_raised_as_it_is(tmp_path: Path, monkeypatch) -> None:
    path = _bag(tmp_path, "ros1", n=10)

    def buggy_open(self: AnyReader) -> None:
        raise KeyError("a bug of ours")  # a KeyError, but not raised by rosbags

    monkeypatch.setattr(AnyReader, "open", buggy_open)
    with pytest.raises(KeyError, match="a bug of ours") as raised, open_bag(path):
        pass
    assert type(raised.value) is KeyError


@pytest.mark.parametrize("error", [ValueError("bad index"), _BugError("oops")])
def test_a_bug_while_reading_is_raised_as_it_is(tmp_path: Path, error: Exception) -> None:
    path = _bag(tmp_path, "mcap", n=10)

    def buggy_deserialize(raw: bytes, msgtype: str) -> object:
        raise error

    with open_bag(path) as bag:
        bag._reader.deserialize = buggy_deserialize  # type: ignore[method-assign]
        with pytest.raises(type(error)) as raised:
            list(bag.messages())
        assert raised.value is error  # itself, not a CorruptBagError (an InputError, a ValueError)
        assert len(list(bag.messages(deserialize=False))) == 10  # the bag itself is fine


def test_what_counts_as_damage() -> None:
    assert is_damage(AnyReaderError("Bag index looks damaged"))
    try:
        b"\x80".decode()  # raised in the test's own code: not rosbags reading a bag
    except UnicodeDecodeError as exc:
        assert not is_damage(exc)
    try:
        msgs.typestore().deserialize_cdr(b"\x00\x01\x00\x00", msgs.TWIST)  # cut bytes
    except Exception as exc:
        assert is_damage(exc)
    else:
        raise AssertionError("four bytes deserialised as a Twist")
