"""The random-stream registry: ids unique and unchanged, generators as the formula says."""

from __future__ import annotations

import numpy as np

from mocap import mocap_rng
from scenarios.streams import Stream, rng, seed_of


def test_ids_are_unique_and_keep_their_values() -> None:
    # Every seeded result (bags, trials, learning curves) depends on these: they never change.
    assert {s.name: int(s) for s in Stream} == {
        "LINK": 3001,
        "TUNE_MOCAP": 5001,
        "TRIAL_MOCAP": 7001,
        "TRIAL_STARTS": 7002,
        "CE_SHARED": 0xCE0,
        "BASELINE": 0xBA5E,
        "TRAIN": 0x57A7,
        "EVALUATE": 0xE7A1,
        "MOCAP": 0x6D6F636170,
    }
    assert len({int(s) for s in Stream}) == len(Stream)


def test_rng_and_seed_of_are_the_seed_sequence_of_seed_stream_more() -> None:
    want = np.random.default_rng(np.random.SeedSequence([7, 0x57A7, 3])).random(5)
    np.testing.assert_array_equal(rng(7, Stream.TRAIN, 3).random(5), want)
    assert seed_of(7, Stream.BASELINE, 1) == int(
        np.random.SeedSequence([7, 0xBA5E, 1]).generate_state(1)[0]
    )
    mocap = np.random.default_rng(np.random.SeedSequence([7, 0x6D6F636170, 5001])).random(3)
    np.testing.assert_array_equal(mocap_rng(7, Stream.TUNE_MOCAP).random(3), mocap)


def test_streams_of_one_seed_differ() -> None:
    draws = {s: rng(1, s).random() for s in Stream}
    assert len(set(draws.values())) == len(Stream)
    assert rng(1, Stream.TRAIN, 0).random() != rng(1, Stream.TRAIN, 1).random()
