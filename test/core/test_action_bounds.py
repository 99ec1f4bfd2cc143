"""Command bounds other than [-1, 1]: the networks learn in [-1, 1], each axis mapped from the task's
[low, high], and the exported policy maps back. Before, a tanh actor clamped to the bounds could never
command beyond +-1: a joint target of 1.47 rad came out 0.999 (a deployment probe's 6-joint arm)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from fdq_core.action_bounds import ActionBounds
from fdq_core.data import TransitionDataset
from fdq_core.data_contract import contract_action_bounds
from fdq_core.export import load_policy
from fdq_core.inference import LoadedPolicy
from fdq_core.training import TrainConfig, Trainer

LOW = np.array([-2.5, -2.5, 0.0])  # two joint targets (rad) and a gripper in [0, 1]
HIGH = np.array([2.5, 2.5, 1.0])


def _spec_attrs() -> dict:
    """A converted dataset's attrs with a two-part command (arm, gripper), as fdq-convert writes them."""
    spec = {"name": "arm", "command": [
        {"name": "arm", "topic": "/arm", "type": "std_msgs/msg/Float64MultiArray", "fields": ["data[0]", "data[1]"],
         "low": -2.5, "high": 2.5},
        {"name": "gripper", "topic": "/grip", "type": "std_msgs/msg/Float64", "fields": ["data"], "low": 0.0,
         "high": 1.0}]}
    return {"task_spec": yaml.safe_dump(spec)}


def _dataset(n: int = 512) -> TransitionDataset:
    """Actions a linear function of the state, spread over the whole of each axis's bounds."""
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (n, 3))
    actions = LOW + (HIGH - LOW) * (obs + 1) / 2
    return TransitionDataset(obs, actions, np.zeros(n), obs, np.zeros(n, bool), np.zeros(n, bool),
                             attrs=_spec_attrs())


def test_the_bounds_of_a_multi_part_command_are_read_per_axis():
    low, high = contract_action_bounds(_spec_attrs())
    np.testing.assert_array_equal(low, LOW)
    np.testing.assert_array_equal(high, HIGH)
    bounds = ActionBounds.of((low, high), 3)
    assert bounds.scaled
    np.testing.assert_allclose(bounds.to_unit(np.array([[2.5, -2.5, 0.5], [0.0, 1.25, 1.0]])),
                               [[1, -1, 0], [0, 0.5, 1]])
    assert not ActionBounds.of((-1.0, 1.0), 3).scaled  # [-1, 1]: the identity, actions used as they are
    with pytest.raises(ValueError, match="low < high"):
        ActionBounds.of(([0.0, 1.0], [1.0, 1.0]), 2)


def test_a_policy_learns_commands_beyond_plus_minus_one_and_exports_them(tmp_path):
    config = TrainConfig(algo="bc", pretrain_rate=0.0, total_steps=600, batch_size=64, log_interval=600, checkpoint_interval=600,
                         progress=False, monitor=False, algo_params={"hidden_sizes": [64, 64]})
    result = Trainer(config, _dataset(), tmp_path / "run").run()
    policy = LoadedPolicy(result.policy_path)
    states = np.array([[0.7, -0.7, 0.6], [-0.6, 0.6, -0.6], [0.0, 0.0, 0.0]], dtype=np.float32)
    got = np.stack([policy(s) for s in states])
    want = LOW + (HIGH - LOW) * (states + 1) / 2
    assert got[0, 0] > 1.5 and got[0, 1] < -1.5 and got[1, 0] < -1.25  # beyond the old +-1 ceiling
    np.testing.assert_allclose(got, want, atol=0.3)
    assert np.all(got >= LOW) and np.all(got <= HIGH)
    _program, meta = load_policy(result.policy_path)
    assert meta["action_low"] == LOW.tolist() and meta["action_high"] == HIGH.tolist() and meta["action_scaled"]


def test_a_run_resumed_across_the_map_is_refused(tmp_path):
    """A checkpoint that learnt the dataset's actions as they are cannot continue in [-1, 1] (and back)."""
    from fdq_core.checkpoints import CheckpointError

    config = TrainConfig(algo="bc", pretrain_rate=0.0, total_steps=20, batch_size=32, log_interval=20, checkpoint_interval=10,
                         progress=False, monitor=False, algo_params={"hidden_sizes": [16, 16]})
    Trainer(config, _dataset(), tmp_path / "run", action_bounds=ActionBounds.of((LOW, HIGH), 3, scaled=False)).run()
    with pytest.raises(CheckpointError, match="start a new run"):
        Trainer(config, _dataset(), tmp_path / "again").load_checkpoint(tmp_path / "run" / "checkpoint.pt")


def test_a_policy_from_rescaled_dataset_actions_says_how_to_map_them_back(tmp_path):
    """A Minari or LeRobot reader rescales actions into [-1, 1] (attrs action_low / action_high); the
    policy acts in [-1, 1] as fdq's gym evaluators step it, and its file said nothing of the units
    (a training probe: a LeRobot policy's outputs read as 0.1 where the data held 500)."""
    rng = np.random.default_rng(0)
    n = 64
    ds = TransitionDataset(rng.normal(size=(n, 2)), rng.uniform(-1, 1, (n, 2)), np.zeros(n), rng.normal(size=(n, 2)),
                           np.zeros(n, bool), np.zeros(n, bool), attrs={"action_low": [3.0, 0.0],
                                                                      "action_high": [8.6, 510.0]})
    config = TrainConfig(algo="bc", pretrain_rate=0.0, total_steps=5, batch_size=16, log_interval=5,
                         checkpoint_interval=5, progress=False, monitor=False, algo_params={"hidden_sizes": [8]})
    result = Trainer(config, ds, tmp_path / "run").run()
    _program, meta = load_policy(result.policy_path)
    assert meta["action_units"]["low"] == [3.0, 0.0] and meta["action_units"]["high"] == [8.6, 510.0]
    assert meta["action_low"] == -1.0 and meta["action_high"] == 1.0  # what the policy itself outputs
