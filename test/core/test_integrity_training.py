"""Faults in training: a damaged or foreign checkpoint, a run that diverges, bad numeric settings and a
full disk each end in one line and exit 2, and nothing non-finite is ever checkpointed or exported."""

from __future__ import annotations

import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fdq_core.checkpoints import CheckpointError, read_checkpoint
from fdq_core.cli import rank_main, train_main
from fdq_core.data import write_hdf5
from fdq_core.data.dataset import Normalizer
from fdq_core.export import NonFinitePolicyError, export_policy
from fdq_core.training import TrainConfig, Trainer
from helpers import linear_system_dataset

SMALL = {"hidden_sizes": [16, 16]}


def config(**kw) -> TrainConfig:
    base = dict(algo="td3_bc", total_steps=40, pretrain_rate=0.25, batch_size=32, log_interval=5,
                checkpoint_interval=20, progress=False, monitor=False, algo_params=SMALL)
    return TrainConfig(**{**base, **kw})


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def stopped_at_20(out: Path) -> Trainer:
    trainer = Trainer(config(), linear_system_dataset(300), out)
    inner = trainer.algo.update
    trainer.algo.update = lambda b: (trainer.request_stop() if trainer.step + 1 >= 20 else None, inner(b))[1]
    trainer.run()
    return trainer


def weights(out: Path) -> list[np.ndarray]:
    return [t.numpy().copy() for t in read_checkpoint(out / "checkpoint.pt")["algo"]["actor"].values()]


def test_a_checkpoint_with_flipped_bits_is_refused_or_resumes_exactly(tmp_path: Path) -> None:
    """Before: one flipped bit resumed silently with exit 0, the losses went NaN and the exported policy
    commanded NaN. Now every flip is refused by the checkpoint's content hash (or lands where no reader
    looks, and the run resumes to the uninterrupted run's weights)."""
    Trainer(config(), linear_system_dataset(300), tmp_path / "whole").run()
    reference = weights(tmp_path / "whole")
    stopped_at_20(tmp_path / "base")
    clean = (tmp_path / "base" / "checkpoint.pt").read_bytes()
    rng = np.random.default_rng(3)
    outcome = {"refused": 0, "identical": 0}
    for k, offset in enumerate(sorted(int(o) for o in rng.integers(0, len(clean), 24))):
        run = tmp_path / f"flip{k}"
        run.mkdir()
        data = bytearray(clean)
        data[offset] ^= 1 << int(rng.integers(0, 8))
        (run / "checkpoint.pt").write_bytes(bytes(data))
        try:
            Trainer(config(), linear_system_dataset(300), run).run()
        except CheckpointError as exc:
            assert "checkpoint.pt" in str(exc) and "\n" not in str(exc)
            outcome["refused"] += 1
            continue
        assert all(np.array_equal(a, b) for a, b in zip(weights(run), reference, strict=True)), offset
        outcome["identical"] += 1
    assert outcome["refused"] >= 20, outcome  # the payload is almost all of the file


