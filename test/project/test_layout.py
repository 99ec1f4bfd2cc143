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


ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]
HARNESS = "fdq_experiments"


def _imports_of(path):
    """The modules a source file imports (absolute imports, at any depth of the file)."""
    import ast

    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.append(node.module)
    return names


def _product_files_importing(package):
    return sorted(f"{path.relative_to(ROOT)}: {name}"
                  for pkg in ("fdq_core", "fdq_ros") for path in (ROOT / pkg).rglob("*.py")
                  for name in _imports_of(path) if name == package or name.startswith(package + "."))


def test_the_product_never_imports_the_experiment_harness():
    """fdq_experiments drives the paper's experiments over fdq_core and fdq_ros; the import arrow points
    one way, so the library and the nodes can ship without it."""
    assert _product_files_importing(HARNESS) == []


def test_the_import_check_sees_an_import_of_the_harness():
    """Negative control: the same walk finds an import of a package the product does use."""
    assert any(line.startswith("fdq_ros/") for line in _product_files_importing("fdq_core"))


def test_the_experiment_drivers_live_in_the_harness():
    """The studies, the main job and the D4RL recipe are in fdq_experiments and nowhere else."""
    drivers = {"main_job.py", "study.py", "online_study.py", "monitor_study.py", "d4rl_recipe.py"}
    assert drivers <= {p.name for p in (ROOT / HARNESS).glob("*.py")}
    strays = [str(p.relative_to(ROOT)) for pkg in ("fdq_core", "fdq_ros") for p in (ROOT / pkg).rglob("*.py")
              if p.name in drivers]
    assert strays == []


MAX_FILE_LINES = 600  # a product file a reader can hold
MAX_FUNCTION_LINES = 80  # a function a reader can hold


def _oversized(max_file: int = MAX_FILE_LINES, max_function: int = MAX_FUNCTION_LINES):
    import ast

    files, functions = [], []
    for pkg in ("fdq_core", "fdq_ros", HARNESS):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            src = path.read_text()
            if src.count("\n") > max_file:
                files.append(f"{path.relative_to(ROOT)}: {src.count(chr(10))} lines")
            for node in ast.walk(ast.parse(src)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    length = node.end_lineno - node.lineno + 1
                    if length > max_function:
                        functions.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {length} lines")
    return files, functions


def test_product_files_and_functions_stay_short():
    """No product file over 600 lines, no function over 80: cut a long one along its seams."""
    files, functions = _oversized()
    assert files == [] and functions == [], "\n".join(files + functions)


def test_the_size_check_measures_the_sources():
    """Negative control: at a tenth of the limits, the same walk finds files and functions over them."""
    files, functions = _oversized(MAX_FILE_LINES // 10, MAX_FUNCTION_LINES // 10)
    assert files and functions
