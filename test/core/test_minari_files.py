"""Minari datasets both ways (issue 40): what Minari's own DataCollector writes trains with fdq-train,
its recorded env evaluates the run (--eval dataset), and what fdq writes (fdq-minari save) is read by
Minari's own loader, value for value. Minari's side runs in its own venv (minari 0.5 needs numpy 2:
scripts/venv.sh --with-minari, which `make test` uses); without it those tests are skipped, and the
round trip through fdq's own reader still runs."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data.dataset import DatasetError, TransitionDataset
from fdq_core.data.hdf5 import write_hdf5
from fdq_core.data.minari import read_minari, save_main, write_minari

ROOT = Path(__file__).resolve().parents[2]
MINARI_PYTHON = Path(os.environ.get("FDQ_MINARI_PYTHON", ROOT / ".venv-minari" / "bin" / "python"))
needs_minari = pytest.mark.skipif(not MINARI_PYTHON.exists(), reason="no Minari venv (scripts/venv.sh --with-minari)")
TOY = ["--steps", "6", "--batch-size", "16", "--log-interval", "3", "--no-progress"]

# Minari's own writer: its DataCollector around gymnasium's Pendulum with a 25-step time limit, three
# seeded episodes of seeded random actions; every episode as Minari's loader reads it back, for truth.
COLLECT = """
import json, sys
import gymnasium as gym, minari, numpy as np
from minari import DataCollector
env = DataCollector(gym.make("Pendulum-v1", max_episode_steps=25))
env.action_space.seed(7)
for episode in range(3):
    env.reset(seed=episode)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        done = term or trunc
env.create_dataset(dataset_id="test/pendulum/random-v0", algorithm_name="random", code_permalink="none",
                   author="fdq test", author_email="test@fdq.invalid")
ds = minari.load_dataset("test/pendulum/random-v0")
np.savez(sys.argv[1], **{f"{k}_{e.id}": getattr(e, k) for e in ds.iterate_episodes()
                         for k in ("observations", "actions", "rewards", "terminations", "truncations")})
"""

# Minari's own loader on what fdq wrote: every episode's arrays, its totals and the recovered env.
LOAD = """
import json, sys
import minari, numpy as np
ds = minari.load_dataset(sys.argv[1])
episodes = list(ds.iterate_episodes())
np.savez(sys.argv[2], **{f"{k}_{e.id}": getattr(e, k) for e in episodes
                         for k in ("observations", "actions", "rewards", "terminations", "truncations")})
env = ds.recover_environment() if ds.env_spec is not None else None
print(json.dumps({"total_steps": ds.total_steps, "total_episodes": ds.total_episodes,
                  "env": env.spec.id if env else None, "listed": sys.argv[1] in minari.list_local_datasets()}))
"""


# Minari's own writer of a Dict observation (as its goal-reaching datasets, pointmaze and antmaze, store
# observation / achieved_goal / desired_goal): one 4-step episode through create_dataset_from_buffers.
DICT = """
import sys
import gymnasium as gym, minari, numpy as np
from minari.data_collector import EpisodeBuffer
space = gym.spaces.Dict({"observation": gym.spaces.Box(-9, 9, (2,)), "desired_goal": gym.spaces.Box(-9, 9, (1,))})
obs = {"observation": np.arange(10.0).reshape(5, 2), "desired_goal": np.full((5, 1), 7.0)}
buffer = EpisodeBuffer(observations=obs, actions=np.full((4, 1), 0.5), rewards=np.ones(4),
                       terminations=np.array([0, 0, 0, 1], bool), truncations=np.zeros(4, bool))
minari.create_dataset_from_buffers("test/goal/dict-v0", [buffer], observation_space=space,
                                   action_space=gym.spaces.Box(-1, 1, (1,)), algorithm_name="x", code_permalink="x",
                                   author="fdq test", author_email="test@fdq.invalid")
"""


def minari_python(script: str, *args: str, root: Path) -> str:
    proc = subprocess.run([str(MINARI_PYTHON), "-c", script, *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MINARI_DATASETS_PATH": str(root)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def toy_dataset(env_id: str | None = None) -> TransitionDataset:
    """Two episodes (a terminal at step 4, a timeout at step 9) and an open last one of 3 steps,
    observations chained s'_t = s_{t+1} within each, actions in [-1, 1]."""
    rng = np.random.default_rng(0)
    obs, next_obs = [], []
    for length in (5, 5, 3):
        chain = rng.normal(size=(length + 1, 3)).astype(np.float32)
        obs.append(chain[:-1])
        next_obs.append(chain[1:])
    n = 13
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    terminals[4], timeouts[9] = True, True
    attrs = {"source": "toy", "env_id": env_id} if env_id else {"source": "toy", "task_spec": "lift"}
    return TransitionDataset(np.concatenate(obs), rng.uniform(-1, 1, (n, 1)), rng.normal(size=n),
                             np.concatenate(next_obs), terminals, timeouts, ["angle_cos", "angle_sin", "velocity"],
                             attrs)