def test_a_foreign_or_truncated_checkpoint_is_one_line_for_train_and_rank(tmp_path: Path, capsys) -> None:
    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    run = tmp_path / "run"
    run.mkdir()
    for blob in (b"not a checkpoint at all", b""):
        (run / "checkpoint.pt").write_bytes(blob)
        assert train_main(["--dataset", str(data), "--out", str(run), "--steps", "10", "--no-progress"]) == 2
        assert "not a readable training checkpoint" in one_line(capsys)
        assert rank_main(["--dataset", str(data), "--run", str(run)]) == 2
        assert "not a readable training checkpoint" in one_line(capsys)
    # A real checkpoint cut short (torch's reader raised a bare "[Errno 22] Invalid argument"): named.
    argv = ["--dataset", str(data), "--out", str(tmp_path / "real"), "--steps", "10", "--batch-size", "32",
            "--no-progress", "--no-monitor", "--set", "hidden_sizes=[16, 16]"]
    assert train_main(argv) == 0
    real = (tmp_path / "real" / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(real[: len(real) // 2])
    assert train_main(["--dataset", str(data), "--out", str(run), "--steps", "10", "--no-progress"]) == 2
    err = one_line(capsys)
    assert "not a readable training checkpoint" in err and str(run / "checkpoint.pt") in err, err
    with pytest.raises(SystemExit) as exit_:  # (a torch traceback before)
        rank_main(["--dataset", str(data), "--run", str(tmp_path / "real"), "--samples", "0"])
    assert exit_.value.code == 2 and "--samples must be at least 2" in capsys.readouterr().err
    torch.save({"weights": torch.zeros(3)}, run / "checkpoint.pt")  # some other program's checkpoint
    assert train_main(["--dataset", str(data), "--out", str(run), "--steps", "10", "--no-progress"]) == 2
    assert "not an offline training run's checkpoint" in one_line(capsys)


def test_a_diverging_run_stops_in_one_line_keeps_a_finite_checkpoint_and_exports_nothing(tmp_path, capsys):
    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    out = tmp_path / "run"
    argv = ["--dataset", str(data), "--out", str(out), "--steps", "60", "--batch-size", "32", "--log-interval", "5",
            "--checkpoint-interval", "5", "--pretrain-rate", "0", "--no-progress", "--no-monitor",
            "--set", "hidden_sizes=[16, 16]", "--set", "critic_lr=1e6", "--set", "actor_lr=1e6"]
    assert train_main(argv) == 2
    err = one_line(capsys)
    assert "training diverged by step" in err and "nothing is exported" in err, err
    assert not (out / "policy.pt2").exists() and not (out / "policy_best.pt2").exists()
    if (out / "checkpoint.pt").exists():  # what is kept is finite
        state = read_checkpoint(out / "checkpoint.pt")
        assert all(torch.isfinite(t).all() for t in state["algo"]["critic"].values())


@pytest.mark.parametrize("flag, value, expect", [
    ("--reward-scale", "nan", "reward_scale is nan"),
    ("--checkpoint-interval", "0", "checkpoint_interval is 0"),
    ("--log-interval", "0", "log_interval is 0"),
    ("--heldout-fraction", "2", "heldout_fraction is 2"),
    ("--set", "critic_lr=.inf", "critic_lr is inf"),
])
def test_bad_numeric_settings_are_refused_before_a_run_folder_exists(tmp_path, capsys, flag, value, expect):
    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    out = tmp_path / "run"
    assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "10", flag, value]) == 2
    assert expect in one_line(capsys)
    assert not out.exists()


def test_a_policy_that_commands_nan_is_never_exported(tmp_path: Path) -> None:
    actor = torch.nn.Sequential(torch.nn.Linear(4, 2), torch.nn.Tanh())
    normalizer = Normalizer.fit(np.random.default_rng(0).normal(size=(50, 4)))
    with torch.no_grad():
        actor[0].weight[0, 0] = float("nan")
    with pytest.raises(NonFinitePolicyError, match="NaN or infinite weights"):
        export_policy(actor, normalizer, tmp_path / "p.pt2", {"act_dim": 2})
    with torch.no_grad():
        actor[0].weight[0, 0] = 1.0
    probe = np.full((3, 4), np.inf, np.float32)  # finite weights, but states where it commands NaN
    with pytest.raises(NonFinitePolicyError, match="for 3 of 3 checked states"):
        export_policy(actor, normalizer, tmp_path / "p.pt2", {"act_dim": 2}, probe=probe)
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_during_a_checkpoint_is_one_line_and_keeps_the_last_one(tmp_path: Path) -> None:
    """RLIMIT_FSIZE below a checkpoint's size: the write fails as a full disk does (EFBIG / ENOSPC)."""
    from fdq_ros.nodes.runtime import child_env

    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "fdq_core.cli", "--dataset", str(data), "--out", str(out), "--steps", "40",
            "--batch-size", "32", "--checkpoint-interval", "20", "--pretrain-rate", "0.25", "--log-interval", "5",
            "--no-progress", "--no-monitor",
            "--set", "hidden_sizes=[16, 16]"]
    stopped_at_20(out)  # a run with a checkpoint at step 20 (same settings as argv)
    before = (out / "checkpoint.pt").read_bytes()
    limit = len(before) // 2

    def small_disk() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.run(argv, env=child_env(), capture_output=True, text=True, timeout=300, preexec_fn=small_disk)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "File too large" in lines[0] and "checkpoint.pt" in lines[0] and "last complete checkpoint" in lines[0]
    assert (out / "checkpoint.pt").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".checkpoint")], "a temp file was left"
    assert subprocess.run(argv, env=child_env(), capture_output=True, text=True, timeout=300).returncode == 0


@pytest.mark.parametrize("setting, says", [("n_critics=0", "n_critics must be >= 1"),
                                           ("hidden_sizes=[0]", "every hidden size >= 1"),
                                           ("gamma=2", "gamma and tau must be in (0, 1]"),
                                           ("tau=-1", "gamma and tau must be in (0, 1]")])
def test_an_impossible_algorithm_setting_is_one_line_and_writes_nothing(tmp_path, capsys, setting, says):
    """Before: n_critics=0 ended in a ZeroDivisionError traceback with config.yaml and metrics.csv written."""
    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    out = tmp_path / "run"
    assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "10", "--no-progress",
                       "--set", setting]) == 2
    assert says in one_line(capsys)
    assert not out.exists() or not any(out.iterdir())
