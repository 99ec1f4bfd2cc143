"""The ROS boundary is where the folder names say: everything outside fdq_ros/nodes and fdq_ros/tools
imports without rclpy (the study's workers, the trainer's in-process evaluator and the converter run
there), checked in a child interpreter where importing rclpy fails."""

from __future__ import annotations

import subprocess
import sys
import textwrap

ROS_FREE = ("fdq_core", "fdq_ros.spec", "fdq_ros.convert", "fdq_ros.sim")

BLOCK_RCLPY = textwrap.dedent("""
    import importlib, pkgutil, sys

    class BlockRclpy:
        def find_spec(self, name, path=None, target=None):
            if name == "rclpy" or name.startswith("rclpy."):
                raise ImportError(f"rclpy is blocked in this test (imported as {name})")

    sys.meta_path.insert(0, BlockRclpy())
""")

IMPORT_ALL = textwrap.dedent("""
    failed, seen = [], []
    for pkg in sys.argv[1:]:
        for info in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + "."):
            seen.append(info.name)
            try:
                importlib.import_module(info.name)
            except Exception as exc:  # report every module that fails, not just the first
                failed.append(f"{info.name}: {exc!r}")
    print(len(seen))
    print("\\n".join(failed))
    sys.exit(1 if failed else 0)
""")


def _child(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_RCLPY + code, *args], capture_output=True, text=True,
                          timeout=300)


def test_everything_outside_nodes_and_tools_imports_without_rclpy():
    proc = _child(IMPORT_ALL, *ROS_FREE)
    assert proc.returncode == 0, f"modules that need rclpy outside nodes/ and tools/:\n{proc.stdout}{proc.stderr}"
    assert int(proc.stdout.split()[0]) >= 30  # the walk found the packages' modules, not nothing


def test_the_block_is_real():
    """The same walk over nodes/ fails: otherwise the test above would prove nothing."""
    proc = _child(IMPORT_ALL, "fdq_ros.nodes")
    assert proc.returncode == 1 and "rclpy is blocked" in proc.stdout
