"""Exceptions for user mistakes: bad scenario files, bad flags, bad input files.

Every package may import this module. The command line turns an :class:`InputError`
into one line on stderr and exit status 2, without a traceback.
"""

from __future__ import annotations


class InputError(ValueError):
    """A user mistake: the message is one line naming the file, the field and what was expected."""


class ScenarioError(InputError):
    """A scenario file that cannot be used.

    Attributes:
        source: the file (or shipped scenario name) the value came from.
        key: the dotted key, e.g. ``learner.alpha`` (empty for whole-file errors).
        expected: what was expected instead.
    """

    def __init__(self, source: str, key: str, expected: str) -> None:
        self.source = source
        self.key = key
        self.expected = expected
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + expected)
