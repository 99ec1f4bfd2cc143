"""The behaviour-cloning baselines (bc, filtered_bc): they clone the dataset's actions, filtered BC
only those of successful episodes, pretraining is refused for them with a message, and the study runs
them at rate 0 beside the offline-RL cells."""

import json

import numpy as np
import pytest
import torch

from fdq_core.algos import ALGORITHMS
from fdq_core.cli import train_main
from fdq_core.data import DatasetError, TransitionDataset, write_hdf5
from fdq_core.training import TrainConfig, Trainer
from helpers import make_algo


def two_behaviours(episodes=40, length=10, obs_dim=3, seed=0):
    """Even episodes succeed (end in a terminal) with action +0.5, odd ones time out with -0.5, on
    the same state distribution: BC learns the mean (0), filtered BC the successful action."""
    rng = np.random.default_rng(seed)
    n = episodes * length
    obs = rng.normal(size=(n, obs_dim))
    episode = np.arange(n) // length
    act = np.where(episode % 2 == 0, 0.5, -0.5)[:, None].repeat(2, axis=1)
    last = np.arange(n) % length == length - 1
    terminals, timeouts = last & (episode % 2 == 0), last & (episode % 2 == 1)
    return TransitionDataset(obs, act, terminals.astype(float), obs, terminals, timeouts)


def test_successful_episodes_keeps_exactly_the_episodes_that_end_in_a_terminal():
    data = two_behaviours(episodes=6, length=4)
    kept = data.successful_episodes()
    assert len(kept) == 12 and (kept.actions == 0.5).all() and kept.terminals.sum() == 3
    assert kept.attrs["episode_filter"] == "success"
    none = TransitionDataset(data.observations, data.actions, data.rewards, data.next_observations,
                             np.zeros(len(data), bool), data.terminals | data.timeouts)
    with pytest.raises(DatasetError, match="no episode .* ends in a terminal"):
        none.successful_episodes()


@pytest.mark.parametrize("loss", ["mse", "gaussian"])
def test_bc_regresses_the_dataset_actions(loss):
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(2000, 3))
    act = np.tanh(obs[:, :2] * 0.8)
    data = TransitionDataset(obs, act, np.zeros(2000), obs, np.zeros(2000, bool), np.zeros(2000, bool))
    algo, sampler = make_algo("bc", data, hidden_sizes=(64, 64), actor_lr=1e-3, loss=loss)
    critic = [p.clone() for p in algo.critic.parameters()]
    batch = sampler.sample(512)
    before = ((algo.act(batch.observations) - batch.actions) ** 2).mean()
    for _ in range(400):
        algo.update(sampler.sample(128))
    after = ((algo.act(batch.observations) - batch.actions) ** 2).mean()
    assert after < 0.1 * before
    assert all(torch.equal(a, b) for a, b in zip(critic, algo.critic.parameters(), strict=True))


def train_toy(algo, data, out, **kw):
    config = TrainConfig(algo=algo, total_steps=300, pretrain_rate=0.0, batch_size=64, log_interval=100,
                         progress=False, algo_params={"hidden_sizes": [32, 32], "actor_lr": 3e-3}, **kw)
    trainer = Trainer(config, data, out)
    assert trainer.run().finished
    return trainer


@pytest.mark.parametrize(("algo", "kw", "expected"), [
    ("bc", {}, 0.0),
    ("filtered_bc", {}, 0.5),
    ("bc", {"episode_filter": "success"}, 0.5),
    ("filtered_bc", {"episode_filter": "all"}, 0.0),
])
def test_filtered_bc_clones_the_successful_episodes_only(algo, kw, expected, tmp_path):
    data = two_behaviours()
    trainer = train_toy(algo, data, tmp_path, **kw)
    actions = trainer.policy_fn()(data.observations[:200])
    assert abs(actions.mean() - expected) < 0.15
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episode_filter"] == ("success" if expected else "all")
    assert summary["transitions"] == (200 if expected else 400)
    assert not (tmp_path / "monitor.pt2").exists()  # no trained trunk to monitor with
    assert (tmp_path / "policy.pt2").exists()


@pytest.mark.parametrize("name", [n for n in ALGORITHMS if not ALGORITHMS[n].uses_q_network])
@pytest.mark.parametrize("kw", [{"pretrain_rate": 0.1}, {"algo_params": {"joint_loss_weight": 1.0}}])
def test_pretraining_is_refused_for_the_baselines(name, kw):
    with pytest.raises(ValueError, match="trains no Q-network"):
        TrainConfig(algo=name, **{"pretrain_rate": 0.0, **kw})


def test_fdq_train_defaults_the_baselines_to_no_pretraining_and_refuses_a_rate(tmp_path, capsys):
    path = write_hdf5(tmp_path / "d.hdf5", two_behaviours())
    toy = ["--steps", "20", "--batch-size", "32", "--set", "hidden_sizes=[16, 16]", "--no-progress", "--no-monitor"]
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "bc"), "--algo", "bc", *toy]) == 0
    summary = json.loads((tmp_path / "bc" / "summary.json").read_text())
    assert summary["pretrain_steps"] == 0
    capsys.readouterr()
    out = tmp_path / "refused"
    assert train_main(["--dataset", str(path), "--out", str(out), "--algo", "filtered_bc",
                       "--pretrain-rate", "0.1", *toy]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "trains no Q-network" in err and "pretrain_rate 0" in err
    assert not out.exists()
    # The default rate stays the method's for the offline-RL algorithms.
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "td"), "--algo", "td3_bc", *toy]) == 0
    assert json.loads((tmp_path / "td" / "summary.json").read_text())["pretrain_steps"] == 2
