"""Deployment parity on the cell-shaped bags (test/cell_bags.py): what the converter wrote is what the
policy node sees and sends, bit for bit. The observation: the bags' messages (100 Hz joint states, the
tool pose from /tf, the late tracker) delivered to the policy node's subscriptions in live order leave
the converter's observation at every step. The command: each dataset action, sent as the node sends
it (one message per part: a TwistStamped arm, a Float64 gripper) and read back as the converter reads a
bag, is that action again."""

from __future__ import annotations

from pathlib import Path

import cell_bags as cb
import h5py
import numpy as np
import pytest
from real_cell import RecordingPolicy, replay_to_node, stand_in_for_tf2_msgs

from fdq_ros.convert.converter import convert_bags


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cell")
    truth = cb.write_cell_bags(folder / "bags", episodes=4, seed=5, storage="sqlite3")
    spec = cb.cell_spec()
    out = folder / "cell.hdf5"
    convert_bags([folder / "bags"], spec, out)
    with h5py.File(out) as f:
        data = {k: f[k][()] for k in ("stamps_ns", "observations", "actions")}
    return truth, spec, data


def test_the_policy_node_assembles_the_converters_observation_from_the_cell(cell, ros_context, monkeypatch):
    from fdq_ros.nodes.policy import PolicyNode, PolicyNodeConfig

    truth, spec, data = cell
    stand_in_for_tf2_msgs(monkeypatch)
    node = PolicyNode(spec, policy=RecordingPolicy(spec), context=ros_context,
                      config=PolicyNodeConfig(mode="timer", diagnostics_period_s=0.0))
    try:
        for bag in truth.bags:  # one bag per episode, as a cell logs: the node sees them one after another
            stamps = [int(s) for s in data["stamps_ns"].tolist()]
            converted = {t: o for t, o in zip(stamps, data["observations"], strict=True)}
            mine = {t: o for t, o in converted.items() if _in_bag(truth, bag, t)}
            assert replay_to_node(node, [bag], spec, mine) == len(mine) > 0
        assert node.counts["skipped_observations"] == 0
    finally:
        node.destroy_node()


def _in_bag(truth: cb.CellTruth, bag: Path, t: int) -> bool:
    ep = next(e for e in truth.episodes if e.bag == bag)
    return int(ep.ticks_ns[0]) <= t <= int(ep.ticks_ns[-1])


def test_the_command_the_node_sends_reads_back_as_the_dataset_action(cell):
    """The node's builders (one per part, as CommandPublisher has them) and the converter's readers
    (topic_reader over each part's fields, on rosbags' decoding of the CDR the node would send)."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    from fdq_ros.spec import codec as cv
    from fdq_ros.spec.extractor import topic_reader

    _truth, spec, data = cell
    store = get_typestore(Stores.ROS2_JAZZY)
    parts = spec.command.parts
    builders = [cv.CommandBuilder(p, reuse=True, period_s=spec.dt) for p in parts]
    readers = [topic_reader(spec, p.topic, what=p.topic, extra=[(p.fields, None)]) for p in parts]
    defs = [store.get_msgdef(p.type) for p in parts]
    assert [p.type for p in parts] == ["geometry_msgs/msg/TwistStamped", "std_msgs/msg/Float64"]
    for stamp, action in zip(data["stamps_ns"].tolist(), data["actions"].astype(np.float64), strict=True):
        back = []
        for part, build, read, msgdef in zip(parts, builders, readers, defs, strict=True):
            raw = bytes(serialize_message(build(action[part.slice], stamp)))
            msg, _end = msgdef.deserialize_cdr_le(raw[4:], 0, msgdef.cls, store)
            back.extend(read(msg))
        np.testing.assert_array_equal(np.asarray(back, dtype=np.float32), action.astype(np.float32))