def test_an_fdq_dataset_round_trips_through_minaris_layout(tmp_path):
    ds = toy_dataset()
    out = write_minari(ds, "fdq/toy/chain-v0", root=tmp_path)
    back = read_minari(out)
    for key in ("observations", "actions", "rewards", "next_observations", "terminals"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key), err_msg=key)
    # the open last episode ends at the dataset's end: Minari has no open episode, so it is a timeout
    assert np.flatnonzero(back.timeouts).tolist() == [9, 12]
    assert back.feature_names == ds.feature_names and back.attrs["task_spec"] == "lift"
    meta = json.loads((out / "data" / "metadata.json").read_text())
    assert (meta["total_steps"], meta["total_episodes"]) == (13, 3) and "env_spec" not in meta
    assert (tmp_path / "fdq" / "namespace_metadata.json").exists()


def test_a_fraction_is_cut_into_episodes_where_its_chain_breaks(tmp_path):
    """A random fraction keeps transitions whose s' is not the next row's s: Minari stores each
    observation once, so each break starts an episode, and every transition reads back unchanged."""
    ds = toy_dataset().subset(np.array([0, 1, 3, 4, 6, 7, 8, 9]))
    back = read_minari(write_minari(ds, "fdq/toy/fraction-v0", root=tmp_path))
    np.testing.assert_array_equal(back.observations, ds.observations)
    np.testing.assert_array_equal(back.next_observations, ds.next_observations)
    meta = json.loads((tmp_path / "fdq/toy/fraction-v0/data/metadata.json").read_text())
    # rows [0 1] [3 4: terminal] [6 7 8 9: timeout]: the break after row 1 starts an episode (else row 3's
    # s would be stored as row 1's s', and read back wrong)
    assert meta["total_episodes"] == 3


def test_bad_ids_existing_datasets_and_foreign_folders_are_one_line_exit_2(tmp_path, capsys):
    path = write_hdf5(tmp_path / "toy.hdf5", toy_dataset())
    assert save_main(["save", str(path), "--id", "no version", "--root", str(tmp_path / "m")]) == 2
    assert "use (namespace/)name-v<N>" in capsys.readouterr().err and not (tmp_path / "m").exists()
    assert save_main(["save", str(path), "--id", "fdq/toy-v0", "--root", str(tmp_path / "m")]) == 0
    assert save_main(["save", str(path), "--id", "fdq/toy-v0", "--root", str(tmp_path / "m")]) == 2
    assert "exists already" in capsys.readouterr().err
    assert save_main(["save", str(path), "--id", "fdq/toy-v1", "--root", str(tmp_path / "m"), "--env-id", "Nope-v9"]) == 2
    assert "gymnasium has no such env id" in capsys.readouterr().err and not (tmp_path / "m/fdq/toy-v1").exists()
    with pytest.raises(DatasetError, match="not a Minari dataset"):
        read_minari(tmp_path)
    assert train_main(["--dataset", str(tmp_path / "m/fdq/toy-v0"), "--eval", "dataset", "--out",
                       str(tmp_path / "run"), *TOY]) == 2
    assert "records no environment" in capsys.readouterr().err


@needs_minari
def test_minaris_datacollector_dataset_trains_and_evaluates_on_its_recorded_env(tmp_path, capsys):
    root = tmp_path / "minari"
    minari_python(COLLECT, str(tmp_path / "truth.npz"), root=root)
    truth = np.load(tmp_path / "truth.npz")
    ds = read_minari(root / "test/pendulum/random-v0")
    assert len(ds) == 75 and ds.terminals.sum() == 0 and np.flatnonzero(ds.timeouts).tolist() == [24, 49, 74]
    obs = np.concatenate([truth[f"observations_{e}"][:-1] for e in range(3)])
    np.testing.assert_array_equal(ds.observations, obs.astype(np.float32))
    # Pendulum's torque is a Box in [-2, 2]: fdq reads it into [-1, 1], its evaluation scales it back
    actions = np.concatenate([truth[f"actions_{e}"] for e in range(3)])
    np.testing.assert_allclose(ds.actions, actions / 2.0, atol=1e-6)
    assert ds.attrs["action_low"] == [-2.0] and ds.attrs["action_high"] == [2.0]
    # by its id under $MINARI_DATASETS_PATH, as minari.load_dataset finds it
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        assert train_main(["--dataset", "test/pendulum/random-v0", "--algo", "td3_bc", "--eval", "dataset",
                           "--eval-episodes", "2", "--eval-interval", "3", "--out", str(tmp_path / "run"), *TOY]) == 0
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    captured = capsys.readouterr()
    assert "read Minari dataset test/pendulum/random-v0 (75 transitions" in captured.err
    summary = json.loads(captured.out[captured.out.index("{"):])
    assert summary["step"] == 6 and summary["eval/episode_length"] == 25.0  # the recorded time limit, not 200
    config = (tmp_path / "run" / "config.yaml").read_text()
    assert str(root / "test/pendulum/random-v0") in config


