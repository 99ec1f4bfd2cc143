"""The training loop: the pretraining phase, checkpoints and what they refuse, the CLI."""

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from fdq_core.checkpoints import read_checkpoint, write_checkpoint
from fdq_core.data import write_hdf5
from fdq_core.metrics import feature_rank, read_metrics
from fdq_core.training import CheckpointError, TrainConfig, Trainer
from helpers import linear_system_dataset

SMALL = {"hidden_sizes": [32, 32]}


def config(**kw):
    base = dict(total_steps=40, pretrain_rate=0.25, batch_size=32, log_interval=5, checkpoint_interval=20,
                progress=False, algo_params=SMALL)
    return TrainConfig(**{**base, **kw})


@pytest.mark.parametrize("rate,steps,expected", [(0.0, 100, 0), (0.03, 100, 3), (0.1, 1000, 100), (0.3, 10, 3)])
def test_pretrain_steps_are_the_rate_share_of_the_budget(rate, steps, expected):
    assert TrainConfig(pretrain_rate=rate, total_steps=steps).pretrain_steps == expected


def test_phase_switches_at_the_pretraining_boundary(tmp_path):
    trainer = Trainer(config(total_steps=40, pretrain_rate=0.25), linear_system_dataset(500), tmp_path)
    phases = []
    pretrain, update = trainer.algo.pretrain_update, trainer.algo.update
    trainer.algo.pretrain_update = lambda b: (phases.append(("pretrain", trainer.step)), pretrain(b))[1]
    trainer.algo.update = lambda b: (phases.append(("train", trainer.step)), update(b))[1]
    trainer.run()
    assert [s for p, s in phases if p == "pretrain"] == list(range(10))
    assert [s for p, s in phases if p == "train"] == list(range(10, 40))
    series = read_metrics(tmp_path / "metrics.csv")
    assert series["pretrain/dynamics_loss"][0].max() <= 10
    assert series["losses/critic_loss"][0].min() > 10


@pytest.mark.parametrize("eval_interval,expected", [(15, [15, 30, 40]), (10, [20, 30, 40])])
def test_evaluations_follow_their_own_interval(tmp_path, eval_interval, expected):
    """Every eval_interval steps once RL runs (not only where a log row falls), and at the end."""
    steps = []

    def evaluator(policy_fn):
        steps.append(trainer.step)
        return {"eval/success_rate": 0.0}

    trainer = Trainer(config(total_steps=40, pretrain_rate=0.25, log_interval=4, eval_interval=eval_interval),
                      linear_system_dataset(300), tmp_path, evaluator=evaluator)
    trainer.run()
    assert steps == expected
    logged = read_metrics(tmp_path / "metrics.csv")["eval/success_rate"][0]
    assert logged.tolist() == expected


def test_vanilla_run_never_pretrains(tmp_path):
    trainer = Trainer(config(pretrain_rate=0.0), linear_system_dataset(300), tmp_path)
    trainer.algo.pretrain_update = lambda b: pytest.fail("pretraining ran in a vanilla run")
    assert trainer.run().finished


def test_pretraining_lowers_heldout_dynamics_mse(tmp_path):
    ds = linear_system_dataset(3000)
    untrained = Trainer(config(total_steps=1, pretrain_rate=0.0, algo_params={}), ds, tmp_path / "u")
    pretrained = Trainer(config(total_steps=600, pretrain_rate=0.999, algo_params={}, log_interval=100), ds, tmp_path / "p")
    before = untrained.algo.dynamics_mse(untrained.heldout_batch)
    pretrained.run()
    after = pretrained.algo.dynamics_mse(pretrained.heldout_batch)
    assert after < 0.2 * before
    series = read_metrics(tmp_path / "p" / "metrics.csv")["pretrain/heldout_dynamics_mse"][1]
    assert series[-1] < series[0]  # and the logged held-out curve shows it


