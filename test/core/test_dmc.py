"""ExoRL's DeepMind Control side (issue 39): walker walk made as ExoRL makes it, an ExoRL episode
recorded from it (physics states included) relabels to the rewards the env gave, and fdq-train trains
on the relabelled folder and evaluates on the task."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data.dataset import DatasetError
from fdq_core.data.exorl import read_exorl
from fdq_core.data.hdf5 import write_hdf5
from fdq_core.envs import dmc
from helpers import write_walker_episodes


def test_walker_walk_is_exorls_flat_24_d_state_6_d_action_1000_step_task():
    env = dmc.DMCEnv("walker_walk")
    assert (env.obs_dim, env.act_dim) == (24, 6)
    first = env.reset(5)
    np.testing.assert_array_equal(env.reset(5), first)  # a seed gives the same episode start
    steps, done = 0, False
    while not done:
        _, reward, terminated, truncated = env.step(np.zeros(6))
        steps, done = steps + 1, terminated or truncated
        assert 0.0 <= reward <= 1.0
    assert steps == 1000 and truncated and not terminated
    with pytest.raises(dmc.DMCError, match="not domain_task"):
        dmc.DMCEnv("walker_fly")


def test_an_exorl_episode_relabels_to_the_rewards_the_env_gave(tmp_path):
    rewards = write_walker_episodes(tmp_path / "buffer")[0]
    assert read_exorl(tmp_path).rewards.max() == 0.0  # as stored
    ds = read_exorl(tmp_path, reward_task="walker_walk")
    np.testing.assert_allclose(ds.rewards, rewards[1:], atol=1e-6)
    assert rewards[1:].std() > 0 and ds.attrs["reward_task"] == "walker_walk"
    with pytest.raises(DatasetError, match="not domain_task"):
        read_exorl(tmp_path, reward_task="walker_fly")


def test_fdq_train_relabels_an_exorl_folder_and_evaluates_on_the_task(tmp_path, capsys):
    write_walker_episodes(tmp_path / "rnd" / "buffer")
    assert train_main(["--dataset", str(tmp_path / "rnd"), "--reward-task", "walker_walk", "--algo", "td3_bc",
                       "--eval", "walker_walk", "--eval-episodes", "1", "--eval-horizon", "10",
                       "--steps", "4", "--batch-size", "8", "--log-interval", "2", "--no-progress",
                       "--out", str(tmp_path / "run")]) == 0
    captured = capsys.readouterr()
    assert "rewards relabelled for walker_walk" in captured.err
    summary = json.loads(captured.out[captured.out.index("{"):])
    assert 0.0 <= summary["eval/return_mean"] <= 10.0  # 10 steps of a reward in [0, 1]
    plain = write_hdf5(tmp_path / "plain.hdf5", read_exorl(tmp_path / "rnd"))  # no simulator states in it
    assert train_main(["--dataset", str(plain), "--reward-task", "walker_walk",
                       "--out", str(tmp_path / "run2")]) == 2
    assert "--reward-task relabels from stored simulator states" in capsys.readouterr().err


def test_point_mass_maze_is_exorls_four_room_task_seeded_from_the_top_left_room():
    from fdq_core.envs import point_mass_maze as maze

    env = dmc.DMCEnv("point_mass_maze_reach_bottom_right", seed=4)
    assert (env.obs_dim, env.act_dim, env.horizon) == (4, 2, 1000)
    starts = np.array([env.reset(seed) for seed in range(20)])
    assert (starts[:, 0] < -0.15).all() and (starts[:, 1] > 0.15).all() and (starts[:, 2:] == 0).all()
    np.testing.assert_array_equal(dmc.DMCEnv("point_mass_maze_reach_bottom_right").reset(3), starts[3])
    # the reward is the target's: 1 on it (no control), falling to 0 a few centimetres off
    states = np.array([[0.15, -0.15, 0, 0], [0.175, -0.15, 0, 0], [0.15, 0.15, 0, 0], [-0.15, 0.15, 0, 0]])
    on, near, *others = dmc.relabel("point_mass_maze_reach_bottom_right", states)
    assert on == pytest.approx(1.0) and 0.05 < near < 0.9 and others == pytest.approx([0, 0], abs=1e-6)
    np.testing.assert_allclose(dmc.relabel("point_mass_maze_reach_top_left", states), [0, 0, 0, 1], atol=1e-6)
    # the wall: pushing right from the top-left room's lower part stops at x = 0
    env.reset(0)
    env.env.physics.set_state(np.array([-0.2, 0.05, 0, 0]))
    for _ in range(300):
        obs = env.step(np.array([1.0, 0.0]))[0]
    assert -0.05 < obs[0] < 0.0, obs
    with pytest.raises(dmc.DMCError, match="point-mass maze task"):
        dmc.DMCEnv("point_mass_maze_reach_centre")
    assert set(maze.tasks()) == {"reach_top_left", "reach_top_right", "reach_bottom_left", "reach_bottom_right"}
