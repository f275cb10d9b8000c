"""The ``summary.json`` keys a command writes, declared once next to the code that writes them.

Each command a sweep can run (``learn``, ``trial``, ``tune``) exposes ``SUMMARY_KEYS``, a
:class:`SummaryKeys` declared by its summary writer (:mod:`testbed.learning.run`,
:mod:`testbed.trial.session`, :mod:`testbed.commands.tune`). ``testbed sweep`` reads it to
refuse a misspelt figure before any run (:func:`testbed.sweep.spec.declared_keys`), and a test
per command pins it against a real run's summary (:meth:`SummaryKeys.check`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

#: Keys every run folder's summary has, whatever the command (:func:`testbed.runs.open_run`).
RUN_KEYS = ("command", "status", "reason", "started_utc", "argv", "python", "wall_s", "scenario")


@dataclass(frozen=True)
class SummaryKeys:
    """The top-level keys of one command's ``summary.json``, besides :data:`RUN_KEYS`.

    Attributes:
        always: keys every completed run of the command writes.
        sometimes: keys only some runs write (a flag, a plant, a failure); each one's
            condition is said where it is declared.
    """

    always: frozenset[str]
    sometimes: frozenset[str] = frozenset()

    @classmethod
    def of(cls, always: Iterable[str], sometimes: Iterable[str] = ()) -> SummaryKeys:
        """Keys from plain iterables; a key declared both ways is a mistake (ValueError)."""
        a, s = frozenset(always), frozenset(sometimes)
        if a & s:
            raise ValueError(f"declared both always and sometimes: {sorted(a & s)}")
        return cls(a, s)

    @property
    def known(self) -> frozenset[str]:
        """Every key a summary of the command may have, :data:`RUN_KEYS` included."""
        return self.always | self.sometimes | frozenset(RUN_KEYS)

    def check(self, summary: Iterable[str]) -> list[str]:
        """What ``summary`` (its keys) gets wrong against the declaration; empty when none.

        One line per problem: a declared ``always`` key (or a run folder's key) missing, or a
        key that is not declared.
        """
        keys = set(summary)
        missing = sorted((self.always | frozenset(RUN_KEYS)) - keys)
        undeclared = sorted(keys - self.known)
        problems = []
        if missing:
            problems.append(f"missing declared keys: {', '.join(missing)}")
        if undeclared:
            problems.append(
                f"undeclared keys (declare them in SUMMARY_KEYS): {', '.join(undeclared)}"
            )
        return problems