def test_feature_rank_of_known_matrices():
    rng = np.random.default_rng(0)
    low_rank = torch.tensor(rng.normal(size=(512, 3)) @ rng.normal(size=(3, 64)))
    assert feature_rank(low_rank)["rank"] == 3
    assert feature_rank(torch.tensor(rng.normal(size=(512, 64))))["rank"] == 64


def test_checkpoint_of_other_sizes_is_refused(tmp_path):
    Trainer(config(), linear_system_dataset(300, obs_dim=5), tmp_path).run()
    with pytest.raises(CheckpointError, match="obs_dim=5.*obs_dim=6"):
        Trainer(config(), linear_system_dataset(300, obs_dim=6), tmp_path).run()


def test_checkpoint_of_other_settings_is_refused(tmp_path):
    Trainer(config(total_steps=20), linear_system_dataset(300), tmp_path).run()
    with pytest.raises(CheckpointError, match="different seed"):
        Trainer(config(total_steps=20, seed=3), linear_system_dataset(300), tmp_path).run()


def test_a_checkpoint_from_before_a_setting_was_added_resumes_with_it_at_its_default(tmp_path):
    """TD3's online exploration noise and the fraction order came after runs existed: their checkpoints
    still resume (and a run that sets a new setting to another value than its default is a different run)."""
    cfg = config(algo="td3_bc")
    stopped = Trainer(cfg, linear_system_dataset(300), tmp_path)
    inner = stopped.algo.update
    stopped.algo.update = lambda b: (stopped.request_stop() if stopped.step + 1 >= 25 else None, inner(b))[1]
    stopped.run()
    state = read_checkpoint(tmp_path / "checkpoint.pt")
    del state["config"]["algo"]["exploration_noise"]  # as written before the setting existed
    del state["config"]["train"]["fraction_order"]  # a run setting added later (ExoRL's front fractions)
    write_checkpoint(state, tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError, match="algo settings"):
        Trainer(config(algo="td3_bc", algo_params={**SMALL, "exploration_noise": 0.3}), linear_system_dataset(300),
                tmp_path).run()
    with pytest.raises(CheckpointError, match="fraction_order"):
        Trainer(dataclasses.replace(cfg, fraction_order="front"), linear_system_dataset(300), tmp_path).run()
    assert Trainer(cfg, linear_system_dataset(300), tmp_path).run().finished


def test_checkpoint_is_data_not_code(tmp_path):
    Trainer(config(), linear_system_dataset(300), tmp_path).run()
    state = read_checkpoint(tmp_path / "checkpoint.pt")  # raises if it held pickled code
    assert state["step"] == 40 and state["config"]["train"]["algo"] == "td3_bc"
    assert (tmp_path / "config.yaml").exists() and (tmp_path / "learning_curve.png").stat().st_size > 0


def test_unknown_algorithm_setting_is_an_error():
    with pytest.raises(ValueError, match="no setting.*'alhpa'"):
        Trainer(config(algo_params={"alhpa": 1.0}), linear_system_dataset(100), "/nonexistent-never-created")


