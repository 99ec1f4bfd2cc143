"""LeRobot datasets both ways (issue 40): what fdq writes (fdq-lerobot save) is loaded by LeRobot's own
LeRobotDataset frame for frame, and what LeRobot's own writer (LeRobotDataset.create, add_frame,
save_episode) makes trains and evaluates with fdq-train. LeRobot's side runs in its own venv (lerobot
0.4 pins torch < 2.11: scripts/venv.sh --with-lerobot, which `make test` uses), its torchvision import
given a stand-in (LeRobot uses it for images and video only, which these datasets lack); without that
venv those tests are skipped, and the round trip and the reading rules still run."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data import lerobot
from fdq_core.data.dataset import DatasetError, TransitionDataset
from fdq_core.data.formats import read_dataset
from fdq_core.data.hdf5 import write_hdf5

ROOT = Path(__file__).resolve().parents[2]
LEROBOT_PYTHON = Path(os.environ.get("FDQ_LEROBOT_PYTHON", ROOT / ".venv-lerobot" / "bin" / "python"))
needs_lerobot = pytest.mark.skipif(not LEROBOT_PYTHON.exists(), reason="no LeRobot venv (scripts/venv.sh --with-lerobot)")
TOY = ["--steps", "6", "--batch-size", "16", "--log-interval", "3", "--no-progress"]

# LeRobot's own loader on what fdq wrote: every frame's features, the episodes and the task.
LOAD = """
import json, sys
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/fdq", root=sys.argv[1])
frames = [ds[i] for i in range(len(ds))]
keys = ("observation.state", "action", "next.observation.state", "next.reward", "next.done", "episode_index",
        "frame_index", "timestamp")
np.savez(sys.argv[2], **{k: np.stack([f[k].numpy() for f in frames]) for k in keys})
print(json.dumps({"frames": len(ds), "episodes": ds.num_episodes, "fps": ds.fps, "task": frames[0]["task"],
                  "lengths": [int(e["length"]) for e in ds.meta.episodes], "state_names": ds.features["observation.state"]["names"],
                  "stats_keys": sorted(ds.meta.stats["action"])}))
"""

# LeRobot's own writer: Lift-sized frames (19-D state, 7-D action in [-1, 1]) from the npz in argv[2],
# three episodes, a sparse reward and next.done at the last frame of the successful ones.
WRITE = """
import sys
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
src = np.load(sys.argv[2])
features = {"observation.state": {"dtype": "float32", "shape": (19,), "names": None},
            "action": {"dtype": "float32", "shape": (7,), "names": None},
            "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
            "next.done": {"dtype": "bool", "shape": (1,), "names": None}}
ds = LeRobotDataset.create("local/made-by-lerobot", fps=20, root=sys.argv[1], features=features, use_videos=False)
for e in range(int(src["episode"].max()) + 1):
    for i in np.flatnonzero(src["episode"] == e):
        ds.add_frame({"observation.state": src["state"][i], "action": src["action"][i],
                      "next.reward": src["reward"][i:i + 1], "next.done": src["done"][i:i + 1], "task": "lift the cube"})
    ds.save_episode()
