"""ExoRL's own episode files (issue 39): a folder of `<stamp>_<index>_<length>.npz` files written here
in ExoRL's layout (observation, action, reward, discount, physics; one row more than steps, row 0
the reset with a dummy action) reads as ExoRL's OfflineReplayBuffer samples it, trains with
fdq-train, and its 1/10/100% "from the front" protocol keeps the first transitions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data.dataset import DatasetError
from fdq_core.data.exorl import read_exorl

TOY = ["--steps", "4", "--batch-size", "8", "--log-interval", "2", "--no-progress"]


def write_exorl(folder, lengths=(5, 4, 6), obs_dim=3, act_dim=2) -> list[dict[str, np.ndarray]]:
    """ExoRL's buffer/ folder: one compressed .npz per episode, named by stamp, index and length."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    episodes = []
    for index, length in enumerate(lengths):
        episode = {"observation": rng.normal(size=(length + 1, obs_dim)).astype(np.float32),
                   "action": rng.uniform(-1, 1, (length + 1, act_dim)).astype(np.float32),
                   "reward": rng.uniform(0, 1, (length + 1, 1)).astype(np.float32),
                   "discount": np.ones((length + 1, 1), np.float32),
                   "physics": rng.normal(size=(length + 1, 4))}
        episode["action"][0] = 0.0  # the reset row's dummy action
        np.savez_compressed(folder / f"20220103T0000{index:02d}_{index}_{length}.npz", **episode)
        episodes.append(episode)
    return episodes


def test_exorl_episodes_read_as_its_replay_buffer_samples_them(tmp_path):
    episodes = write_exorl(tmp_path / "walker" / "rnd" / "buffer")
    ds = read_exorl(tmp_path / "walker" / "rnd")  # the agent's folder: its buffer/ is found
    assert len(ds) == 15 and ds.attrs["exorl_episodes"] == 3 and not ds.terminals.any()
    assert np.flatnonzero(ds.timeouts).tolist() == [4, 8, 14]  # DMC never ends: every episode times out
    first = episodes[0]
    # transition i: (observation[i], action[i + 1], reward[i + 1], observation[i + 1])
    np.testing.assert_array_equal(ds.observations[:5], first["observation"][:-1])
    np.testing.assert_array_equal(ds.actions[:5], first["action"][1:])
    np.testing.assert_array_equal(ds.rewards[:5], first["reward"][1:, 0])
    np.testing.assert_array_equal(ds.next_observations[:5], first["observation"][1:])
    np.testing.assert_array_equal(ds.observations[5:9], episodes[1]["observation"][:-1])


def test_max_transitions_keeps_episodes_from_the_front_as_exorl_does(tmp_path):
    write_exorl(tmp_path / "buffer")
    # ExoRL stops loading once its size passes the limit: 5 <= 5 goes on, 9 > 5 stops
    assert len(read_exorl(tmp_path, max_transitions=5)) == 9
    assert len(read_exorl(tmp_path, max_transitions=4)) == 5


def test_a_terminal_discount_and_a_damaged_file_are_read_and_refused(tmp_path):
    episodes = write_exorl(tmp_path / "buffer", lengths=(3,))
    episodes[0]["discount"][-1] = 0.0
    np.savez(tmp_path / "buffer" / "20220103T000000_0_3.npz", **episodes[0])
    assert read_exorl(tmp_path).terminals.tolist() == [False, False, True]
    (tmp_path / "buffer" / "20220103T000001_1_3.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable .npz"):
        read_exorl(tmp_path)
    with pytest.raises(DatasetError, match="no ExoRL episode files"):
        read_exorl(tmp_path / "buffer" / "missing")