def cli(*args, **kw):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), *sys.path])}
    return subprocess.Popen([sys.executable, "-m", "fdq_core.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_sigint_and_sigterm_save_and_rerun_resumes(tmp_path, sig):
    """One shutdown rule: either signal saves a checkpoint and stops (exit 128 + the signal), nothing half-written."""
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(500))
    out = tmp_path / "run"
    args = ["--dataset", str(data), "--out", str(out), "--steps", "100000", "--log-interval", "50",
            "--set", "hidden_sizes=[32, 32]", "--no-progress"]
    proc = cli(*args)
    deadline = time.monotonic() + 120
    while not (out / "metrics.csv").exists() or len((out / "metrics.csv").read_text().splitlines()) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "slow"
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig, err
    step = read_checkpoint(out / "checkpoint.pt")["step"]
    assert err.strip().endswith(f"fdq-train: interrupted ({sig.name}); checkpoint at step {step} kept: run the same "
                                "command again to resume") and "Traceback" not in err, err
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temp file was left behind"
    assert 0 < step < 100000
    args[args.index("100000")] = str(step + 20)
    proc = cli(*args)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "different total_steps" in err  # a budget change is a different run


def _rows(path):
    """metrics.csv rows without the one timing metric."""
    with open(path) as f:
        return [r for r in csv.DictReader(f) if r["metric"] != "charts/steps_per_s"]


@pytest.mark.parametrize("stop_at", [23, 20])  # inside a log interval (5 steps), and on its edge
def test_a_resumed_run_logs_the_same_metric_rows_as_an_uninterrupted_one(tmp_path, stop_at):
    Trainer(config(), linear_system_dataset(300), tmp_path / "a").run()
    stopped = Trainer(config(), linear_system_dataset(300), tmp_path / "b")
    inner = stopped.algo.update
    stopped.algo.update = lambda b: (stopped.request_stop() if stopped.step + 1 >= stop_at else None, inner(b))[1]
    assert not stopped.run().finished and stopped.step == stop_at
    assert Trainer(config(), linear_system_dataset(300), tmp_path / "b").run().finished
    assert _rows(tmp_path / "b" / "metrics.csv") == _rows(tmp_path / "a" / "metrics.csv")


def test_a_fraction_that_leaves_less_than_one_batch_is_refused(tmp_path):
    from fdq_core.data.dataset import DatasetError

    with pytest.raises(DatasetError, match=r"dataset_fraction 0.01 leaves 3 of the dataset's 300 transitions, fewer "
                                           r"than one batch \(32\)"):
        Trainer(config(dataset_fraction=0.01), linear_system_dataset(300), tmp_path / "run")
    assert not (tmp_path / "run").exists()  # refused before anything is written
    assert len(Trainer(config(dataset_fraction=0.2), linear_system_dataset(300), tmp_path / "ok").dataset) == 60
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(300))
    proc = cli("--dataset", str(data), "--out", str(tmp_path / "cli"), "--fraction", "0.00001", "--no-progress")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "fewer than one batch (256)" in err and "Traceback" not in err, err
    assert not (tmp_path / "cli").exists()


def test_cli_bad_dataset_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.hdf5"
    ds = linear_system_dataset(50)
    ds.rewards[3] = np.nan
    import h5py

    with h5py.File(bad, "w") as f:
        for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts"):
            f[k] = getattr(ds, k)
    proc = cli("--dataset", str(bad), "--out", str(tmp_path / "o"), "--steps", "10")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "'rewards' has 1 NaN/inf" in err and str(bad) in err
    assert not (tmp_path / "o" / "checkpoint.pt").exists()


def test_metrics_csv_is_long_format_with_namespaced_names(tmp_path):
    Trainer(config(), linear_system_dataset(300), tmp_path).run()
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    names = {r["metric"] for r in rows}
    assert {"pretrain/dynamics_loss", "pretrain/heldout_dynamics_mse", "losses/critic_loss", "losses/actor_loss"} <= names
    assert all(n.split("/")[0] in {"pretrain", "losses", "charts", "eval", "monitor"} for n in names)


