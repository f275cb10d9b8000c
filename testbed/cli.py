"""The ``testbed`` command line: ``testbed <command> ... --out DIR``.

Each command lives in its own module under :mod:`testbed.commands` and exposes ``NAME``,
``HELP``, ``register(parser)`` and ``run(args) -> int``. User mistakes
(:class:`scenarios.InputError`) become one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from types import ModuleType

from scenarios import InputError
from testbed import __version__, commands
from testbed.runs import Interrupted, install_signal_handlers

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def command_modules() -> list[ModuleType]:
    """Every command module, in name order."""
    mods = [
        importlib.import_module(f"{commands.__name__}.{info.name}")
        for info in pkgutil.iter_modules(commands.__path__)
        if not info.name.startswith("_")
    ]
    return sorted((m for m in mods if hasattr(m, "register")), key=lambda m: m.NAME)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        # One line, exit 2, like every other user mistake.
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="testbed",
        description="Hardware-in-the-loop testbed for cooperative CE-Q field coverage.",
    )
    parser.add_argument("--version", action="version", version=f"testbed {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for mod in command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.register(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    install_signal_handlers()
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        sys.stderr.write(f"testbed {args.command}: error: {exc}\n")
        return EXIT_USAGE
    except (KeyboardInterrupt, Interrupted) as exc:
        sys.stderr.write(f"testbed {args.command}: interrupted ({exc or 'SIGINT'})\n")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    raise SystemExit(main())