ds.finalize()
"""

STAND_IN = {"torchvision/__init__.py": "from torchvision import transforms  # noqa: F401\n",
            "torchvision/transforms.py": "class ToTensor:\n    def __call__(self, *a, **k):\n        raise RuntimeError('no images')\n"}


def lerobot_python(script: str, *args: str, tmp: Path) -> str:
    shim = tmp / "stand_in"
    for name, text in STAND_IN.items():
        (shim / name).parent.mkdir(parents=True, exist_ok=True)
        (shim / name).write_text(text)
    env = {**os.environ, "PYTHONPATH": str(shim), "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf")}
    proc = subprocess.run([str(LEROBOT_PYTHON), "-c", script, *args], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def small_dataset(seed: int = 0) -> TransitionDataset:
    """Three episodes (a terminal one, a timed-out one, an open one), 19-D states, actions in [-1, 1]."""
    rng = np.random.default_rng(seed)
    lengths, obs, nxt = (5, 4, 3), [], []
    for length in lengths:
        states = rng.normal(size=(length + 1, 19))
        obs.append(states[:-1])
        nxt.append(states[1:])
    n = sum(lengths)
    terminals, timeouts = np.zeros(n, bool), np.zeros(n, bool)
    terminals[4], timeouts[8] = True, True
    return TransitionDataset(np.concatenate(obs), rng.uniform(-1, 1, (n, 7)), rng.normal(size=n), np.concatenate(nxt),
                             terminals, timeouts, feature_names=[f"f{i}" for i in range(19)],
                             attrs={"control_rate_hz": 20.0, "task_name": "lift",
                                    "action_names": ["dx", "dy", "dz", "dax", "day", "daz", "gripper"]})


def test_an_fdq_dataset_round_trips_through_lerobots_layout(tmp_path):
    ds = small_dataset()
    out = lerobot.write_lerobot(ds, tmp_path / "lr")
    info = json.loads((out / lerobot.INFO_PATH).read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and info["total_episodes"] == 3
    assert info["total_frames"] == 12 and info["features"]["action"]["names"][-1] == "gripper"
    back, note = read_dataset(out)
    assert "read LeRobot dataset" in note and back.attrs["source_format"] == "lerobot"
    for key in ("observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key).astype(np.float32))
    np.testing.assert_array_equal(back.terminals, ds.terminals)
    assert np.flatnonzero(back.timeouts).tolist() == [8, 11]  # the open last episode ends as a time-out
    assert back.feature_names == ds.feature_names and back.attrs["task_name"] == "lift"
    with pytest.raises(DatasetError, match="exists already"):
        lerobot.write_lerobot(ds, out)


def test_frames_without_next_states_or_rewards_follow_the_stated_rules(tmp_path):
    """s' the next frame's state; a terminal last frame kept (s' = s), a non-terminal one dropped and the frame
    before it a time-out; no next.reward: next.success as the reward; actions outside [-1, 1] rescaled."""
    import pyarrow.parquet as pq

    ds = small_dataset()
    ds.actions = ds.actions * 3.0
    out = lerobot.write_lerobot(ds, tmp_path / "lr")
    data = out / lerobot.DATA_PATTERN.format(chunk_index=0, file_index=0)
    table = pq.read_table(data)
    success = table.column(lerobot.DONE)
    table = table.drop_columns([lerobot.NEXT_STATE, lerobot.REWARD, lerobot.DONE]).append_column(lerobot.SUCCESS, success)
    pq.write_table(table, data)
    back = lerobot.read_lerobot(out)
    assert len(back) == 10  # 12 frames less the two episodes' last frames that are not terminal
    np.testing.assert_array_equal(back.observations[:4], ds.observations[:4].astype(np.float32))
    np.testing.assert_array_equal(back.next_observations[:4], ds.observations[1:5].astype(np.float32))
    np.testing.assert_array_equal(back.next_observations[4], back.observations[4])  # the terminal last frame
    assert np.flatnonzero(back.terminals).tolist() == [4] and np.flatnonzero(back.timeouts).tolist() == [7, 9]
    assert back.rewards.tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0, 0] and "next.success" in back.attrs["reward_rule"]
    assert back.actions.min() >= -1 and back.actions.max() <= 1 and len(back.attrs["action_low"]) == 7


@pytest.mark.parametrize("damage, message", [
    (lambda info: info.update(codebase_version="v2.1"), "LeRobot format v2.1; fdq reads v3.0"),
    (lambda info: info["features"].pop("action"), "needs the features 'observation.state' and 'action'"),
])
def test_a_lerobot_dataset_fdq_cannot_read_is_one_line_exit_2(tmp_path, capsys, damage, message):
    out = lerobot.write_lerobot(small_dataset(), tmp_path / "lr")
    info = json.loads((out / lerobot.INFO_PATH).read_text())
    damage(info)
    (out / lerobot.INFO_PATH).write_text(json.dumps(info))
    assert lerobot.main(["info", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_fdq_lerobot_save_writes_from_an_hdf5_dataset_and_refuses_a_rate_lerobot_cannot_store(tmp_path, capsys):
    ds = small_dataset()
    write_hdf5(tmp_path / "d.hdf5", ds)
    assert lerobot.main(["save", str(tmp_path / "d.hdf5"), "--out", str(tmp_path / "lr"), "--task", "lift the cube"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 12
    assert lerobot.main(["save", str(tmp_path / "d.hdf5"), "--out", str(tmp_path / "lr2"), "--fps", "12.5"]) == 2
    assert "whole number of frames per second" in capsys.readouterr().err
    assert not (tmp_path / "lr2").exists()
    (tmp_path / "folder").mkdir()
    (tmp_path / "bad.hdf5").write_text("not HDF5")
    for bad in ("folder", "bad.hdf5"):  # h5py's own message spans lines: the error is still one
        assert lerobot.main(["save", str(tmp_path / bad), "--out", str(tmp_path / "lr3")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("fdq-lerobot: error: ") and not (tmp_path / "lr3").exists()


@needs_lerobot
def test_lerobots_own_loader_reads_what_fdq_writes(tmp_path):
    ds = small_dataset()
    out = lerobot.write_lerobot(ds, tmp_path / "lr", task="lift the cube")
    got = json.loads(lerobot_python(LOAD, str(out), str(tmp_path / "frames.npz"), tmp=tmp_path))
    assert got["frames"] == 12 and got["episodes"] == 3 and got["fps"] == 20 and got["task"] == "lift the cube"
    assert got["lengths"] == [5, 4, 3] and got["state_names"] == ds.feature_names
    assert {"min", "max", "mean", "std", "count", "q01", "q99"} <= set(got["stats_keys"])
    frames = np.load(tmp_path / "frames.npz")
    np.testing.assert_array_equal(frames["observation.state"], ds.observations.astype(np.float32))
    np.testing.assert_array_equal(frames["action"], ds.actions.astype(np.float32))
    np.testing.assert_array_equal(frames["next.observation.state"], ds.next_observations.astype(np.float32))
    np.testing.assert_array_equal(frames["next.reward"].reshape(-1), ds.rewards.astype(np.float32))
    assert frames["next.done"].reshape(-1).tolist() == ds.terminals.tolist()
    assert frames["episode_index"].reshape(-1).tolist() == [0] * 5 + [1] * 4 + [2] * 3
    np.testing.assert_allclose(frames["timestamp"].reshape(-1)[:5], np.arange(5) / 20, atol=1e-6)


@needs_lerobot
def test_a_dataset_lerobots_writer_made_trains_and_evaluates_with_fdq_train(tmp_path, capsys):
    rng = np.random.default_rng(3)
    episode = np.repeat([0, 1, 2], 8)
    done = np.zeros(24, bool)
    done[[7, 23]] = True  # episodes 0 and 2 end in success, episode 1 at its time limit
    src = {"state": rng.normal(size=(24, 19)).astype(np.float32), "action": rng.uniform(-1, 1, (24, 7)).astype(np.float32),
           "reward": done.astype(np.float32), "done": done, "episode": episode}
    np.savez(tmp_path / "src.npz", **src)
    made = tmp_path / "made_by_lerobot"
    lerobot_python(WRITE, str(made), str(tmp_path / "src.npz"), tmp=tmp_path)
    back = lerobot.read_lerobot(made)
    assert len(back) == 23  # episode 1's last frame has no next state and no terminal: dropped
    np.testing.assert_array_equal(back.observations[:8], src["state"][:8])
    np.testing.assert_array_equal(back.next_observations[:7], src["state"][1:8])
    assert np.flatnonzero(back.terminals).tolist() == [7, 22] and np.flatnonzero(back.timeouts).tolist() == [14]
    assert back.rewards.sum() == 2
    run = tmp_path / "run"
    assert train_main(["--dataset", str(made), "--algo", "iql", "--out", str(run), "--eval", "lift", "--eval-episodes", "1",
                       "--eval-horizon", "5", *TOY]) == 0, capsys.readouterr().err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["eval_metric"] == "eval/success_rate" and summary["final_metrics"]["eval/length_mean"] == 5.0
    assert summary["transitions"] == 23 and (run / "policy.pt2").exists()
    assert summary["dataset"]["path"] == str(made) and len(summary["dataset"]["content_sha256"]) == 64
