"""The main job at a toy budget: two runs side by side (vanilla and pretrained), both evaluated over
topics, the two-row table, main_job.json and the comparison figure; a run that fails is reported."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from fdq_experiments import main_job


@pytest.fixture(scope="module")
def tiny_bag(tmp_path_factory):
    from fdq_ros.tools.collect import CollectConfig, collect

    root = tmp_path_factory.mktemp("main_job_bag")
    res = collect(CollectConfig(task="lift", episodes_per_level=1, levels=[0.1, 1.0], seed=3, horizon=60,
                                out=str(root / "bag"), quiet=True), domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    return res.path


def _args(bag, out, *extra):
    return ["--bags", str(bag), "--steps", "40", "--episodes", "2", "--horizon", "15", "--curve-points", "2",
            "--curve-episodes", "1", "--no-progress", "--out", str(out), *extra]


def test_two_runs_give_the_table_json_and_figure(tiny_bag, tmp_path, capsys):
    out = tmp_path / "main"
    assert main_job.main(_args(tiny_bag, out)) == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "main_job.json").read_text())
    rows = {r["run"]: r for r in summary["rows"]}
    assert set(rows) == {"vanilla", "pretrained"} and summary["errors"] == {}
    assert rows["vanilla"]["pretrain_steps"] == 0 and rows["pretrained"]["pretrain_steps"] == 4
    for r in rows.values():
        assert r["episodes"] == 2 and r["total_steps"] == 40 and r["seed"] == 0
        lo, hi = r["success_ci95"]
        assert 0.0 <= lo <= r["success_rate"] <= hi <= 1.0
        assert r["curve"]["step"] == [20] and len(r["curve"]["success_rate"]) == 1  # the final one is over topics
        assert r["length_mean"] <= 15
        info = json.loads(open(r["eval_info"]).read())  # the over-topics evaluation's own record
        assert info["mode"] == "one_process" and info["episodes"] == 2 and info["seed"] == 1000
    assert (out / "comparison.png").stat().st_size > 0
    table = [line for line in printed.splitlines() if line.startswith("| vanilla") or line.startswith("| pretrained")]
    assert len(table) == 2 and "4 steps (10%)" in table[1]


def test_a_failing_run_is_reported_and_the_other_kept(tiny_bag, tmp_path, capsys):
    out = tmp_path / "main"
    broken = out / "pretrained" / "train" / "checkpoint.pt"
    broken.parent.mkdir(parents=True)
    broken.write_bytes(b"not a checkpoint")  # the pretrained run cannot resume from this
    assert main_job.main(_args(tiny_bag, out)) == 1
    captured = capsys.readouterr()
    assert "the pretrained run failed" in captured.err
    summary = json.loads((out / "main_job.json").read_text())
    assert [r["run"] for r in summary["rows"]] == ["vanilla"] and "pretrained" in summary["errors"]
    assert "| pretrained | failed" in captured.out


def test_bad_settings_exit_2_without_output(tmp_path, capsys):
    assert main_job.main(["--steps", "0", "--out", str(tmp_path / "x")]) == 2
    assert "--steps must be >= 1" in capsys.readouterr().err
    assert main_job.main(["--bags", str(tmp_path / "missing"), "--out", str(tmp_path / "y"), "--no-progress"]) == 2
    assert not (tmp_path / "y" / "main_job.json").exists()


def test_the_default_bags_are_the_shipped_ones():
    """`make main` runs with no --bags: the defaults must be the repository's bags/ (a module that moved
    once resolved them one folder too high)."""
    root = Path(__file__).resolve().parents[2]
    assert [Path(b) for b in main_job.DEFAULT_BAGS] == [root / "bags" / "lift_mg_a", root / "bags" / "lift_mg_b"]
    assert all((Path(b) / "metadata.yaml").is_file() for b in main_job.DEFAULT_BAGS)
