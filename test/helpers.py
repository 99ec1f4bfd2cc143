"""Small synthetic data for fast tests, a way to hold a tool mid-run (a FIFO it blocks on), and the
marker of the tests that need a CUDA GPU."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fdq_core.data import TransitionDataset, write_hdf5

# The tests that need a CUDA GPU (benchmarks/gpu_check.sh runs them where there is one).
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def linear_system_dataset(n: int = 2000, obs_dim: int = 5, act_dim: int = 2, seed: int = 0) -> TransitionDataset:
    """s' = A s + B a + noise, episodes of 50 steps ending in timeouts, reward = -|s|^2.

    Its dynamics are learnable in a few hundred steps, so pretraining must lower held-out MSE.
    """
    rng = np.random.default_rng(seed)
    a_mat = np.eye(obs_dim) * 0.9 + rng.normal(0, 0.05, (obs_dim, obs_dim))
    b_mat = rng.normal(0, 0.5, (act_dim, obs_dim))
    obs = np.zeros((n, obs_dim))
    act = rng.uniform(-1, 1, (n, act_dim))
    nxt = np.zeros((n, obs_dim))
    s = rng.normal(size=obs_dim)
    timeouts = np.zeros(n, bool)
    for i in range(n):
        if i % 50 == 0:
            s = rng.normal(size=obs_dim)
        obs[i] = s
        s = s @ a_mat + act[i] @ b_mat + rng.normal(0, 0.01, obs_dim)
        nxt[i] = s
        timeouts[i] = i % 50 == 49
    rewards = -(obs**2).sum(1)
    return TransitionDataset(obs, act, rewards, nxt, np.zeros(n, bool), timeouts)


def fake_run(cell, run_dir, calls_file: str) -> dict:
    """A sweep run function for tests: records that it ran and returns a value derived from the cell."""
    with open(calls_file, "a") as f:
        f.write(f"{cell.key} {os.getpid()}\n")
    return {"score": cell.seed * 10 + cell.fraction}


def slow_run(cell, run_dir, pid_dir: str) -> dict:
    """A sweep run function that announces its process and then outlasts any test."""
    import time
    from pathlib import Path

    Path(pid_dir, f"{os.getpid()}.pid").write_text(cell.key)
    time.sleep(600)
    return {}


SMALL_NETS = {"hidden_sizes": (32, 32)}


def make_algo(name, dataset, seed=0, **overrides):
    """A small algorithm of `name` and a sampler over `dataset`, seeded."""
    import torch

    from fdq_core.algos import algorithm_class, make_algo_config
    from fdq_core.batch import TensorBatchSampler
    from fdq_core.data import Normalizer

    torch.manual_seed(seed)
    algo = algorithm_class(name)(dataset.obs_dim, dataset.act_dim, make_algo_config(name, {**SMALL_NETS, **overrides}))
    return algo, TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=seed)


def weights(module):
    """All parameters of a module as one flat tensor."""
    import torch

    return torch.cat([p.detach().flatten() for p in module.parameters()])


def blocking_bag(directory: Path) -> Path:
    """A rosbag2 directory whose storage file is a FIFO: reading it blocks until a writer opens it,
    which holds a tool mid-run (converter, inspector) where a signal can reach it."""
    bag = directory / "blocking"
    bag.mkdir()
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: [blocking.mcap]\n")
    os.mkfifo(bag / "blocking.mcap")
    return bag


def wait_for_reader(proc: subprocess.Popen, fifo: Path, what: str, timeout_s: float = 120.0) -> int:
    """Wait until `proc` holds `fifo` open for reading (it is blocked on it); the write end's fd,
    for the caller to close once done (closing it lets the reader go on)."""
    deadline = time.monotonic() + timeout_s
    while True:
        assert proc.poll() is None, f"{what} exited first: {proc.communicate()}"
        assert time.monotonic() < deadline, f"{what} never reached {fifo.name}"
        try:
            return os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError:  # no reader yet
            time.sleep(0.05)


def wait_blocked_opening(proc: subprocess.Popen, what: str, timeout_s: float = 120.0) -> None:
    """Wait until a thread of `proc` is blocked opening a FIFO for reading (Linux's wchan
    `wait_for_partner`), without opening its write end: for a reader such as h5py that fails at once
    on a FIFO once it is open, so the test's signal, not that failure, is what it meets."""
    deadline = time.monotonic() + timeout_s
    tasks = Path(f"/proc/{proc.pid}/task")
    while True:
        assert proc.poll() is None, f"{what} exited first: {proc.communicate()}"
        assert time.monotonic() < deadline, f"{what} never blocked opening its FIFO"
        try:
            if any((task / "wchan").read_text() == "wait_for_partner" for task in tasks.iterdir()):
                return
        except OSError:  # a thread ended while listed
            pass
        time.sleep(0.05)


def yaml_bomb(levels: int, width: int = 10) -> str:
    """A 'billion laughs' document: `levels` anchors, each `width` aliases of the one before, so a few
    hundred bytes stand for width**levels leaves."""
    lines = ["l0: &l0 [" + ", ".join(["lol"] * width) + "]"]
    lines += [f"l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * width) + "]" for k in range(1, levels)]
    return "\n".join(lines) + "\n"


def lift_sized_dataset(path: Path, spec, n: int = 600) -> Path:
    """A random dataset of the task spec's sizes and feature names (n transitions, episodes of 100)."""
    rng = np.random.default_rng(0)
    ds = TransitionDataset(rng.normal(size=(n, spec.obs_dim)), rng.uniform(-1, 1, (n, spec.act_dim)),
                           (rng.random(n) < 0.05).astype(np.float32), rng.normal(size=(n, spec.obs_dim)),
                           np.zeros(n, bool), np.arange(n) % 100 == 99, feature_names=spec.feature_names)
    return write_hdf5(path, ds)


def write_walker_episodes(folder: Path, episodes: int = 1, steps: int = 40, seed: int = 3) -> list[np.ndarray]:
    """ExoRL episode files of `steps` random actions each on walker walk (row 0: the reset, a zero action,
    reward 0, discount 1, as ExoRL's ExtendedTimeStepWrapper writes it), with every step's physics
    state; the stored rewards are 0 everywhere, so only a relabel gives the env's. Returns each
    episode's env rewards (row 0 included)."""
    from fdq_core.envs import dmc

    env = dmc.DMCEnv("walker_walk", seed=seed)
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    out = []
    for index in range(episodes):
        obs, actions = [env.reset(seed + index)], [np.zeros(6, np.float32)]
        physics, rewards = [env.env.physics.state()], [0.0]
        for _ in range(steps):
            a = rng.uniform(-1, 1, 6).astype(np.float32)
            o, r, _, _ = env.step(a)
            obs.append(o)
            actions.append(a)
            physics.append(env.env.physics.state())
            rewards.append(r)
        np.savez_compressed(folder / f"20220103T0000{index:02d}_{index}_{steps}.npz", observation=np.array(obs),
                            action=np.array(actions), reward=np.zeros((steps + 1, 1), np.float32),
                            discount=np.ones((steps + 1, 1), np.float32), physics=np.array(physics))
        out.append(np.array(rewards, np.float32))
    return out
