"""The converter on a real cell's joint states and frames: a merged joint_state_broadcaster (joints in
its own order, extra joints) converts by name; a feature with `frame_id` counts a message in another
frame as unusable, like any unreadable message (named in the report), never as data."""

from __future__ import annotations

from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest

from fdq_ros.convert.converter import BagConversionError, convert_bags

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "episode_ids")


def _assert_standard(path: Path) -> None:
    with h5py.File(path, "r") as f:
        got = {k: f[k][()] for k in KEYS}
    for key, value in bb.expected_standard().items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)


def _js_as(records: list[bb.Record], order: list[str]) -> list[bb.Record]:
    """Each /js message republished with the joints in `order` (an unknown joint reads 42.0)."""
    out = []
    for r in records:
        if r.topic == "/js":
            value = dict(zip(r.msg.name, r.msg.position.tolist(), strict=True))
            stamp = r.msg.header.stamp.sec * 1_000_000_000 + r.msg.header.stamp.nanosec
            r = bb.Record(r.log, r.topic, bb.joint_state(stamp, order, [value.get(n, 42.0) for n in order]))
        out.append(r)
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_merged_joint_states_in_another_order_convert_by_name(tmp_path: Path, storage: str) -> None:
    records = _js_as(bb.standard_recording(), ["wrist", "arm", "gripper_base", "finger"])
    bag = bb.write_rosbags(tmp_path / "bag", records, storage)
    report = convert_bags([bag], bb.write_spec(tmp_path), tmp_path / "out.hdf5")
    _assert_standard(tmp_path / "out.hdf5")
    assert report.kept == 6 and not report.bags[0].invalid


def test_a_joint_missing_from_the_names_is_named(tmp_path: Path) -> None:
    records = _js_as(bb.standard_recording(), ["arm", "fingers"])
    bag = bb.write_rosbags(tmp_path / "bag", records)
    with pytest.raises(BagConversionError, match=r"unreadable messages: /js: .*joint 'finger' missing"):
        convert_bags([bag], bb.write_spec(tmp_path), tmp_path / "out.hdf5")


def test_a_message_in_another_frame_is_unusable_and_reported(tmp_path: Path) -> None:
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace(
        "fields: [pose.position.x, pose.position.y]}", "fields: [pose.position.x, pose.position.y], frame_id: world}"))
    records = []
    for r in bb.recording([bb.Episode(states=5, commands=4, success_at=4), bb.Episode(states=5, commands=4)]):
        if r.topic == "/eef" and r.log == bb.T0 + (6 + 2) * bb.PERIOD + 1_000_000:  # episode 1, k = 2
            r.msg.header.frame_id = "camera_color_optical_frame"
        records.append(r)
    bag = bb.write_rosbags(tmp_path / "bag", records)
    report = convert_bags([bag], spec, tmp_path / "out.hdf5")
    _assert_standard(tmp_path / "out.hdf5")  # as if that message had been dropped
    assert report.dropped == {"next_stale:/eef": 1, "stale:/eef": 1}
    assert report.bags[0].invalid == {"invalid:/eef": 1}
    (error,) = report.bags[0].first_errors
    assert "/eef: header.frame_id is 'camera_color_optical_frame', the task spec expects 'world'" in error
    assert "camera_color_optical_frame" in report.format()


def test_commands_named_in_another_order_convert_by_name(tmp_path: Path) -> None:
    records = []
    for r in bb.standard_recording():
        if r.topic == "/cmd":
            dx, dy = r.msg.position.tolist()
            stamp = r.msg.header.stamp.sec * 1_000_000_000 + r.msg.header.stamp.nanosec
            r = bb.Record(r.log, r.topic, bb.joint_state(stamp, ["dz", "dy", "dx"], [7.0, dy, dx]))
        records.append(r)
    bag = bb.write_rosbags(tmp_path / "bag", records)
    convert_bags([bag], bb.write_spec(tmp_path), tmp_path / "out.hdf5")
    _assert_standard(tmp_path / "out.hdf5")
