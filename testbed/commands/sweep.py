"""``testbed sweep SPEC.toml [--backend local|ray] [--address ADDR] [--workers N] [--out DIR]``.

Runs a testbed command (learn, trial, tune) for every point and seed of a sweep spec (see
:mod:`testbed.sweep.spec`), each in its own run folder under ``DIR/runs/``, then writes
``DIR/table.csv`` and ``DIR/plot_<figure>_vs_<key>.png``. Re-running with the same ``--out``
skips the runs already completed.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from scenarios import InputError
from testbed.cli import command_infos, main
from testbed.commands._common import add_out, add_quiet
from testbed.progress import bar
from testbed.runs import default_out, open_run
from testbed.sweep.backends import (
    BACKENDS,
    Launcher,
    RunResult,
    check_backend,
    completed_summary,
    read_summary,
    run_tasks,
)
from testbed.sweep.spec import check_args, load_spec, plan
from testbed.sweep.table import columns, figure_value, plot_figures, rows, to_csv

NAME = "sweep"
HELP = "run a command over a grid or list of scenario parameters and seeds, locally or on Ray"


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    parser.add_argument("spec", type=Path, help="the sweep spec (TOML)")
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="local process pool or a Ray cluster"
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (with --backend ray; default: start a local Ray)",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="runs at a time (default: the CPU count)"
    )
    add_out(parser)
    add_quiet(parser)


def cli_launcher() -> Launcher:
    """The ``testbed`` command line as a sweep's runs start it.

    Its ``main``, with the CLI and every command module preloaded (its parser imports them all).
    """
    return Launcher(main, ("testbed.cli", *(c.module for c in command_infos())))


def installed_commands() -> tuple[str, ...]:
    """The names of the testbed commands, as the command line finds them."""
    return tuple(c.name for c in command_infos())


class _RaisingParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise InputError(message)


def command_parser(command: str) -> Callable[[list[str]], object]:
    """The command's own argument parser, raising :class:`InputError` instead of exiting."""
    info = next(c for c in command_infos() if c.name == command)
    parser = _RaisingParser(prog=f"testbed {command}")
    importlib.import_module(info.module).register(parser)
    return parser.parse_args


def _figures_nobody_has(figures: tuple[str, ...], summaries: list[dict[str, Any]]) -> list[str]:
    """The figures no completed summary holds (each gave an empty column)."""
    done = [s for s in summaries if s.get("status") == "completed"]
    if not done:
        return []
    return [f for f in figures if all(figure_value(s, f) is None for s in done)]


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    spec = load_spec(args.spec, installed_commands())
    check_args(spec, command_parser(spec.command))  # '--episodes ten' refused before any run
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    check_backend(args.backend, workers, args.address)
    out = args.out if args.out is not None else default_out("sweep", spec.name)
    tasks = plan(spec, Path(out) / "runs")
    summaries: dict[str, dict[str, Any]] = {}
    for task in tasks:
        done = completed_summary(task)
        if done is not None:
            summaries[task.run_id] = done
    skipped = len(summaries)
    todo = [t for t in tasks if t.run_id not in summaries]
    no_summary: list[RunResult] = []
    # A sweep documents resuming: its own folder is reopened, the completed runs skipped.
    with open_run(out, "sweep", spec.base, resume=True) as folder:
        shutil.copyfile(spec.source, folder.file("sweep.toml"))
        folder.summary.update(
            sweep=spec.name,
            backend=args.backend,
            address=args.address,
            workers=workers,
            runs=len(tasks),
            runs_skipped=skipped,
            keys=list(spec.keys),
            seeds=list(spec.seeds),
        )
        progress = bar(len(todo), desc=f"sweep {spec.name}", quiet=args.quiet)

        def on_result(result: RunResult) -> None:
            summaries[result.run_id] = result.summary
            if not result.summary:
                no_summary.append(result)
            progress.update(1)

        try:
            run_tasks(todo, args.backend, workers, on_result, cli_launcher(), address=args.address)
        finally:
            progress.close()
            for task in tasks:
                # Runs cut short by an interruption still left their own summary.
                summaries.setdefault(task.run_id, read_summary(Path(task.run_dir)))
            header = columns(spec)
            table = rows(spec, tasks, summaries)
            folder.write_text("table.csv", to_csv(header, table))
            statuses = [r[header.index("status")] for r in table]
            folder.summary.update(
                table="table.csv",
                runs_completed=statuses.count("completed"),
                runs_not_completed={
                    t.run_id: summaries.get(t.run_id, {}).get("reason") or s
                    for t, s in zip(tasks, statuses, strict=True)
                    if s != "completed"
                },
            )
        plots = plot_figures(spec, header, table, folder.path)
        folder.summary["plots"] = [p.name for p in plots]
        empty = _figures_nobody_has(spec.figures, list(summaries.values()))
        if empty:
            folder.summary["figures_missing"] = empty
            folder.fail(f"no completed run's summary has figure(s) {', '.join(empty)}")
        if no_summary:
            first = no_summary[0]
            folder.fail(
                f"{len(no_summary)} runs ended without a summary; {first.run_id} exited "
                f"{first.returncode}: {first.log_tail}"
            )
    done = folder.summary["runs_completed"]
    print(
        f"sweep {spec.name}: {done} of {len(tasks)} runs completed ({skipped} skipped as done); "
        f"table: {folder.file('table.csv')}"
    )
    if folder.summary["runs_not_completed"]:
        print(f"not completed: {', '.join(folder.summary['runs_not_completed'])}", file=sys.stderr)
    if folder.failed:
        print(f"testbed sweep: failed: {folder.failure}", file=sys.stderr)
    return 1 if no_summary or folder.failed else 0
