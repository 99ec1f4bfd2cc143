"""fdq-study --backend ray on a Ray instance this test starts (`ray start --head`, as a user's cluster
would be): a sweep stopped with SIGTERM part-way and run again finishes every cell exactly once: the
runs finished before the stop are not rerun, and the one cut short resumes from its checkpoint
rather than training again from step 0. Needs the ray extra (requirements-ray.txt, which the test
command installs); skipped without it."""

from __future__ import annotations

import csv
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fdq_core.checkpoints import read_checkpoint

pytest.importorskip("ray")

from fdq_ros.nodes.runtime import child_env  # noqa: E402
from helpers import lift_sized_dataset  # noqa: E402

SEEDS = (0, 1, 2)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head(tmp_path):
    """A one-CPU Ray head on localhost (one run at a time, so a stop lands between runs), stopped after."""
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or shutil.which("ray")
    port = _free_port()
    # Ray (2.61) authenticates every cluster with a token: this one's, for the head and the sweep alike
    # and runs its workers at nice 15 by default, which a loaded machine starves: 0 here
    env = {**child_env(), "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN": secrets.token_hex(16), "RAY_worker_niceness": "0"}
    temp = Path("/tmp") / f"fdq-ray-{os.getpid()}"  # Ray's socket paths must stay short
    start = subprocess.run([ray, "start", "--head", "--num-cpus", "1", "--port", str(port),
                            "--node-ip-address", "127.0.0.1", "--include-dashboard", "false",
                            "--temp-dir", str(temp), "--disable-usage-stats"],
                           env=env, capture_output=True, text=True, timeout=180)
    assert start.returncode == 0, start.stdout + start.stderr
    try:
        yield f"127.0.0.1:{port}", env
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


def _rows(run: Path, upto: int | None = None) -> list[tuple[int, str, str]]:
    """metrics.csv's (step, metric, value) rows, up to step `upto`."""
    with open(run / "train" / "metrics.csv") as f:
        rows = [(int(r["step"]), r["metric"], r["value"]) for r in csv.DictReader(f)]
    return [r for r in rows if upto is None or r[0] <= upto]


def _checkpoint_step(run: Path) -> int:

    return int(read_checkpoint(run / "train" / "checkpoint.pt")["step"])


def test_a_ray_sweep_stopped_and_resumed_runs_every_cell_once(tmp_path, spec, ray_head):
    address, env = ray_head
    data = lift_sized_dataset(tmp_path / "lift.hdf5", spec)
    out = tmp_path / "study"
    argv = [sys.executable, "-m", "fdq_experiments.study", "run", "--dataset", f"sparse={data}", "--task", "lift",
            "--algos", "td3_bc", "--rates", "0", "--fractions", "1", "--seeds", ",".join(map(str, SEEDS)),
            "--steps", "1200", "--eval-episodes", "1", "--eval-interval", "400", "--checkpoint-interval", "400", "--backend", "ray",
            "--address", address, "--out", str(out)]
    runs = [out / f"sparse/td3_bc/pre0/frac1/seed{s}" for s in SEEDS]

    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:  # stop it once one run has finished and the next has checkpointed
        deadline = time.monotonic() + 600
        while proc.poll() is None and time.monotonic() < deadline:
            finished = [r for r in runs if (r / "result.json").exists()]
            cut = [r for r in runs if r not in finished and (r / "train" / "checkpoint.pt").exists()]
            if finished and cut:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the sweep ended before it could be stopped:\n" + proc.communicate()[0]
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, output
    assert "fdq-study: interrupted (SIGTERM); finished runs and checkpoints kept" in output, output
    done_before = {r: (r / "result.json").stat().st_mtime_ns for r in runs if (r / "result.json").exists()}
    assert 0 < len(done_before) < len(SEEDS), output
    time.sleep(3)  # a cancelled run, had it gone on, would write its result now
    assert {r for r in runs if (r / "result.json").exists()} == set(done_before), "a run went on after the stop"
    # what the cut runs logged up to their checkpoints: a resumed run keeps it (its steps/s timings
    # included), a run trained again from step 0 would write it anew
    kept = {r: _rows(r, _checkpoint_step(r)) for r in runs if r not in done_before and (r / "train" / "checkpoint.pt").exists()}
    assert kept and all(kept.values())

    again = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"{len(SEEDS) - len(done_before)} runs to do" in again.stdout
    for r in runs:
        result = json.loads((r / "result.json").read_text())
        assert result["cell"]["seed"] == int(r.name.removeprefix("seed"))
        rows = _rows(r)
        keys = [(step, metric) for step, metric, _ in rows]
        assert len(keys) == len(set(keys)) and max(keys)[0] == 1200, r  # every step's metrics once
    for r, before in kept.items():
        assert _rows(r, before[-1][0]) == before, f"{r} trained again from step 0 instead of resuming"
    assert {r: (r / "result.json").stat().st_mtime_ns for r in done_before} == done_before  # not rerun