def test_the_metrics_are_tensorboard_events_too(tmp_path):
    """TensorBoard is installed (requirements.txt) and reads the run's scalars back."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    Trainer(config(), linear_system_dataset(300), tmp_path).run()
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"pretrain/dynamics_loss", "losses/critic_loss"} <= tags
    with open(tmp_path / "metrics.csv") as f:
        logged = [r for r in csv.DictReader(f) if r["metric"] == "losses/critic_loss"]
    assert [e.step for e in events.Scalars("losses/critic_loss")] == [int(r["step"]) for r in logged]


def test_cosine_actor_schedule_decays_over_the_rl_phase_and_resumes_exactly(tmp_path):
    """The actor's learning rate is a function of the step: full at the start of RL, ~0 at the end,
    untouched during pretraining, and a resumed run follows it to the same weights."""
    seen = []
    trainer = Trainer(config(actor_lr_schedule="cosine", algo="iql"), linear_system_dataset(300), tmp_path / "a")
    update = trainer.algo.update
    trainer.algo.update = lambda b: (seen.append(trainer.algo.actor_optimizer.param_groups[0]["lr"]), update(b))[1]
    trainer.run()
    base = trainer.algo_config.actor_lr
    assert len(seen) == 30 and seen[0] == pytest.approx(base) and seen[-1] < 0.01 * base
    assert all(a > b for a, b in zip(seen, seen[1:], strict=False))

    stopped = Trainer(config(actor_lr_schedule="cosine", algo="iql"), linear_system_dataset(300), tmp_path / "b")
    inner = stopped.algo.update
    stopped.algo.update = lambda b: (stopped.request_stop() if stopped.step >= 24 else None, inner(b))[1]
    assert not stopped.run().finished
    resumed = Trainer(config(actor_lr_schedule="cosine", algo="iql"), linear_system_dataset(300), tmp_path / "b")
    assert resumed.run().finished
    for name in ("actor", "critic"):
        for p, q in zip(getattr(resumed.algo, name).parameters(), getattr(trainer.algo, name).parameters(), strict=True):
            assert torch.equal(p, q)


def test_unknown_actor_schedule_is_refused():
    with pytest.raises(ValueError, match="actor_lr_schedule"):
        TrainConfig(actor_lr_schedule="linear")


def test_no_final_evaluation_when_the_caller_measures_it(tmp_path):
    steps = []

    def evaluator(policy_fn):
        steps.append(trainer.step)
        return {"eval/success_rate": 0.0}

    trainer = Trainer(config(total_steps=40, pretrain_rate=0.25, eval_interval=10, eval_at_end=False),
                      linear_system_dataset(300), tmp_path, evaluator=evaluator)
    assert trainer.run().finished and (tmp_path / "policy.pt2").exists()
    assert steps == [20, 30]


@pytest.mark.parametrize("algo,standardised", [("bcq", False), ("td3_bc", True)])
def test_a_run_trains_on_the_states_its_algorithm_wants_and_records_it(tmp_path, algo, standardised):
    dataset = linear_system_dataset(300)
    trainer = Trainer(config(algo=algo, total_steps=10), dataset, tmp_path)
    moved = not np.allclose(trainer.normalizer(dataset.observations), dataset.observations)
    assert moved is standardised
    trainer.run()
    saved = read_checkpoint(tmp_path / "checkpoint.pt")["config"]["train"]
    assert saved["normalize_states"] is standardised  # resolved: the run says what it did


def test_running_a_finished_run_again_changes_nothing_and_returns_how_it_ended(tmp_path):
    """A sweep stopped after a run finished but before it stored its result runs it again: the run
    returns its final metrics and best as they were, and logs, exports and refits nothing anew."""
    dataset = linear_system_dataset(300)
    evaluator = lambda policy_fn: {"eval/return_mean": float(np.sum(policy_fn(dataset.observations[:4])))}  # noqa: E731
    first = Trainer(config(eval_interval=20), dataset, tmp_path, evaluator=evaluator).run()
    files = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in tmp_path.iterdir() if p.is_file()}
    again = Trainer(config(eval_interval=20), dataset, tmp_path, evaluator=evaluator).run()
    assert again.finished and again.step == first.step == 40
    assert again.final_metrics == first.final_metrics and again.best_eval == first.best_eval
    assert again.policy_path == tmp_path / "policy.pt2"
    assert {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in tmp_path.iterdir() if p.is_file()} == files


def test_a_dataset_smaller_than_one_batch_trains_with_a_warning_and_a_short_fraction_is_refused(tmp_path):
    """A whole dataset under one batch trained silently while a fraction leaving the same was refused."""
    from fdq_core.data.dataset import DatasetError

    with pytest.warns(UserWarning, match="it has 100 transitions, fewer than batch_size 256"):
        Trainer(config(batch_size=256), linear_system_dataset(100), tmp_path / "a")
    with pytest.raises(DatasetError, match="dataset_fraction 0.5 leaves 150 of the dataset's 300 transitions"):
        Trainer(config(batch_size=256, dataset_fraction=0.5), linear_system_dataset(300), tmp_path / "b")
