"""The sweep runner: every cell once, results stored as they finish, reruns skip finished cells."""

import json
import signal

import pytest

from fdq_core.sweep import Cell, load_results, pending, run_sweep
from fdq_experiments.study_report import (
    aggregate,
    markdown_paired_table,
    markdown_table,
    paired_differences,
)
from helpers import fake_run


def cells():
    return [Cell("td3_bc", rate, frac, seed) for rate in (0.0, 0.1) for frac in (0.1, 1.0) for seed in (0, 1)]


@pytest.mark.parametrize("workers", [1, 2])
def test_runs_each_cell_once_and_resumes(tmp_path, workers):
    calls = tmp_path / "calls.txt"
    first = run_sweep(cells()[:3], fake_run, tmp_path / "sweep", workers=workers, calls_file=str(calls))
    assert len(first) == 3
    assert len(pending(cells(), tmp_path / "sweep")) == 5
    second = run_sweep(cells(), fake_run, tmp_path / "sweep", workers=workers, calls_file=str(calls))
    assert len(second) == 5  # only the missing ones ran
    ran = [line.split() for line in calls.read_text().splitlines()]
    assert sorted(key for key, _ in ran) == sorted(c.key for c in cells())
    if workers > 1:  # every run in a fresh process: nothing leaks from one run into the next
        assert len({pid for _, pid in ran}) == len(ran)
    stored = load_results(tmp_path / "sweep")
    assert len(stored) == 8
    for r in stored:
        cell = Cell(**r["cell"])
        assert r["score"] == cell.seed * 10 + cell.fraction


def test_unknown_backend_is_refused(tmp_path):
    with pytest.raises(ValueError, match="backend"):
        run_sweep(cells(), fake_run, tmp_path, backend="slurm", calls_file=str(tmp_path / "c"))


def test_aggregate_mean_and_std_over_seeds():
    def result(rate, frac, seed, best, final):
        return {"cell": Cell("iql", rate, frac, seed, "sparse").to_dict(), "best_success_rate": best,
                "final": {"eval/success_rate": final}, "transitions": 100, "total_steps": 10, "eval_episodes": 5}

    rows = aggregate([result(0.1, 1.0, 0, 0.2, 0.1), result(0.1, 1.0, 1, 0.4, 0.3), result(0.0, 1.0, 0, 0.0, 0.0)])
    by_rate = {r["pretrain_rate"]: r for r in rows}
    assert by_rate[0.1]["seeds"] == 2
    assert by_rate[0.1]["best_mean"] == pytest.approx(0.3) and by_rate[0.1]["best_std"] == pytest.approx(0.1)
    assert by_rate[0.1]["final_mean"] == pytest.approx(0.2)
    table = markdown_table(rows)
    assert "| sparse | iql | 0.1 | 100% | 100 | 2 | 30.0 ± 10.0 | 20.0 ± 10.0 |" in table
    json.dumps(rows)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_workers_leave_when_the_sweep_is_killed(tmp_path, signum):
    """A signal sent to the sweep's main process only (kill, a service manager) must stop its workers
    too, promptly: no orphans training on, no waiting for the running cells to end."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path

    pids = tmp_path / "pids"
    pids.mkdir()
    script = (
        "import sys; sys.path.insert(0, sys.argv[1])\n"
        "from fdq_core.sweep import Cell, run_sweep\n"
        "from helpers import slow_run\n"
        "cells = [Cell('td3_bc', 0.0, 1.0, s) for s in (0, 1)]\n"
        "run_sweep(cells, slow_run, sys.argv[2], workers=2, pid_dir=sys.argv[3])\n"
    )
    test_dir = str(Path(__file__).resolve().parents[1])
    # SIGINT as a terminal delivers it: a test run started as a background job (SIGINT ignored, which
    # children inherit) must not make the sweep deaf to it
    proc = subprocess.Popen([sys.executable, "-c", script, test_dir, str(tmp_path / "sweep"), str(pids)],
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while len(list(pids.iterdir())) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = [int(p.stem) for p in pids.iterdir()]
        assert len(workers) == 2, "the workers never started"
        proc.send_signal(signum)
        proc.wait(timeout=30)

        def alive(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            return True

        deadline = time.monotonic() + 30
        while any(alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(alive(p) for p in workers), "workers outlived the killed sweep"
    finally:
        proc.kill()
        for p in pids.iterdir():
            try:
                os.kill(int(p.stem), signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert not list((tmp_path / "sweep").rglob("result.json"))


def test_paired_differences_pair_runs_by_seed():
    def result(rate, seed, final):
        return {"cell": Cell("td3_bc", rate, 0.1, seed, "sparse").to_dict(), "final": {"eval/success_rate": final}}

    runs = [result(0.0, 0, 0.1), result(0.1, 0, 0.3), result(0.0, 1, 0.5), result(0.1, 1, 0.4), result(0.1, 2, 0.9)]
    (row,) = paired_differences(runs)
    assert row["seeds"] == 2  # seed 2 has no vanilla run to pair with
    assert row["diffs"] == pytest.approx([0.2, -0.1])
    assert row["diff_mean"] == pytest.approx(0.05)
    assert (row["pretrained_better"], row["vanilla_better"]) == (1, 1)
    assert "| sparse | td3_bc | 0.1 | 10% | 2 | +5.0 ± 15.0 | +20, -10 | 1 / 1 |" in markdown_paired_table([row])