@needs_minari
def test_minaris_loader_reads_what_fdq_minari_saves(tmp_path):
    root = tmp_path / "minari"
    ds = toy_dataset(env_id="Pendulum-v1")
    path = write_hdf5(tmp_path / "toy.hdf5", ds)
    assert save_main(["save", str(path), "--id", "fdq/pendulum/toy-v0", "--root", str(root)]) == 0
    report = json.loads(minari_python(LOAD, "fdq/pendulum/toy-v0", str(tmp_path / "read.npz"), root=root))
    assert report == {"total_steps": 13, "total_episodes": 3, "env": "Pendulum-v1", "listed": True}
    got = np.load(tmp_path / "read.npz")
    for e, (start, end) in enumerate(((0, 5), (5, 10), (10, 13))):
        np.testing.assert_array_equal(got[f"observations_{e}"][:-1], ds.observations[start:end])
        np.testing.assert_array_equal(got[f"observations_{e}"][-1], ds.next_observations[end - 1])
        # fdq's [-1, 1] actions in the env's bounds: Pendulum's [-2, 2]
        np.testing.assert_allclose(got[f"actions_{e}"], 2.0 * ds.actions[start:end], atol=1e-6)
        np.testing.assert_array_equal(got[f"rewards_{e}"], ds.rewards[start:end])
        np.testing.assert_array_equal(got[f"terminations_{e}"], ds.terminals[start:end])
    assert got["truncations_1"][-1] and got["truncations_2"][-1] and not got["truncations_0"].any()


@needs_minari
def test_a_dict_observation_is_read_as_its_parts_concatenated_in_the_spaces_order(tmp_path):
    root = tmp_path / "minari"
    minari_python(DICT, root=root)
    ds = read_minari(root / "test/goal/dict-v0")
    # gymnasium's Dict sorts its keys: desired_goal first, then observation
    assert ds.feature_names == ["desired_goal[0]", "observation[0]", "observation[1]"]
    np.testing.assert_array_equal(ds.observations, [[7, 0, 1], [7, 2, 3], [7, 4, 5], [7, 6, 7]])
    np.testing.assert_array_equal(ds.next_observations[-1], [7, 8, 9])
    assert ds.terminals.tolist() == [False, False, False, True] and not ds.timeouts.any()


def test_damaged_and_foreign_minari_folders_are_named_in_one_line(tmp_path, capsys):
    """A cut main_data.hdf5 or metadata.json names the file; a dataset in Minari's arrow format, or one
    without metadata.json, says what was found and what fdq reads (not 'not an HDF5 file')."""
    out = write_minari(toy_dataset(), "fdq/toy/base-v0", root=tmp_path)
    main, meta = out / "data" / "main_data.hdf5", out / "data" / "metadata.json"
    text, data = meta.read_text(), main.read_bytes()
    cases = {"cut-hdf5": (lambda: main.write_bytes(data[: len(data) // 2]), f"{main} is not a readable HDF5 file"),
             "cut-json": (lambda: meta.write_text(text[:40]), f"{meta} is not readable JSON"),
             "arrow": (lambda: (main.unlink(), meta.write_text(json.dumps({**json.loads(text), "data_format": "arrow"}))),
                       "in the 'arrow' data format"),
             "no-metadata": (lambda: meta.unlink(), "has main_data.hdf5 but no metadata.json")}
    for name, (damage, expected) in cases.items():
        meta.write_text(text)
        main.write_bytes(data)
        damage()
        assert train_main(["--dataset", str(out), "--out", str(tmp_path / name), *TOY]) == 2, name
        err = capsys.readouterr().err.strip()
        assert err.startswith("fdq-train: error: ") and expected in err and "\n" not in err, (name, err)
        assert "not an HDF5 file" not in err and not (tmp_path / name).exists()
