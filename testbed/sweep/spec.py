"""Sweep specifications: a grid or list over dotted scenario keys and seeds, planned as runs.

A spec is a TOML file::

    command = "learn"                 # the testbed command each run executes: learn, trial or tune
    scenario = "lab_2drone"           # shipped name, or a path relative to the spec file
    args = ["--episodes", "40"]       # extra arguments for every run (not --out, not --seed)
    seeds = [1, 2, 3]                 # every point runs once per seed (default: the scenario's seed)
    figures = ["greedy_success_rate"] # summary.json keys (dotted for nested ones) in the table
    plots = ["greedy_success_rate"]   # figures plotted against each swept key (default: figures)

    [set]                             # fixed overrides for every run
    "learner.episodes" = 40

    [grid]                            # the cartesian product of these values...
    "learner.alpha" = [0.1, 0.3]

    [[points]]                        # ...or an explicit list of points (not both)
    "learner.alpha" = 0.1

Keys may be written quoted (``"learner.alpha"``) or as TOML dotted keys (``learner.alpha``).
Every run's scenario is built with :func:`scenarios.with_overrides` and fully checked before
any run starts, so a bad value is refused up front. Each run gets a folder whose name holds a
hash of what it computes (command, arguments, resolved scenario): re-running the same spec
finds, and skips, the runs already completed.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenarios import InputError, Scenario, load_scenario, to_toml, with_overrides
from testbed.summary_keys import SummaryKeys

#: The commands a sweep may run for each point.
SWEEP_COMMANDS = ("learn", "trial", "tune")
#: Arguments a sweep sets itself and a spec may not give in ``args``.
RESERVED_ARGS = ("--out", "--seed")
SPEC_KEYS = (
    "name",
    "command",
    "scenario",
    "args",
    "seeds",
    "figures",
    "plots",
    "set",
    "grid",
    "points",
)
INPUT_FILE = "sweep_input.toml"


class SweepSpecError(InputError):
    """A sweep spec that cannot be used; one line naming the file, the key and what was expected."""

    def __init__(self, source: str, key: str, expected: str) -> None:
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(where + expected)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, checked sweep.

    Attributes:
        source: the spec file.
        name: the sweep's name (default: the file's stem).
        command: the testbed command each run executes.
        args: extra command-line arguments for every run.
        base: the base scenario with the ``[set]`` overrides applied.
        keys: the swept dotted keys, in spec order (``seed`` last when seeds are swept).
        points: one tuple of values per point, aligned with ``keys`` minus ``seed``.
        seeds: the seeds every point runs with.
        figures: dotted summary keys collected into the table.
        plots: the figures plotted against the swept keys.
    """

    source: str
    name: str
    command: str
    args: tuple[str, ...]
    base: Scenario
    keys: tuple[str, ...]
    points: tuple[tuple[Any, ...], ...]
    seeds: tuple[int, ...]
    figures: tuple[str, ...]
    plots: tuple[str, ...]


