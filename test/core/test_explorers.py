"""Reward-free exploration (fdq_core/algos/explorers.py, `fdq-train-online --intrinsic`): each
intrinsic reward is higher where the module has not been trained, the agent learns from it alone, and
the buffer keeps the task's own reward, so the run's replay file is an ExoRL-style dataset."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fdq_core.algos.explorers import EXPLORERS, ExplorerConfig
from fdq_core.batch import Batch
from fdq_core.data.dataset import DatasetError
from fdq_core.data.hdf5 import read_hdf5
from fdq_core.online import OnlineConfig, OnlineTrainer


def _batch(rng: np.random.Generator, n: int, shift: float, skills: int = 0) -> Batch:
    """Transitions of s' = 0.9 s + 0.1 a + shift, states around `shift` (with a one-hot skill each, for SMM)."""
    obs = rng.normal(shift, 1.0, (n, 4)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
    nxt = 0.9 * obs + 0.1 * act + shift
    if skills:
        z = np.eye(skills, dtype=np.float32)[rng.integers(skills, size=n)]
        obs, nxt = np.concatenate([obs, z], 1), np.concatenate([nxt, z], 1)
    t = torch.as_tensor
    return Batch(t(obs), t(act), torch.zeros(n), t(nxt), torch.zeros(n))


@pytest.mark.parametrize("name", sorted(set(EXPLORERS) - {"diayn", "proto"}))  # they reward skills, coverage: below
def test_the_intrinsic_reward_is_higher_where_the_explorer_has_not_been(name: str) -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    explorer = EXPLORERS[name](4, 4, ExplorerConfig(hidden_sizes=(64, 64), lr=1e-3))
    k = explorer.skill_dim
    seen = _batch(rng, 256, 0.0, k)
    for _ in range(300):
        explorer.update(seen)
    familiar = explorer.reward(_batch(rng, 256, 0.0, k)).mean()  # new draws of what it was trained on
    novel = explorer.reward(_batch(rng, 256, 3.0, k)).mean()
    assert novel > 2 * familiar, (float(novel), float(familiar))


def test_diayns_reward_is_higher_where_the_state_tells_the_skill() -> None:
    """Skill k's states lie around 3k: once q(z | s') has learned that, a transition of skill k into its own
    region earns more than the same transition labelled with another skill, and log |Z| at the most."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    explorer = EXPLORERS["diayn"](4, 4, ExplorerConfig(hidden_sizes=(64, 64), lr=1e-3, diayn_skills=4))

    def batch(relabel: int = 0) -> Batch:
        z = rng.integers(4, size=256)
        b = _batch(rng, 256, 0.0, 0)
        nxt = b.next_observations + torch.as_tensor(3.0 * z[:, None], dtype=torch.float32)
        skill = torch.as_tensor(np.eye(4, dtype=np.float32)[(z + relabel) % 4])
        return Batch(torch.cat([b.observations, skill], 1), b.actions, b.rewards, torch.cat([nxt, skill], 1), b.dones)

    for _ in range(300):
        explorer.update(batch())
    own, other = explorer.reward(batch()), explorer.reward(batch(relabel=1))
    assert own.mean() > other.mean() + 2 and own.max() <= np.log(4) + 1e-5, (float(own.mean()), float(other.mean()))


def test_protos_reward_is_higher_for_states_spread_wide_than_for_states_bunched_together() -> None:
    """Proto's reward is the distance to the k-th nearest recent candidate (a particle entropy estimate):
    a batch covering a wide region earns more than one bunched at a point, whatever was seen before."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    explorer = EXPLORERS["proto"](4, 4, ExplorerConfig(lr=1e-3, proto_count=64, proto_queue=256))
    for _ in range(100):
        explorer.update(_batch(rng, 256, 0.0))
        explorer.reward(_batch(rng, 256, 0.0))

    def bunched(spread: float) -> Batch:
        b = _batch(rng, 256, 0.0)
        centre = b.next_observations[:1]
        return Batch(b.observations, b.actions, b.rewards, centre + spread * (b.next_observations - centre), b.dones)

    wide = torch.stack([explorer.reward(bunched(1.0)).mean() for _ in range(4)]).mean()
    tight = torch.stack([explorer.reward(bunched(0.01)).mean() for _ in range(4)]).mean()
    assert wide > 5 * tight, (float(wide), float(tight))


def _q_means(run) -> list[float]:
    return [float(line.split(",")[2]) for line in (run / "metrics.csv").read_text().splitlines()
            if ",charts/q_mean," in line]


def test_a_reward_free_run_learns_from_the_intrinsic_reward_and_keeps_the_tasks_own(tmp_path) -> None:
    runs = {}
    for intrinsic in ("rnd", "none"):
        config = OnlineConfig(algo="td3", env="pendulum", total_steps=600, start_steps=250, batch_size=32,
                              log_interval=50, eval_interval=0, eval_episodes=1, checkpoint_interval=200,
                              progress=False, algo_params={"hidden_sizes": [32, 32]}, intrinsic=intrinsic)
        runs[intrinsic] = tmp_path / intrinsic
        OnlineTrainer(config, runs[intrinsic]).run()
    data = read_hdf5(runs["rnd"] / "replay.hdf5")
    theta = np.arctan2(data.observations[:, 1], data.observations[:, 0])
    env_reward = -(theta ** 2 + 0.1 * data.observations[:, 2] ** 2 + 0.001 * (2 * data.actions[:, 0]) ** 2)
    np.testing.assert_allclose(data.rewards, env_reward, atol=1e-4)  # Pendulum's own reward, not RND's
    assert data.attrs["intrinsic"] == "rnd"
    # the critic learned the small positive intrinsic reward, not Pendulum's costs (every step's below 0):
    # the same run without it ends with Q-values far below
    rnd, vanilla = _q_means(runs["rnd"]), _q_means(runs["none"])
    assert rnd[-1] > vanilla[-1] + 2 and rnd[-1] > -1, (rnd, vanilla)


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
    # each transition's simulator state is kept, so the file relabels for any walker task, as ExoRL's do
    from fdq_core.data.formats import read_dataset

    same = read_dataset(tmp_path / "replay.hdf5", reward_task="walker_walk")[0]
    np.testing.assert_allclose(same.rewards, data.rewards, atol=1e-6)
    run = read_dataset(tmp_path / "replay.hdf5", reward_task="walker_run")[0]
    assert run.attrs["reward_task"] == "walker_run" and 0 <= run.rewards.min() and run.rewards.max() <= 1
    assert not np.allclose(run.rewards, data.rewards)
    with pytest.raises(DatasetError, match="simulator state has 4 values"):
        read_dataset(tmp_path / "replay.hdf5", reward_task="point_mass_maze_reach_top_right")


def test_smm_conditions_the_agent_on_a_skill_per_episode_and_its_files_on_the_state_alone(tmp_path) -> None:
    from fdq_core.inference import LoadedPolicy

    config = OnlineConfig(algo="td3", env="pendulum", total_steps=1000, start_steps=250, batch_size=32,
                          log_interval=100, eval_interval=0, eval_episodes=1, checkpoint_interval=200,
                          progress=False, algo_params={"hidden_sizes": [32, 32]}, intrinsic="smm")
    trainer = OnlineTrainer(config, tmp_path)
    trainer.run()
    seen = trainer.buffer.data["observations"]
    assert seen.shape[1] == 3 + 4  # Pendulum's state and a one-hot skill
    per_episode = seen[:, 3:].reshape(5, 200, 4)  # five 200-step episodes, one skill each
    assert torch.all(per_episode.sum(-1) == 1) and torch.all(per_episode == per_episode[:, :1])
    assert len({int(z) for z in per_episode[:, 0].argmax(-1)}) > 1, "every episode drew the same skill"
    data = read_hdf5(tmp_path / "replay.hdf5")
    assert data.obs_dim == 3 and np.array_equal(data.observations, seen[:, :3].numpy())
    action = LoadedPolicy(tmp_path / "policy.pt2")(data.observations[0])  # a policy of the state alone
    assert np.shape(action) == (1,)
