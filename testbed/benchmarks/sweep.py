"""``testbed bench sweep``: sweep runs per minute, local pool with 1 and 2 workers and Ray.

The same small ``learn`` sweep (``lab_2drone``, short training, a short greedy evaluation, one
run per seed) is run three times in fresh folders, so nothing is skipped:

- ``runs_per_min_local_1`` / ``runs_per_min_local_2``: the local pool with 1 and 2 workers;
- ``speedup_local``: their ratio (at most 2 on 2 cores; less when the machine is shared);
- ``runs_per_min_ray_2``: a local Ray instance with 2 CPUs (``None`` without the Ray extra,
  and with ``--quick``, a smoke run of the local pool: the Ray path has its own tests);
- ``ray_startup_s``: starting that Ray instance, not counted in its rate;
- ``same_table``: 1 when the three tables are identical (they must be).

The pool's fork server is started before timing (a sweep pays that once, not per run); each
Ray worker starts its own on its first run, and that is counted.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

from testbed.commands.sweep import cli_launcher
from testbed.sweep.backends import (
    RunResult,
    import_ray,
    ray_session,
    run_local,
    run_ray,
    warm_up,
)
from testbed.sweep.spec import load_spec, plan
from testbed.sweep.table import columns, rows, to_csv

NAME = "sweep"
HELP = "sweep runs/min: local pool with 1 and 2 workers, and Ray with 2 CPUs"

log = logging.getLogger(__name__)

SPEC = """\
command = "learn"
scenario = "lab_2drone"
args = ["--episodes", "{episodes}", "--quiet"]
seeds = {seeds}
figures = ["greedy_success_rate", "greedy_mean_steps", "total_steps"]

[set]
"learner.eval_starts" = 20
"learner.eval_max_steps" = 30
"""


def _sweep(spec_path: Path, out: Path, runner: str, workers: int) -> tuple[float, str]:
    """(runs per minute, table CSV) of one sweep on a fresh folder."""
    spec = load_spec(spec_path)
    tasks = plan(spec, out / "runs")
    got: dict[str, dict] = {}

    def keep(r: RunResult) -> None:
        got[r.run_id] = r.summary

    t0 = time.perf_counter()
    if runner == "local":
        run_local(tasks, workers, keep, cli_launcher())
    else:
        run_ray(tasks, workers, None, keep, cli_launcher())
    wall = time.perf_counter() - t0
    return len(tasks) * 60.0 / wall, to_csv(columns(spec), rows(spec, tasks, got))


def run(args: argparse.Namespace) -> dict[str, float | None]:
    """Measure (a short smoke run with ``--quick``); the figures, one flat dict."""
    quick = bool(getattr(args, "quick", False))
    n = 2 if quick else 8
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        spec = root / "spec.toml"
        spec.write_text(SPEC.format(episodes=2 if quick else 30, seeds=list(range(1, n + 1))))
        warm_up(cli_launcher())
        local_1, table_1 = _sweep(spec, root / "local1", "local", 1)
        local_2, table_2 = _sweep(spec, root / "local2", "local", 2)
        out: dict[str, float | None] = {
            "runs": n,
            "runs_per_min_local_1": local_1,
            "runs_per_min_local_2": local_2,
            "speedup_local": local_2 / local_1,
            "runs_per_min_ray_2": None,
            "ray_startup_s": None,
        }
        same = table_1 == table_2
        try:
            if quick:
                raise RuntimeError("not with --quick")
            import_ray(local=True)
        except Exception as exc:  # the optional extra is missing: say so, measure the rest
            log.warning("Ray not measured: %s", exc)
        else:
            t0 = time.perf_counter()
            with ray_session(None, 2):
                out["ray_startup_s"] = time.perf_counter() - t0
                ray_2, table_r = _sweep(spec, root / "ray2", "ray", 2)
            out["runs_per_min_ray_2"] = ray_2
            same = same and table_r == table_1
        out["same_table"] = float(same)
    return out
