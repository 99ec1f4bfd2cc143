"""The README's Python API example runs as written, at toy budgets: only its budgets are overridden
(steps, evaluation interval and episodes), never its shape; the shipped bags are converted for real."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from fdq_ros.nodes.runtime import child_env

REPO = Path(__file__).resolve().parents[2]
BUDGETS = {"total_steps=20_000": "total_steps=20", "eval_interval=5_000": "eval_interval=10",
           "episodes=10": "episodes=1"}


def readme_block(heading: str) -> str:
    text = (REPO / "README.md").read_text()
    section = text.split(f"## {heading}\n", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, f"no python block under '## {heading}'"
    return match.group(1)


def test_the_python_api_example_runs_as_written(tmp_path):
    code = readme_block("Python API")
    for budget, toy in BUDGETS.items():
        assert budget in code, f"the example no longer sets {budget}"
        code = code.replace(budget, toy)
    os.symlink(REPO / "bags", tmp_path / "bags")
    (tmp_path / "example.py").write_text(code)
    proc = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, env=child_env(), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    success, best, policy = proc.stdout.strip().splitlines()[-1].split()
    assert 0.0 <= float(success) <= 1.0 and 0.0 <= float(best) <= 1.0
    assert Path(tmp_path / policy).is_file() and (tmp_path / "data" / "lift.hdf5").is_file()