def test_fdq_train_takes_the_folder_and_a_fraction_from_the_front(tmp_path, capsys):
    write_exorl(tmp_path / "rnd" / "buffer", lengths=(40, 40, 40))
    assert train_main(["--dataset", str(tmp_path / "rnd"), "--algo", "td3_bc", "--fraction", "0.1",
                       "--fraction-order", "front", "--out", str(tmp_path / "run"), *TOY]) == 0
    captured = capsys.readouterr()
    assert "read ExoRL episodes" in captured.err and "3 episodes, 120 transitions" in captured.err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["transitions"] == 12 and summary["fraction_order"] == "front"


def test_dataset_skip_drops_the_seed_steps_before_the_front_fraction(tmp_path, capsys):
    """--dataset-skip drops an exploration run's first rows (its random seed steps) before the fraction
    is taken, so a 1% from the front is the agent's own data; skipping every row is refused in one line."""
    episodes = write_exorl(tmp_path / "rnd" / "buffer", lengths=(40, 40, 40))
    assert train_main(["--dataset", str(tmp_path / "rnd"), "--algo", "td3_bc", "--fraction", "0.5",
                       "--fraction-order", "front", "--dataset-skip", "40", "--out", str(tmp_path / "run"), *TOY]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["transitions"] == 40 and summary["dataset_skip"] == 40
    assert summary["dataset"]["transitions"] == 120
    kept = read_exorl(tmp_path / "rnd").without_front(40).fraction(0.5, seed=0, order="front")
    np.testing.assert_array_equal(kept.observations, episodes[1]["observation"][:-1])  # the second episode
    capsys.readouterr()
    assert train_main(["--dataset", str(tmp_path / "rnd"), "--algo", "td3_bc", "--dataset-skip", "120",
                       "--out", str(tmp_path / "all"), *TOY]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line]
    assert len(errors) == 1 and "dataset_skip 120 drops every row" in errors[0] and "Traceback" not in err
    assert not (tmp_path / "all" / "checkpoint.pt").exists()


def test_relabelling_a_folder_without_physics_says_the_files_lack_it(tmp_path):
    episodes = write_exorl(tmp_path / "buffer", lengths=(3,))
    del episodes[0]["physics"]
    np.savez(tmp_path / "buffer" / "20220103T000000_0_3.npz", **episodes[0])
    assert len(read_exorl(tmp_path)) == 3  # the stored rewards need no physics
    with pytest.raises(DatasetError, match=r"_0_3\.npz: an ExoRL episode file without 'physics'") as err:
        read_exorl(tmp_path, reward_task="walker_walk")
    assert "readable" not in str(err.value) and "drop --reward-task" in str(err.value)


def test_npz_files_not_in_exorls_naming_are_named_so(tmp_path, capsys):
    episodes = write_exorl(tmp_path / "named" / "buffer", lengths=(3,))
    (tmp_path / "named" / "buffer" / "20220103T000000_0_3.npz").rename(tmp_path / "named" / "buffer" / "episode_0.npz")
    assert train_main(["--dataset", str(tmp_path / "named"), "--out", str(tmp_path / "run"), *TOY]) == 2
    err = capsys.readouterr().err.strip()
    assert "episode_0.npz" in err and "<stamp>_<index>_<length>.npz" in err and "not an HDF5 file" not in err
    assert "\n" not in err and not (tmp_path / "run").exists() and episodes


def test_a_nan_is_named_by_its_episode_file_and_row(tmp_path):
    episodes = write_exorl(tmp_path / "buffer", lengths=(3, 4))
    episodes[1]["observation"][2, 1] = np.nan
    np.savez(tmp_path / "buffer" / "20220103T000001_1_4.npz", **episodes[1])
    with pytest.raises(DatasetError, match=r"_1_4\.npz: 'observation' has NaN/inf .* at row 2 of the file"):
        read_exorl(tmp_path)
    episodes[1]["observation"][2, 1] = 0.0
    episodes[1]["action"][0] = np.nan  # the reset row's dummy action is never read
    np.savez(tmp_path / "buffer" / "20220103T000001_1_4.npz", **episodes[1])
    assert len(read_exorl(tmp_path)) == 7
