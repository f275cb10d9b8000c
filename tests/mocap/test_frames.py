"""FrameBatch's fast constructor builds the same batch as the dataclass constructor."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np

from mocap import FrameBatch, quaternion_from_yaw


def arrays() -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return (
        ("a", "b"),
        np.array([1, 0]),
        np.array([0.5, 0.5]),
        np.array([0.51, 0.52]),
        np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]),
        quaternion_from_yaw(np.array([0.3, -2.0])),
    )


def test_of_arrays_is_the_constructor_without_copies() -> None:
    fields = arrays()
    fast, slow = FrameBatch.of_arrays(*fields), FrameBatch(*fields)
    for f in dataclasses.fields(FrameBatch):
        assert getattr(fast, f.name) is getattr(slow, f.name)  # the same objects, not copies
    assert repr(fast) == repr(slow)
    assert len(fast) == 2 and fast.frames() == slow.frames()
    assert [f.body for f in fast.of_body("a").frames()] == ["a"]
    back = pickle.loads(pickle.dumps(fast))
    assert back.frames() == slow.frames()
    renamed = dataclasses.replace(FrameBatch.of_arrays(*fields), bodies=("c", "d"))
    assert renamed.frames()[0].body == "d"


def test_select_concatenate_and_empty_keep_their_meaning() -> None:
    batch = FrameBatch(*arrays())
    both = FrameBatch.concatenate(batch.bodies, [batch, FrameBatch.empty(batch.bodies), batch])
    assert len(both) == 4
    np.testing.assert_array_equal(both.body_index, [1, 0, 1, 0])
    picked = both.select(np.array([False, True, True, False]))
    np.testing.assert_array_equal(picked.arrival_time_s, [0.52, 0.51])
    assert picked.frames() == [batch.frames()[1], batch.frames()[0]]
    empty = FrameBatch.empty(["a", "b"])
    assert len(empty) == 0 and empty.bodies == ("a", "b") and empty.position_m.shape == (0, 3)
