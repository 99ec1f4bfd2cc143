"""The benchmark scripts and their runner don't rot: tiny runs write well-formed JSON.
Never a timing assertion: benchmarks are scripts, not tests."""

import json
import math
import os
import subprocess

import pytest
import torch

from benchmarks import bench_training, run_all
from helpers import cuda


def test_bench_training_tiny_run_writes_well_formed_json(tmp_path):
    out = tmp_path / "training.json"
    rc = bench_training.main(["--quick", "--no-d3rlpy", "--algos", "td3_bc,cql", "--hidden", "16,16",
                              "--seconds", "0.01", "--out", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert result["benchmark"] == "training"
    assert set(result["algorithms"]) == {"td3_bc", "cql"}
    cpu_variants = bench_training.DEFAULT_VARIANTS["cpu"].split(",")
    for row in result["algorithms"].values():
        for variant in cpu_variants:
            assert math.isfinite(row[variant]["median"]) and row[variant]["median"] > 0
    assert set(result["pretrain_steps_per_s"]) == set(cpu_variants)
    assert result["settings"]["threads_used"] == 1
    for variant in cpu_variants:
        for split in result["time_split"][variant].values():
            assert 0 < split["matmul_ms_per_update"] < split["ms_per_update"]
    for entry in result["roofline"].values():
        assert 0 < entry["fdq_of_ceiling_float32"] < 1  # no implementation beats its GEMM ceiling
    assert result["settings"]["device"]  # the CPU model every figure was measured on


def test_bench_training_refuses_captured_graphs_on_the_cpu(tmp_path, capsys):
    out = tmp_path / "training.json"
    assert bench_training.main(["--quick", "--no-d3rlpy", "--variants", "fdq,fdq_graphs", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "fdq_graphs needs --device cuda" in err
    assert not out.exists()


def test_bench_training_on_cuda_without_a_gpu_skips_and_writes_nothing(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "training_cuda.json"
    assert bench_training.main(["--quick", "--device", "cuda", "--out", str(out)]) == 0
    assert "skipped: --device cuda needs a CUDA GPU" in capsys.readouterr().out
    assert not out.exists()


@cuda
def test_bench_training_on_cuda_runs_on_the_gpu(tmp_path):
    out = tmp_path / "training_cuda.json"
    assert bench_training.main(["--quick", "--no-d3rlpy", "--device", "cuda", "--algos", "td3_bc,iql",
                                "--seconds", "0.05", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["settings"]["device"] == torch.cuda.get_device_name()
    assert result["time_split"] == {} and result["gemm_peak_gflops"]["float32"] > 0
    for row in result["algorithms"].values():  # eager and captured updates, side by side
        assert row["fdq"]["median"] > 0 and row["fdq_graphs"]["median"] > 0


def test_run_all_finds_every_benchmark_script(capsys):
    assert run_all.main(["--quick", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any("benchmarks.bench_training --quick" in line for line in lines)
    assert len(lines) == len(run_all.scripts()) >= 1


@pytest.mark.parametrize("name", [n for n in run_all.scripts() if n != "bench_training"])
def test_every_benchmark_smoke_run_writes_json(tmp_path, name):
    """Each script's smoke run (the settings `run_all --quick` uses) exits 0 and writes a JSON object."""
    cmd = run_all.command(name, quick=True, out_dir=tmp_path)
    env = {**os.environ, "ROS_DOMAIN_ID": os.environ["ROS_DOMAIN_ID"]}
    proc = subprocess.run(cmd, cwd=run_all.HERE.parent, env=env, capture_output=True, text=True, timeout=540)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (out,) = tmp_path.glob("*.json")
    result = json.loads(out.read_text())
    assert isinstance(result, dict) and result
