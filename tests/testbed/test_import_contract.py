"""The dependency rule between the five packages, as `lint-imports` checks it.

The contracts live in pyproject.toml's ``[tool.importlinter]``. The first test runs them on
the real tree; the others run the same contracts on a toy tree of the five packages with one
forbidden import planted, so a contract that could never break (a typo in a module name, a
missing ``include_external_packages``) fails here.
"""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w

ROOT = Path(__file__).resolve().parents[2]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
PACKAGES = ("scenarios", "learner", "controllers", "mocap", "testbed")


def _lint(cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_the_tree_keeps_every_contract() -> None:
    done = _lint(ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 broken" in done.stdout


def _toy_tree(root: Path) -> dict[str, str]:
    """Write the five packages, clean, with the real contracts; return the env to lint it."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (root / "pyproject.toml").write_text(tomli_w.dumps({"tool": {"importlinter": config}}))
    # Each package on scenarios, testbed on all of them and on pybullet.
    for name in PACKAGES:
        (root / name).mkdir()
        (root / name / "__init__.py").write_text(
            "" if name == "scenarios" else "import scenarios\n"
        )
    (root / "mocap" / "frames.py").write_text("")
    (root / "testbed" / "cli.py").write_text("")
    (root / "testbed" / "world.py").write_text("import learner, mocap, controllers, pybullet\n")
    return {**os.environ, "PYTHONPATH": str(root)}


def test_a_clean_toy_tree_keeps_every_contract(tmp_path: Path) -> None:
    done = _lint(tmp_path, _toy_tree(tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 broken" in done.stdout


@pytest.mark.parametrize(
    ("package", "statement", "contract"),
    [
        ("scenarios", "from testbed import cli", "scenarios imports nothing of the project"),
        ("mocap", "import testbed", "import only scenarios (never testbed)"),
        ("controllers", "import mocap.frames", "are independent of each other"),
        ("learner", "import pybullet", "only testbed imports pybullet"),
        ("mocap", "import pybullet_data", "only testbed imports pybullet"),
    ],
)
def test_each_contract_catches_a_planted_import(
    tmp_path: Path, package: str, statement: str, contract: str
) -> None:
    env = _toy_tree(tmp_path)
    (tmp_path / package / "planted.py").write_text(statement + "\n")
    broken = _lint(tmp_path, env)
    assert broken.returncode == 1, broken.stdout + broken.stderr
    assert "1 broken" in broken.stdout
    assert f"{package}.planted ->" in broken.stdout
    broken_line = next(line for line in broken.stdout.splitlines() if line.endswith("BROKEN"))
    assert contract in broken_line
