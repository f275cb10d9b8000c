"""``testbed bench NAME [--json FILE] [--out DIR]``: speed and memory figures, measured in one run."""

from __future__ import annotations

import argparse
import importlib
import json
import math
import pkgutil
from pathlib import Path
from types import ModuleType

from scenarios import InputError
from testbed import benchmarks
from testbed.commands._common import add_out
from testbed.runs import check_output_file, open_run, to_jsonable, write_text_atomic

NAME = "bench"
HELP = "run a benchmark (or 'all') and print its figures side by side"


def benchmark_modules() -> dict[str, ModuleType]:
    """Every benchmark module of :mod:`testbed.benchmarks` (those with a ``run``), by name."""
    mods = {}
    for info in pkgutil.iter_modules(benchmarks.__path__):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{benchmarks.__name__}.{info.name}")
        if hasattr(mod, "run"):
            mods[mod.NAME] = mod
    return dict(sorted(mods.items()))


def register(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments to ``parser``."""
    mods = benchmark_modules()
    parser.add_argument("name", choices=[*mods, "all"], help="which benchmark")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as flat JSON")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    add_out(parser)
    for mod in mods.values():
        if hasattr(mod, "add_arguments"):
            mod.add_arguments(parser)


def format_figures(figures: dict[str, object]) -> str:
    """The figures as aligned ``name  value`` lines."""
    width = max((len(k) for k in figures), default=0)
    lines = []
    for key, value in figures.items():
        shown = f"{value:,.4g}" if isinstance(value, float) else str(value)
        lines.append(f"  {key:<{width}}  {shown}")
    return "\n".join(lines)


def check_durations(args: argparse.Namespace) -> None:
    """Every benchmark's ``--*-seconds`` option, when given, is a finite duration above 0."""
    for dest, value in vars(args).items():
        if dest.endswith("_seconds") and value is not None and not 0 < value < math.inf:
            flag = "--" + dest.replace("_", "-")
            raise InputError(f"{flag}: {value}; expected a duration above 0 seconds")


def run(args: argparse.Namespace) -> int:
    """Run the command (see the module doc); the exit status."""
    mods = benchmark_modules()
    chosen = list(mods.values()) if args.name == "all" else [mods[args.name]]
    if args.json is not None:
        check_output_file(args.json, "--json")  # before the benchmark, not after it
    check_durations(args)
    figures: dict[str, object] = {}
    with open_run(args.out, f"bench-{args.name}") as run_folder:
        for mod in chosen:
            print(f"bench {mod.NAME}: {mod.HELP}")
            result = to_jsonable(mod.run(args))
            print(format_figures(result))
            figures.update(result)
            run_folder.summary["figures"] = figures
            run_folder.save_summary()
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.json, json.dumps(figures, indent=2) + "\n")
    return 0
