"""The docs' node parameter tables are generated from the config dataclasses (scripts/parameter_tables.py),
so they cannot drift from what the nodes declare."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tables():
    spec = importlib.util.spec_from_file_location("parameter_tables", ROOT / "scripts" / "parameter_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_parameter_table_in_the_docs_is_the_generated_one():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "parameter_tables.py"), "--check"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_a_table_edited_by_hand_is_found_and_regenerated():
    tables = _tables()
    text = (ROOT / "docs" / "policy_and_evaluation.md").read_text()
    edited = text.replace("| stale_timeout_s | 0.5 |", "| stale_timeout_s | 0.25 |")
    assert edited != text
    assert tables.render(edited) == text


def test_every_node_config_has_its_table():
    """Each node's config class (fdq_ros/nodes/*: a dataclass whose name ends in Config) is documented."""
    documented = set()
    for path in (ROOT / "docs").glob("*.md"):
        documented |= set(re.findall(r"<!-- parameters: ([\w.]+:\w+) -->", path.read_text()))
    declared = set()
    for path in (ROOT / "fdq_ros" / "nodes").glob("*.py"):
        for name in re.findall(r"^@dataclass\nclass (\w+Config)\b", path.read_text(), re.M):
            declared.add(f"fdq_ros.nodes.{path.stem}:{name}")
    assert declared, "no node config found: the pattern no longer matches the sources"
    assert declared <= documented, f"undocumented node configs: {sorted(declared - documented)}"