@dataclass(frozen=True)
class RunTask:
    """One run of a sweep: everything a worker (local or on a Ray node) needs, as plain data.

    Attributes:
        run_id: the run folder's name, ``p<point>-s<seed>-<hash>``.
        point: the point's index in the spec.
        seed: the scenario seed of this run.
        values: the swept values of this point, aligned with :attr:`SweepSpec.keys` minus seed.
        run_dir: the run folder (absolute path).
        scenario_toml: the fully resolved scenario the run reads.
        argv: the command line after ``python -m testbed``.
    """

    run_id: str
    point: int
    seed: int
    values: tuple[Any, ...]
    run_dir: str
    scenario_toml: str
    argv: tuple[str, ...]


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """TOML dotted keys (nested tables) and quoted dotted keys to one flat ``{"a.b": v}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _str_list(data: Mapping[str, Any], key: str, source: str, default: list[str]) -> list[str]:
    value = data.get(key, default)
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SweepSpecError(source, key, f"expected a list of strings, got {json.dumps(value)}")
    return value


def _resolve_scenario(data: Mapping[str, Any], source: Path) -> Scenario:
    name = data.get("scenario")
    if not isinstance(name, str) or not name:
        raise SweepSpecError(
            str(source), "scenario", "required: a shipped scenario name or a path to a .toml file"
        )
    candidate = (source.parent / name) if not Path(name).is_absolute() else Path(name)
    return load_scenario(candidate if candidate.is_file() else name)


def _check_command(data: Mapping[str, Any], source: str, available: tuple[str, ...]) -> str:
    command = data.get("command")
    usable = [c for c in SWEEP_COMMANDS if c in available]
    if command not in SWEEP_COMMANDS:
        raise SweepSpecError(
            source,
            "command",
            f"expected one of {', '.join(SWEEP_COMMANDS)}, got {json.dumps(command)}",
        )
    if command not in available:
        raise SweepSpecError(
            source,
            "command",
            f"{command!r} is not a testbed command in this installation; expected one of "
            f"{', '.join(usable) or '(none installed)'}",
        )
    return str(command)


def _points(data: Mapping[str, Any], source: str) -> tuple[tuple[str, ...], list[tuple[Any, ...]]]:
    grid = data.get("grid")
    listed = data.get("points")
    if grid is not None and listed is not None:
        raise SweepSpecError(source, "grid", "give either [grid] or [[points]], not both")
    if grid is not None:
        if not isinstance(grid, dict) or not grid:
            raise SweepSpecError(
                source, "grid", "expected a table of dotted keys to lists of values"
            )
        flat = _flatten(grid)
        for key, values in flat.items():
            if not isinstance(values, list) or not values:
                raise SweepSpecError(
                    source,
                    f"grid.{key}",
                    f"expected a non-empty list of values, got {json.dumps(values)}",
                )
        keys = tuple(flat)
        return keys, list(itertools.product(*flat.values()))
    if listed is not None:
        if (
            not isinstance(listed, list)
            or not listed
            or not all(isinstance(p, dict) for p in listed)
        ):
            raise SweepSpecError(
                source, "points", "expected a non-empty array of tables [[points]]"
            )
        flats = [_flatten(p) for p in listed]
        keys = tuple(flats[0])
        for i, flat in enumerate(flats):
            if tuple(flat) != keys:
                raise SweepSpecError(
                    source,
                    f"points[{i}]",
                    f"expected the same keys as points[0] ({', '.join(keys)}), got {', '.join(flat)}",
                )
        return keys, [tuple(f.values()) for f in flats]
    return (), [()]


def _seeds(
    data: Mapping[str, Any], source: str, keys: tuple[str, ...], base: Scenario
) -> list[int]:
    if "seed" in keys:
        raise SweepSpecError(source, "grid.seed", "sweep seeds with the top-level 'seeds' list")
    seeds = data.get("seeds", [base.seed])
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
    ):
        raise SweepSpecError(
            source, "seeds", f"expected a non-empty list of integers >= 0, got {json.dumps(seeds)}"
        )
    if len(set(seeds)) != len(seeds):
        raise SweepSpecError(source, "seeds", f"expected each seed once, got {seeds}")
    return seeds


def load_spec(path: str | Path, available_commands: tuple[str, ...] = SWEEP_COMMANDS) -> SweepSpec:
    """Read and check a sweep spec; every run's scenario is validated here.

    ``available_commands``: the testbed commands installed (the sweep refuses a command that is
    not, rather than failing every run).
    """
    source = Path(path)
    if not source.is_file():
        raise SweepSpecError(str(source), "", "no such sweep spec file")
    try:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(str(source), "", f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise SweepSpecError(str(source), "", "not a UTF-8 text file") from None
    src = str(source)
    unknown = [k for k in data if k not in SPEC_KEYS]
    if unknown:
        raise SweepSpecError(
            src, unknown[0], f"unknown key; expected one of: {', '.join(SPEC_KEYS)}"
        )
    command = _check_command(data, src, available_commands)
    args = _str_list(data, "args", src, [])
    for arg in args:
        if arg.split("=", 1)[0] in RESERVED_ARGS:
            raise SweepSpecError(src, "args", f"{arg!r} is set by the sweep itself; remove it")
    fixed = data.get("set", {})
    if not isinstance(fixed, dict):
        raise SweepSpecError(src, "set", "expected a table of dotted keys to values")
    base = _overridden(_resolve_scenario(data, source), _flatten(fixed), src, "set")
    keys, points = _points(data, src)
    seeds = _seeds(data, src, keys, base)
    figures = _str_list(data, "figures", src, [])
    if not figures:
        raise SweepSpecError(src, "figures", "expected at least one summary.json key to collect")
    taken = ("run", "point", "seed", "status", *keys)
    for fig in figures:
        if fig in taken or figures.count(fig) > 1:
            raise SweepSpecError(
                src, "figures", f"{fig!r} is already a column of the table (or listed twice)"
            )
    plots = _str_list(data, "plots", src, figures)
    for fig in plots:
        if fig not in figures:
            raise SweepSpecError(src, "plots", f"{fig!r} is not in figures ({', '.join(figures)})")
    name = data.get("name", source.stem)
    if not isinstance(name, str) or not name:
        raise SweepSpecError(src, "name", f"expected a non-empty string, got {json.dumps(name)}")
    spec = SweepSpec(
        source=src,
        name=name,
        command=command,
        args=tuple(args),
        base=base,
        keys=keys,
        points=tuple(points),
        seeds=tuple(seeds),
        figures=tuple(figures),
        plots=tuple(plots),
    )
    for point in range(len(spec.points)):
        point_scenario(spec, point, seeds[0])  # refuse a bad value before anything runs
    _check_figure_names(figures, command, src)
    return spec


def declared_keys(command: str) -> SummaryKeys:
    """The summary keys ``testbed COMMAND`` declares: its module's ``SUMMARY_KEYS``.

    Each sweepable command declares them once, next to the code that writes its summary
    (:mod:`testbed.summary_keys`). The command's module is imported here, not at the top, so
    that a spec loads only the command it names (the sweep imports it for its parser anyway).
    """
    module = importlib.import_module(f"testbed.commands.{command}")
    keys = getattr(module, "SUMMARY_KEYS", None)
    if not isinstance(keys, SummaryKeys):
        raise TypeError(f"testbed.commands.{command}: expected SUMMARY_KEYS, a SummaryKeys")
    return keys


def _check_figure_names(figures: list[str], command: str, source: str) -> None:
    """Refuse a figure whose top-level key no summary of ``command`` has.

    A figure is a declared key (:func:`declared_keys`) or a dotted path under one
    (``acceptance.passed``): checked before any run starts, so a misspelt figure is refused
    rather than giving an empty column.
    """
    known = declared_keys(command).known
    for fig in figures:
        top = fig.split(".", 1)[0]
        if top not in known:
            raise SweepSpecError(
                source,
                "figures",
                f"{fig!r}: no {command} summary has {top!r}; expected one of "
                f"{', '.join(sorted(known))} (or a dotted key under one)",
            )


def check_args(spec: SweepSpec, parse: Callable[[list[str]], object]) -> None:
    """Parse every run's arguments with the command's own parser before anything runs.

    Args:
        spec: the sweep.
        parse: the command's parser (``argv`` after the command name), raising
            :class:`scenarios.InputError` with argparse's message on a bad argument.

    Raises:
        SweepSpecError: naming ``args`` and what the command said.
    """
    argv = [str(Path(spec.source).with_name(INPUT_FILE)), "--out", "RUN_DIR", *spec.args]
    try:
        parse(argv)
    except InputError as exc:
        raise SweepSpecError(
            spec.source, "args", f"{exc} (as testbed {spec.command} parses them)"
        ) from None


def _overridden(base: Scenario, overrides: Mapping[str, Any], source: str, where: str) -> Scenario:
    try:
        return with_overrides(base, overrides, source)
    except InputError as exc:
        raise SweepSpecError(source, where, str(exc).removeprefix(f"{source}: ")) from None
    except (TypeError, AttributeError, KeyError):
        keys = ", ".join(overrides)
        raise SweepSpecError(
            source, where, f"cannot set {keys}: expected dotted keys of scenario sections"
        ) from None


def point_scenario(spec: SweepSpec, point: int, seed: int) -> Scenario:
    """The scenario of one point and seed, checked."""
    overrides = dict(zip(spec.keys, spec.points[point], strict=True))
    overrides["seed"] = seed
    label = "grid" if spec.keys else "seeds"
    return _overridden(spec.base, overrides, spec.source, f"{label} point {point}")


def run_id(point: int, seed: int, argv: tuple[str, ...], scenario_toml: str) -> str:
    """``p<point>-s<seed>-<8 hex>``: the hash changes when what the run computes changes."""
    digest = hashlib.sha256(json.dumps([list(argv), scenario_toml]).encode()).hexdigest()[:8]
    return f"p{point:03d}-s{seed}-{digest}"


def plan(spec: SweepSpec, runs_dir: Path) -> list[RunTask]:
    """Every run of the sweep in table order (points in spec order, then seeds)."""
    tasks = []
    for point, values in enumerate(spec.points):
        for seed in spec.seeds:
            text = to_toml(point_scenario(spec, point, seed))
            argv = (spec.command, *spec.args)
            rid = run_id(point, seed, argv, text)
            run_dir = (runs_dir / rid).resolve()
            tasks.append(
                RunTask(
                    run_id=rid,
                    point=point,
                    seed=seed,
                    values=values,
                    run_dir=str(run_dir),
                    scenario_toml=text,
                    argv=(
                        spec.command,
                        str(run_dir / INPUT_FILE),
                        "--out",
                        str(run_dir),
                        *spec.args,
                    ),
                )
            )
    return tasks
