"""The package installs the way ROS 2 users and pip users expect."""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def console_scripts() -> dict[str, str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "CONSOLE_SCRIPTS":
            entries = ast.literal_eval(node.value)
            return dict(tuple(part.strip() for part in e.split("=")) for e in entries)
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS")


def test_every_entry_point_resolves_to_a_callable():
    import importlib

    for name, target in console_scripts().items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_fdq_core_never_imports_ros():
    offenders = [
        str(p.relative_to(ROOT)) for p in (ROOT / "fdq_core").rglob("*.py")
        if "import rclpy" in p.read_text() or "from rclpy" in p.read_text()
    ]
    assert offenders == []


def test_colcon_build_installs_every_node(tmp_path):
    colcon = shutil.which("colcon", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]]))
    assert colcon, "colcon is in requirements-dev.txt; install it"
    src = tmp_path / "ws"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "install", "log", "runs", "data", "__pycache__", "*.egg-info", "bags", ".mypy_cache"))
    proc = subprocess.run([colcon, "build"], cwd=src, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lib = src / "install" / "fdq_ros" / "lib" / "fdq_ros"
    assert sorted(p.name for p in lib.iterdir()) == sorted(console_scripts())
    assert (src / "install" / "fdq_ros" / "share" / "fdq_ros" / "config" / "lift.yaml").exists()
    assert (src / "install" / "fdq_ros" / "share" / "ament_index" / "resource_index" / "packages" / "fdq_ros").exists()
    site = next((src / "install" / "fdq_ros" / "lib").glob("python3*/site-packages"))
    env = {**os.environ, "PYTHONPATH": str(site)}
    run = subprocess.run([sys.executable, str(lib / "fdq-train"), "--help"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "pretrain-rate" in run.stdout, run.stderr


def test_pip_editable_install_puts_entry_points_on_path():
    bindir = Path(sys.executable).parent
    if not (bindir / "activate").exists():
        pytest.fail("tests must run inside the project venv (make test)")
    missing = [name for name in console_scripts() if not (bindir / name).exists()]
    assert missing == [], f"not installed in {bindir}: {missing}; run `pip install -e .`"
