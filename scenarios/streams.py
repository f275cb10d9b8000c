"""The registry of random streams: every seeded generator of the project, derived from one seed.

A run has one seed (the scenario's ``seed``, or ``--seed``). Each consumer of random numbers
draws from its own stream, ``numpy.random.SeedSequence([seed, stream, *more])``, so that
changing one consumer (say, more mocap draws per tick) never shifts another's numbers, and
two consumers never share a stream by accident: their ids are listed once, here.

The values are part of every seeded result (a trial, a learning curve, a recorded bag), so
they never change; a new consumer gets a new id.

Example::

    from scenarios.streams import Stream, rng
    g = rng(scenario.seed, Stream.LINK)              # the command link's losses and delays
    g = rng(scenario.seed, Stream.MOCAP, Stream.TRIAL_MOCAP)   # a trial's mocap emulator
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

__all__ = ["Stream", "rng", "seed_of"]


class Stream(IntEnum):
    """The stream ids, one per consumer of random numbers.

    Attributes:
        LINK: the simulated command link's loss and delay (``testbed.drone`` world).
        MOCAP: the mocap emulator's noise, loss, occlusion and swaps ("mocap" in ASCII);
            followed by a sub-stream telling emulators apart (0, or one of the ``*_MOCAP``).
        TUNE_MOCAP: the mocap sub-stream of the PD tuning flights.
        TRIAL_MOCAP: the mocap sub-stream of a trial's flight.
        TRIAL_STARTS: a trial's random start cells.
        CE_SHARED: the seed all CE-Q agents of a team share (the same joint-action draw).
        BASELINE: each independent-learner baseline agent's own seed (then the agent index).
        TRAIN: the training episodes' start cells (then the first episode's number).
        EVALUATE: the greedy evaluation's start cells.
    """

    LINK = 3001
    TUNE_MOCAP = 5001
    TRIAL_MOCAP = 7001
    TRIAL_STARTS = 7002
    CE_SHARED = 0xCE0
    BASELINE = 0xBA5E
    TRAIN = 0x57A7
    EVALUATE = 0xE7A1
    MOCAP = 0x6D6F636170


def _sequence(seed: int, stream: Stream, more: tuple[int, ...]) -> np.random.SeedSequence:
    """The seed sequence ``[seed, stream, *more]`` (plain ints, as numpy hashes them)."""
    return np.random.SeedSequence([int(seed), int(stream), *(int(m) for m in more)])


def rng(seed: int, stream: Stream, *more: int) -> np.random.Generator:
    """The generator of one stream.

    Args:
        seed: the run's seed (non-negative).
        stream: which consumer draws.
        *more: further non-negative ids telling several draws of one consumer apart (a
            sub-stream, an agent index, an episode number).

    Returns:
        ``numpy.random.default_rng(SeedSequence([seed, stream, *more]))``.
    """
    return np.random.default_rng(_sequence(seed, stream, more))


def seed_of(seed: int, stream: Stream, *more: int) -> int:
    """One 32-bit seed of a stream, for a consumer that takes an int seed.

    Args:
        seed: the run's seed (non-negative).
        stream: which consumer draws.
        *more: further non-negative ids, as for :func:`rng`.

    Returns:
        The first 32-bit word of ``SeedSequence([seed, stream, *more])``'s state.
    """
    return int(_sequence(seed, stream, more).generate_state(1)[0])
