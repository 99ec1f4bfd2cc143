"""Reward-free exploration (fdq_core/algos/explorers.py, `fdq-train-online --intrinsic`): each
intrinsic reward is higher where the module has not been trained, the agent learns from it alone, and
the buffer keeps the task's own reward, so the run's replay file is an ExoRL-style dataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fdq_core.algos.explorers import EXPLORERS, ExplorerConfig
from fdq_core.batch import Batch
from fdq_core.data.hdf5 import read_hdf5
from fdq_core.online import OnlineConfig, OnlineTrainer


def _batch(rng: np.random.Generator, n: int, shift: float) -> Batch:
    """Transitions of s' = 0.9 s + 0.1 a + shift, states around `shift`."""
    obs = rng.normal(shift, 1.0, (n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
    t = torch.as_tensor
    return Batch(t(obs), t(act), torch.zeros(n), t(0.9 * obs + 0.1 * act + shift), torch.zeros(n))


@pytest.mark.parametrize("name", sorted(EXPLORERS))
def test_the_intrinsic_reward_is_higher_where_the_explorer_has_not_been(name: str) -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    explorer = EXPLORERS[name](4, 4, ExplorerConfig(hidden_sizes=(64, 64), lr=1e-3))
    seen = _batch(rng, 256, 0.0)
    for _ in range(300):
        explorer.update(seen)
    familiar = explorer.reward(_batch(rng, 256, 0.0)).mean()  # new draws of what it was trained on
    novel = explorer.reward(_batch(rng, 256, 3.0)).mean()
    assert novel > 2 * familiar, (float(novel), float(familiar))


def test_a_reward_free_run_learns_from_the_intrinsic_reward_and_keeps_the_tasks_own(tmp_path) -> None:
    config = OnlineConfig(algo="td3", env="pendulum", total_steps=600, start_steps=250, batch_size=32,
                          log_interval=50, eval_interval=0, eval_episodes=1, checkpoint_interval=200,
                          progress=False, algo_params={"hidden_sizes": [32, 32]}, intrinsic="rnd")
    OnlineTrainer(config, tmp_path).run()
    data = read_hdf5(tmp_path / "replay.hdf5")
    theta = np.arctan2(data.observations[:, 1], data.observations[:, 0])
    env_reward = -(theta ** 2 + 0.1 * data.observations[:, 2] ** 2 + 0.001 * (2 * data.actions[:, 0]) ** 2)
    np.testing.assert_allclose(data.rewards, env_reward, atol=1e-4)  # Pendulum's own reward, not RND's
    assert data.attrs["intrinsic"] == "rnd"
    # the critic learned the positive intrinsic reward: its Q-values are above 0, where Pendulum's are all below
    q = [float(line.split(",")[2]) for line in (tmp_path / "metrics.csv").read_text().splitlines()
         if ",charts/q_mean," in line]
    assert q and q[-1] > 0, q


def test_deepmind_control_runs_online_as_exorl_makes_its_tasks(tmp_path) -> None:
    config = OnlineConfig(algo="td3", env="walker_walk", total_steps=1100, start_steps=1000, batch_size=32,
                          eval_interval=0, eval_episodes=1, log_interval=100, progress=False,
                          algo_params={"hidden_sizes": [32, 32]}, intrinsic="icm")
    result = OnlineTrainer(config, tmp_path).run()
    data = read_hdf5(tmp_path / "replay.hdf5")
    assert (data.obs_dim, data.act_dim, len(data)) == (24, 6, 1100)
    assert data.terminals.sum() == 0 and data.timeouts[999] and data.timeouts.sum() == 2  # 1000-step episodes
    assert 0 <= data.rewards.min() and data.rewards.max() <= 1  # walker walk's reward
    assert data.attrs["env_id"] == "dm_control/walker_walk"
    assert result.final_metrics["eval/episode_length"] == 1000
