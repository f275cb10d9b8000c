"""A sweep's results: one CSV row per run, and plots of chosen figures against swept keys.

The table holds only what the runs computed (no wall times unless a spec asks for them), in the
plan's order, so the same spec and seeds give the same table whichever backend ran them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from testbed.runs import atomic_path
from testbed.sweep.spec import RunTask, SweepSpec

FIXED_COLUMNS = ("run", "point", "seed")


def figure_value(summary: Mapping[str, Any], dotted: str) -> Any:
    """``summary["a"]["b"]`` for ``"a.b"``; None when any part is missing."""
    node: Any = summary
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def columns(spec: SweepSpec) -> list[str]:
    """The table's header: run, point, seed, the swept keys, status, the figures."""
    return [*FIXED_COLUMNS, *spec.keys, "status", *spec.figures]


def rows(
    spec: SweepSpec, tasks: Sequence[RunTask], summaries: Mapping[str, Mapping[str, Any]]
) -> list[list[Any]]:
    """One row per task in plan order; a run without a summary has status ``missing``."""
    out = []
    for task in tasks:
        summary = summaries.get(task.run_id, {})
        status = summary.get("status", "missing")
        figures = [figure_value(summary, f) for f in spec.figures]
        out.append([task.run_id, task.point, task.seed, *task.values, status, *figures])
    return out


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return str(value)


def to_csv(header: Sequence[str], table: Sequence[Sequence[Any]]) -> str:
    """The table as CSV text (floats written exactly, lists as JSON)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in table:
        writer.writerow([_cell(v) for v in row])
    return buf.getvalue()


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    return None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


def plot_figures(
    spec: SweepSpec, header: Sequence[str], table: Sequence[Sequence[Any]], out_dir: Path
) -> list[Path]:
    """``plot_<figure>_vs_<key>.png`` for each plotted figure and swept key (seed when none).

    Each line is one combination of the other swept keys; markers are the mean over seeds,
    bars the range over seeds. Non-numeric key values are placed as categories.
    """
    against = list(spec.keys) or ["seed"]
    col = {name: i for i, name in enumerate(header)}
    paths = []
    for fig in spec.plots:
        for key in against:
            others = [k for k in spec.keys if k != key]
            path = out_dir / f"plot_{_slug(fig)}_vs_{_slug(key)}.png"
            _plot_one(table, col, fig, key, others, path)
            paths.append(path)
    return paths


def _plot_one(
    table: Sequence[Sequence[Any]],
    col: Mapping[str, int],
    fig: str,
    key: str,
    others: Sequence[str],
    path: Path,
) -> None:
    # Imported here: every testbed command imports the command modules, and pyplot is slow.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs_all = list(dict.fromkeys(_cell(r[col[key]]) for r in table))
    numeric = all(_number(r[col[key]]) is not None for r in table)
    groups: dict[str, dict[str, list[float]]] = {}
    for r in table:
        y = _number(r[col[fig]])
        if y is None:
            continue
        label = ", ".join(f"{k}={_cell(r[col[k]])}" for k in others)
        groups.setdefault(label, {}).setdefault(_cell(r[col[key]]), []).append(y)
    figure, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, by_x in groups.items():
        xs = [x for x in xs_all if x in by_x]
        pos = [float(x) if numeric else xs_all.index(x) for x in xs]
        ys = [sum(by_x[x]) / len(by_x[x]) for x in xs]
        lo = [m - min(by_x[x]) for m, x in zip(ys, xs, strict=True)]
        hi = [max(by_x[x]) - m for m, x in zip(ys, xs, strict=True)]
        ax.errorbar(pos, ys, yerr=[lo, hi], marker="o", capsize=3, label=label or None)
    if not numeric:
        ax.set_xticks(range(len(xs_all)), xs_all)
    ax.set_xlabel(key)
    ax.set_ylabel(fig)
    ax.set_title(f"{fig} against {key} (mean, range over seeds)")
    if any(groups):
        ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=100)
    plt.close(figure)
