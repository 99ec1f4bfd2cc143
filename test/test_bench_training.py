"""The training benchmark and the bench runner don't rot: a tiny run writes well-formed JSON.
Never a timing assertion: benchmarks are scripts, not tests."""

import json
import math

from benchmarks import bench_training, run_all


def test_bench_training_tiny_run_writes_well_formed_json(tmp_path):
    out = tmp_path / "training.json"
    rc = bench_training.main(["--quick", "--no-d3rlpy", "--algos", "td3_bc,cql", "--hidden", "16,16",
                              "--seconds", "0.01", "--out", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["benchmark"] == "training"
    assert set(result["algorithms"]) == {"td3_bc", "cql"}
    for row in result["algorithms"].values():
        for variant in bench_training.VARIANTS:
            assert math.isfinite(row[variant]["median"]) and row[variant]["median"] > 0
    assert set(result["pretrain_steps_per_s"]) == set(bench_training.VARIANTS)
    assert result["settings"]["threads_used"] == 1


def test_run_all_finds_every_benchmark_script(capsys):
    assert run_all.main(["--quick", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any("benchmarks.bench_training --quick" in line for line in lines)
    assert len(lines) == len(run_all.scripts()) >= 1
