"""Fixtures shared by the trial tests: a pretrained policy, and one short lab trial flown with it.

Both are built once per session (the trial is a real PyBullet flight of one episode) and read
by tests/testbed/test_trial.py and tests/testbed/test_trial_fidelity.py; no test changes them.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from scenarios import load_scenario
from testbed.cli import main
from testbed.trial.run import prepare_team

TrialCli = Callable[..., tuple[int, dict[str, Any]]]


def _trial(out: Path, *args: str) -> tuple[int, dict[str, Any]]:
    """``testbed trial ARGS --out OUT --quiet``: the exit status and the summary."""
    code = main(["trial", *args, "--out", str(out), "--quiet"])
    return code, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="session")
def run_trial() -> TrialCli:
    """:func:`_trial`: ``run_trial(out, *args)`` runs ``testbed trial`` into ``out``."""
    return _trial


@pytest.fixture(scope="session")
def policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CE-Q policy trained on lab_2drone's discrete game (no physics, a few seconds)."""
    out = tmp_path_factory.mktemp("policy")
    prepare_team(load_scenario("lab_2drone"), None, out)
    return out / "policy.npz"


@pytest.fixture(scope="session")
def lab_run(policy: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, dict]:
    """One lab_2drone episode flown with :func:`policy`, seed 0: (run folder, exit, summary)."""
    out = tmp_path_factory.mktemp("lab") / "run"
    code, summary = _trial(
        out, "lab_2drone", "--policy", str(policy), "--episodes", "1", "--seed", "0"
    )
    return out, code, summary
