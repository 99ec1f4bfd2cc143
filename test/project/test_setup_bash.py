"""`source setup.bash` gives a pip user what a ROS 2 install's setup.bash gives: the venv, DDS on this
machine, and `ros2 run fdq_ros <executable>`; every other `ros2` verb says in one line why it is not
there. Run in bash against this interpreter's environment (linked as the checkout's .venv)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _shell(tmp_path: Path, script: str) -> subprocess.CompletedProcess:
    root = tmp_path / "checkout"
    root.mkdir(exist_ok=True)
    for name in ("setup.bash", "setup.py"):
        shutil.copy(REPO / name, root / name)
    if not (root / ".venv").exists():
        (root / ".venv").symlink_to(Path(sys.prefix))
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    env["RMW_IMPLEMENTATION"] = "rmw_cyclonedds_cpp"  # what a user's shell may have: setup.bash unsets it
    env["PATH"] = "/usr/bin:/bin"  # no ros2, no venv on PATH
    return subprocess.run(["bash", "-c", f"source {root}/setup.bash && {script}"], capture_output=True,
                          text=True, env=env, timeout=120, cwd=tmp_path)


def test_setup_bash_gives_the_venv_the_dds_settings_and_ros2_run(tmp_path):
    proc = _shell(tmp_path, 'echo "$ROS_AUTOMATIC_DISCOVERY_RANGE ${RMW_IMPLEMENTATION:-unset}"; '
                            "ros2 run fdq_ros bag_to_dataset --help")
    assert proc.returncode == 0, proc.stderr
    first, *rest = proc.stdout.splitlines()
    assert first == "LOCALHOST unset"
    assert any(line.startswith("usage: bag_to_dataset") for line in rest)  # it speaks under its own name


def test_other_ros2_verbs_and_unknown_executables_are_one_line_exit_2(tmp_path):
    for script, says in (("ros2 topic list", "ros2 topic: not available without a full ROS 2 install"),
                         ("ros2 run fdq_ros nosuch", "ros2 run fdq_ros: no executable 'nosuch' -> one of:")):
        proc = _shell(tmp_path, script)
        assert proc.returncode == 2, (script, proc.stderr)
        assert proc.stderr.count("\n") == 1 and says in proc.stderr, proc.stderr


def test_a_checkout_without_a_venv_is_told_what_to_run(tmp_path):
    root = tmp_path / "bare"
    root.mkdir()
    shutil.copy(REPO / "setup.bash", root / "setup.bash")
    proc = subprocess.run(["bash", "-c", f"source {root}/setup.bash"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "scripts/venv.sh true" in proc.stderr and proc.stderr.count("\n") == 1
