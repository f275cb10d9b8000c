"""Arguments and helpers shared by the commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from scenarios import InputError


def add_out(parser: argparse.ArgumentParser) -> None:
    """``--out DIR``: the run folder (default ``runs/<command>/<timestamp>``)."""
    parser.add_argument(
        "--out", type=Path, default=None, help="run folder (default: runs/<command>/<time>)"
    )


def add_quiet(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress display (for scripts)")


def add_seed(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=None, help="override the scenario's seed")


def add_agents(parser: argparse.ArgumentParser, modes: tuple[str, ...]) -> None:
    """Add ``--agents MODE``.

    ``--agents MODE``, one of ``modes`` (``learner.process_team.AGENT_MODES``; passed in so
    that this module does not import the learner).
    """
    parser.add_argument(
        "--agents",
        choices=modes,
        default=None,
        help="inprocess, or one OS process per agent over ZeroMQ (default: the scenario's)",
    )


def parse_kv(text: str, flag: str) -> dict[str, float]:
    """``a=1,b=2`` to ``{"a": 1.0, "b": 2.0}``; a malformed pair is a one-line user error."""
    out: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        try:
            if not sep:
                raise ValueError
            out[key.strip()] = float(value)
        except ValueError:
            raise InputError(
                f"{flag}: {part!r}: expected KEY=NUMBER pairs joined by commas"
            ) from None
    return out
