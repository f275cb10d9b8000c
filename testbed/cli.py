"""The ``testbed`` command line: ``testbed <command> ... --out DIR``.

Each command lives in its own module under :mod:`testbed.commands` and exposes ``NAME``,
``HELP``, ``register(parser)`` and ``run(args) -> int``. User mistakes
(:class:`scenarios.InputError`) become one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import logging
import pkgutil
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import NoReturn

from scenarios import InputError
from testbed import __version__, commands
from testbed.runs import Interrupted, install_signal_handlers, is_disk_full

EXIT_USAGE = 2
EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
# Libraries whose debug output drowns the testbed's at -vv (matplotlib's font manager alone
# logs thousands of lines): they log at INFO at most.
QUIET_LOGGERS = ("matplotlib", "PIL", "numba", "asyncio", "urllib3", "h5py")


@dataclass(frozen=True)
class CommandInfo:
    """A command's name and help line, read from its module's source without importing it."""

    name: str
    help: str
    module: str


def command_infos() -> list[CommandInfo]:
    """Every command, in name order.

    Reading ``NAME``/``HELP`` from the source keeps ``testbed --help`` and every command's
    start-up free of the other commands' imports.
    """
    infos = []
    for info in pkgutil.iter_modules(commands.__path__):
        if info.name.startswith("_"):
            continue
        source = Path(commands.__path__[0], f"{info.name}.py").read_text(encoding="utf-8")
        consts = {
            target.id: node.value.value
            for node in ast.parse(source).body
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant)
            for target in node.targets
            if isinstance(target, ast.Name)
        }
        if "NAME" in consts:
            module = f"{commands.__name__}.{info.name}"
            infos.append(CommandInfo(str(consts["NAME"]), str(consts.get("HELP", "")), module))
    return sorted(infos, key=lambda c: c.name)


def command_modules() -> list[ModuleType]:
    """Every command module, imported, in name order."""
    return [importlib.import_module(c.module) for c in command_infos()]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # One line, exit 2, like every other user mistake.
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def add_verbose(parser: argparse.ArgumentParser, dest: str) -> None:
    """``-v``/``--verbose`` counted into ``dest``."""
    parser.add_argument(
        "-v", "--verbose", dest=dest, action="count", default=0,
        help="more log output (-vv for debug)",
    )  # fmt: skip


def setup_logging(verbose: int) -> None:
    """WARNING, INFO (-v) or DEBUG (-vv) for the testbed; chatty libraries at INFO at most."""
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(max(level, logging.INFO))


def build_parser(selected: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the ``selected`` command's module is imported (all when None)."""
    parser = _Parser(
        prog="testbed",
        description="Hardware-in-the-loop testbed for cooperative CE-Q field coverage.",
    )
    parser.add_argument("--version", action="version", version=f"testbed {__version__}")
    add_verbose(parser, "verbose")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for info in command_infos():
        p = sub.add_parser(info.name, help=info.help, description=info.help)
        # -v also after the command's name (testbed trial lab_2drone -v); counts add up.
        add_verbose(p, "verbose_after")
        if selected is None or info.name == selected:
            mod = importlib.import_module(info.module)
            mod.register(p)
            p.set_defaults(_run=mod.run)
    return parser


def _selected_command(argv: list[str]) -> str | None:
    names = {c.name for c in command_infos()}
    return next((a for a in argv if a in names), None)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_selected_command(argv) or "")
    args = parser.parse_args(argv)
    setup_logging(args.verbose + getattr(args, "verbose_after", 0))
    install_signal_handlers()
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        sys.stderr.write(f"testbed {args.command}: error: {_one_line(exc)}\n")
        return EXIT_USAGE
    except (KeyboardInterrupt, Interrupted) as exc:
        sys.stderr.write(f"testbed {args.command}: interrupted ({str(exc) or 'SIGINT'})\n")
        return EXIT_INTERRUPTED
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        # As rosbag record ends on a full disk: one line, the run folder says failed.
        sys.stderr.write(f"testbed {args.command}: failed: disk full ({_one_line(exc)})\n")
        return EXIT_FAILED


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    raise SystemExit(main())
