"""Round trip: sim arm + behaviour + recorder (real topics) -> bag -> converter -> dataset.

The dataset must hold exactly what the simulator produced: replaying its actions in a fresh
simulator (same seed, same episode) reproduces every observation and next observation.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest

from fdq_ros.convert.converter import convert_bags
from fdq_ros.spec.task_spec import load_task_spec

SEED = 11
HORIZON = 80  # long enough for the low-noise expert to lift the cube (49 steps)
LEVELS = [0.1, 2.0]
LOW_DIM_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object-state"]


@pytest.fixture(scope="module")
def lift_dataset(tmp_path_factory):
    from fdq_ros.tools.collect import CollectConfig, collect

    root = tmp_path_factory.mktemp("roundtrip")
    res = collect(CollectConfig(task="lift", episodes_per_level=1, levels=LEVELS, seed=SEED, horizon=HORIZON,
                                out=str(root / "bag"), quiet=True), domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    out = root / "lift.hdf5"
    report = convert_bags([res.path], "lift", out)
    with h5py.File(out, "r") as f:
        data = {k: f[k][()] for k in f.keys()}
    return res, report, data, out


def test_every_command_becomes_one_transition(lift_dataset) -> None:
    res, report, data, _ = lift_dataset
    assert report.steps == res.steps
    assert report.kept == res.steps and report.dropped == {}
    assert report.episodes == len(res.episodes) == 2
    # Seeded: the low-noise episode succeeds (terminal), the noisy one hits the horizon (timeout).
    assert [e["success"] for e in res.episodes] == [True, False]
    assert report.successes == sum(e["success"] for e in res.episodes)
    assert sum(c["read"] for c in report.bags[0].topics.values()) == report.messages
    for topic, counts in report.bags[0].topics.items():
        assert counts["read"] == counts["expected"] == res.published[topic], topic
    lengths = np.bincount(data["episode_ids"])
    assert lengths.tolist() == [e["steps"] for e in res.episodes]


def test_observations_equal_what_the_sim_published(lift_dataset) -> None:
    from bag_check import read_mcap

    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.spec import codec as cv

    res, _report, data, _ = lift_dataset
    spec = load_task_spec("lift")
    # The commands at full precision, read with the independent mcap + mcap_ros2 reader.
    commands = {cv.header_stamp_ns(m): cv.command_to_array(m, spec) for m in read_mcap(res.path)["/fdq/command"]}
    arm = RobosuiteArm(spec, horizon=HORIZON, seed=SEED)
    try:
        for index, ep in enumerate(res.episodes):
            rows = np.flatnonzero(data["episode_ids"] == index)
            state = arm.reset(SEED, ep["episode"])
            for k, row in enumerate(rows):
                np.testing.assert_array_equal(
                    data["observations"][row], state.low_dim(LOW_DIM_KEYS).astype(np.float32),
                    err_msg=f"episode {index} step {k}")
                command = commands[int(data["stamps_ns"][row])]
                np.testing.assert_array_equal(data["actions"][row], command.astype(np.float32))
                state = arm.step(command)
                np.testing.assert_array_equal(
                    data["next_observations"][row], state.low_dim(LOW_DIM_KEYS).astype(np.float32))
                assert data["rewards"][row] == (1.0 if state.success else 0.0)
            last = rows[-1]
            assert bool(data["terminals"][last]) == ep["success"]
            assert bool(data["timeouts"][last]) == (not ep["success"])
            assert not data["terminals"][rows[:-1]].any() and not data["timeouts"][rows[:-1]].any()
    finally:
        arm.close()


def test_dataset_reads_back_with_the_core_reader(lift_dataset) -> None:
    from fdq_core.data.hdf5 import read_hdf5

    _res, _report, _data, out = lift_dataset
    ds = read_hdf5(Path(out))
    spec = load_task_spec("lift")
    assert ds.obs_dim == spec.obs_dim and ds.act_dim == spec.act_dim
    assert ds.feature_names == spec.feature_names
    assert ds.attrs["task_fingerprint"] == spec.fingerprint()
