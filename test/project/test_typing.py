"""The tree checks clean: fdq_core, fdq_ros and fdq_experiments type-check at one strictness (mypy,
[tool.mypy] in pyproject.toml) and everything lints (ruff, [tool.ruff]; `make lint` runs the same)."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(
    importlib.util.find_spec("mypy") is None,
    reason="mypy is not installed (it is pinned in requirements-dev.txt)",
)
def test_every_package_type_checks():
    proc = subprocess.run(
        [sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=540
    )
    assert proc.returncode == 0, f"mypy found problems:\n{proc.stdout}{proc.stderr}"


def test_the_tree_lints_clean():
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, f"ruff found problems:\n{proc.stdout}{proc.stderr}"
