"""Adroit (issue 39): the hand tasks run here (gymnasium-robotics on mujoco 3), and Adroit data in the
layouts users have, D4RL's HDF5 (no next_observations, infos/* beside) and Minari's, trains with
fdq-train and evaluates on the task it names."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data.formats import read_dataset
from fdq_core.data.minari import read_minari, write_minari
from fdq_core.envs.gym_tasks import TaskEnv, evaluate

TOY = ["--steps", "4", "--batch-size", "16", "--log-interval", "2", "--no-progress", "--eval-episodes", "1"]
SIZES = {"pen": (45, 24), "door": (39, 28), "hammer": (46, 26), "relocate": (39, 30)}


@pytest.mark.parametrize("name", sorted(SIZES))
def test_each_adroit_task_runs_with_d4rls_sizes_and_200_step_episodes(name):
    env = TaskEnv(name)
    assert (env.obs_dim, env.act_dim, env.horizon) == (*SIZES[name], 200)
    first = env.reset(3)
    np.testing.assert_array_equal(env.reset(3), first)
    obs, reward, terminated, _ = env.step(np.zeros(env.act_dim))
    assert obs.shape == (SIZES[name][0],) and np.isfinite(reward) and not terminated
    env.close()


def write_d4rl_pen(path, episodes: int = 2, steps: int = 100) -> np.ndarray:
    """A file in D4RL's pen layout: rows of 45-D states and 24-D actions in [-1, 1], a timeout on each
    episode's last row, no terminals, and the simulator states under infos/ (which fdq does not read)."""
    rng = np.random.default_rng(0)
    n = episodes * steps
    obs = rng.normal(size=(n, 45)).astype(np.float32)
    timeouts = np.zeros(n, bool)
    timeouts[steps - 1::steps] = True
    with h5py.File(path, "w") as f:
        f["observations"], f["actions"] = obs, rng.uniform(-1, 1, (n, 24)).astype(np.float32)
        f["rewards"], f["terminals"], f["timeouts"] = rng.normal(size=n).astype(np.float32), np.zeros(n, bool), timeouts
        f["infos/qpos"], f["infos/qvel"] = np.zeros((n, 30)), np.zeros((n, 30))
        f["infos/desired_orien"] = np.zeros((n, 4))
        f.attrs["env"] = "pen-human-v1"
    return obs


def test_a_d4rl_adroit_file_trains_and_evaluates_on_its_task(tmp_path, capsys):
    obs = write_d4rl_pen(tmp_path / "pen-human-v1.hdf5")
    ds, _ = read_dataset(tmp_path / "pen-human-v1.hdf5")
    # d4rl.qlearning_dataset's rule: each episode's last (timed-out) row has no s' and is dropped
    assert (len(ds), ds.obs_dim, ds.act_dim) == (198, 45, 24) and ds.attrs["source_format"] == "d4rl"
    np.testing.assert_array_equal(ds.next_observations[:99], obs[1:100])
    assert ds.episode_returns().shape == (2,)
    assert train_main(["--dataset", str(tmp_path / "pen-human-v1.hdf5"), "--algo", "iql", "--eval", "pen",
                       "--eval-horizon", "20", "--out", str(tmp_path / "run"), *TOY]) == 0
    summary = json.loads((out := capsys.readouterr().out)[out.index("{"):])
    assert summary["eval/episode_length"] == 20.0


def test_a_minari_adroit_dataset_records_its_env_and_evaluates_on_it(tmp_path, capsys):
    obs = write_d4rl_pen(tmp_path / "pen.hdf5", episodes=2, steps=30)
    ds, _ = read_dataset(tmp_path / "pen.hdf5")
    ds.attrs["env_id"] = "AdroitHandPen-v1"
    folder = write_minari(ds, "test/pen/toy-v0", root=tmp_path / "minari")
    back = read_minari(folder)
    spec = json.loads(back.attrs["env_spec"])
    assert spec["id"] == "AdroitHandPen-v1" and "gymnasium_robotics" in spec["entry_point"]
    np.testing.assert_allclose(back.observations[:29], obs[:29])
    assert train_main(["--dataset", str(folder), "--algo", "td3_bc", "--eval", "dataset", "--eval-horizon", "10",
                       "--out", str(tmp_path / "run"), *TOY]) == 0
    summary = json.loads((out := capsys.readouterr().out)[out.index("{"):])
    assert summary["eval/episode_length"] == 10.0


def test_a_policy_that_does_nothing_scores_the_same_on_the_same_seeds():
    still = {name: evaluate("door", lambda o: np.zeros(28), episodes=2, seed=1000) for name in ("a", "b")}
    assert still["a"] == still["b"] and still["a"]["eval/episode_length"] == 200.0
