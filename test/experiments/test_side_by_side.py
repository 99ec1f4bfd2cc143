"""The robomimic side-by-side benchmark (benchmarks/robomimic/) does not rot: its dataset maker writes
a robomimic-layout file that fdq-train reads onto the Lift spec, and its driver trains, evaluates and
reports an fdq run from it, resumably. The robomimic side needs robomimic's own venv (scripts/venv.sh
--with-robomimic) and runs only where that exists."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ROOT / "benchmarks" / "robomimic"
ROBOMIMIC_PYTHON = Path(os.environ.get("FDQ_ROBOMIMIC_PYTHON", ROOT / ".venv-robomimic" / "bin" / "python"))


def run(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def tiny_mg(tmp_path_factory) -> Path:
    """Two noise levels, one episode each: the recipe at a toy size."""
    path = tmp_path_factory.mktemp("mg") / "mg.hdf5"
    run(str(SCRIPTS / "make_dataset.py"), "--out", str(path), "--episodes-per-level", "1", "--levels", "0.1,0.3")
    return path


def test_dataset_maker_writes_the_recipe_in_robomimic_layout(tiny_mg):
    from fdq_core.data.robomimic_spec import read_with_spec

    summary = json.loads(tiny_mg.with_suffix(".json").read_text())
    assert [row["sigma"] for row in summary["levels"]] == [0.1, 0.3] and summary["episodes"] == 2
    dataset, note = read_with_spec(tiny_mg, None)
    assert "task spec lift" in note and len(dataset) == summary["transitions"]
    with h5py.File(tiny_mg) as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1"]
        assert len(f["mask/successful"]) == summary["successes"]


def side_by_side(*args: str) -> subprocess.CompletedProcess:
    return run(str(SCRIPTS / "bench_robomimic.py"), *args)


def test_driver_trains_evaluates_and_reports_an_fdq_run_and_skips_it_on_a_rerun(tiny_mg, tmp_path):
    argv = ["run", "--data", str(tiny_mg), "--root", str(tmp_path / "runs"), "--libs", "fdq", "--algos", "bc",
            "--seeds", "0", "--steps", "20", "--episodes", "1"]
    side_by_side(*argv)
    result_path = tmp_path / "runs" / "fdq" / "bc" / "seed0" / "result.json"
    result = json.loads(result_path.read_text())
    assert result["episodes"] == 1 and result["eval_seed"] == 1000 and result["steps"] == 20
    stamp = result_path.stat().st_mtime_ns
    assert "train" not in side_by_side(*argv).stdout  # finished: nothing reruns
    assert result_path.stat().st_mtime_ns == stamp
    side_by_side("report", "--root", str(tmp_path / "runs"), "--out", str(tmp_path / "report"))
    rows = json.loads((tmp_path / "report" / "results.json").read_text())["rows"]
    assert [(r["algo"], r["lib"], r["pooled"]) for r in rows] == [("bc", "fdq", f"{result['successes']}/1")]
    assert "| bc | fdq |" in (tmp_path / "report" / "results.md").read_text()


@pytest.mark.skipif(not ROBOMIMIC_PYTHON.exists(), reason="robomimic's venv: scripts/venv.sh --with-robomimic")
@pytest.mark.parametrize("algo", ["bc", "iris"])  # iris: its planner, value and actor each read Lift's keys
def test_robomimic_side_trains_and_serves_its_policy(tiny_mg, tmp_path, algo):
    side_by_side("run", "--data", str(tiny_mg), "--root", str(tmp_path / "runs"), "--libs", "robomimic",
                 "--algos", algo, "--seeds", "0", "--steps", "100", "--batch", "32", "--episodes", "1")
    result = json.loads((tmp_path / "runs" / "robomimic" / algo / "seed0" / "result.json").read_text())
    assert result["lib"] == "robomimic" and result["episodes"] == 1
    assert (tmp_path / "runs" / "robomimic" / algo / "seed0" / "run" / "model.pth").exists()
