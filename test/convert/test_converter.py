"""Converter: tiny bags written here (rosbags mcap + sqlite3, mcap_ros2) -> exact expected datasets,
and every kind of bad input the converter promises to handle."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest

from fdq_ros.convert.converter import BagConversionError, convert_bags, main, strip_ros_args

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "episode_ids")


def _read(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in KEYS}


def _assert_expected(path: Path, expected: dict[str, np.ndarray]) -> None:
    got = _read(path)
    for key, value in expected.items():
        assert got[key].dtype == value.dtype, key
        np.testing.assert_array_equal(got[key], value, err_msg=key)


def _make_bag(tmp_path: Path, kind: str, records: list[bb.Record], **kw) -> Path:
    if kind == "mcap_ros2":
        return bb.write_mcap_ros2(tmp_path / "bag.mcap", records, **kw)
    return bb.write_rosbags(tmp_path / f"bag_{kind}", records, kind, **kw)


@pytest.fixture
def spec(tmp_path: Path) -> Path:
    return bb.write_spec(tmp_path)


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "mcap_ros2"])
def test_hand_computed_dataset(tmp_path: Path, spec: Path, kind: str) -> None:
    bag = _make_bag(tmp_path, kind, bb.standard_recording())
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    assert report.steps == 8
    assert report.kept == 6
    assert report.dropped == {"next_stale:/eef": 1, "stale:/eef": 1}
    assert (report.episodes, report.successes, report.terminals, report.timeouts) == (2, 1, 1, 1)
    assert report.ended_by == {"success": 1, "end": 1}
    topics = report.bags[0].topics
    assert {t: (c["expected"], c["read"]) for t, c in topics.items()} == {
        "/cmd": (8, 8), "/eef": (9, 9), "/js": (10, 10), "/task_state": (10, 10),
    }
    text = report.format()
    assert "kept 6 transitions, dropped 2" in text and "stale:/eef: 1" in text


def test_attributes_and_core_reader(tmp_path: Path, spec: Path) -> None:
    from fdq_core.data.hdf5 import read_hdf5

    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    convert_bags([bag], spec, out)
    ds = read_hdf5(out)
    assert len(ds) == 6 and ds.obs_dim == 4 and ds.act_dim == 2
    assert ds.feature_names == ["pos[0]", "pos[1]", "grip", "quat_w"]
    assert ds.attrs["control_rate_hz"] == 10.0
    assert ds.attrs["fdq_format_version"] == 2
    assert ds.attrs["converter_version"]
    assert "name: tiny" in ds.attrs["task_spec"]
    (source,) = ds.attrs["source_bags"]
    assert source["path"] == str(bag) and len(source["sha256"]) == 64
    assert ds.attrs["conversion_report"]["kept"] == 6


def test_folder_of_bags_numbers_episodes_across_bags(tmp_path: Path, spec: Path) -> None:
    folder = tmp_path / "bags"
    folder.mkdir()
    bb.write_rosbags(folder / "a", bb.standard_recording(), "mcap")
    bb.write_rosbags(folder / "b", bb.standard_recording(), "sqlite3")
    out = tmp_path / "out.hdf5"
    report = convert_bags([folder], spec, out)
    got = _read(out)
    assert len(report.bags) == 2 and report.kept == 12 and report.episodes == 4
    np.testing.assert_array_equal(got["episode_ids"], [0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 3, 3])
    np.testing.assert_array_equal(got["observations"][6:], bb.expected_standard()["observations"])


def test_missing_metadata_reads_the_storage_file(tmp_path: Path, spec: Path) -> None:
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    (bag / "metadata.yaml").unlink()
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    assert report.bags[0].path.endswith(".mcap")
    _assert_expected(out, bb.expected_standard())


def test_sqlite_without_metadata(tmp_path: Path, spec: Path) -> None:
    bag = _make_bag(tmp_path, "sqlite3", bb.standard_recording())
    (bag / "metadata.yaml").unlink()
    out = tmp_path / "out.hdf5"
    convert_bags([next(bag.glob("*.db3"))], spec, out)
    _assert_expected(out, bb.expected_standard())


# -- damaged bags ------------------------------------------------------------------------------


def _long_recording() -> list[bb.Record]:
    return bb.recording([bb.Episode(states=40, commands=39, success_at=39) for _ in range(4)])


def test_truncated_mcap_fails_then_salvages_prefix(tmp_path: Path, spec: Path) -> None:
    bag = bb.write_mcap_ros2(tmp_path / "bag.mcap", _long_recording(), chunk_size=2048)
    full = tmp_path / "full.hdf5"
    complete = convert_bags([bag], spec, full)
    data = bag.read_bytes()
    bag.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "out.hdf5"
    with pytest.raises(BagConversionError, match=r"truncated.*--salvage"):
        convert_bags([bag], spec, out)
    assert not out.exists()
    report = convert_bags([bag], spec, out, salvage=True)
    salvage = report.bags[0].salvage
    assert salvage and salvage["chunks_read"] > 0 and salvage["bytes_read"] < salvage["bytes_total"]
    assert 0 < report.kept < complete.kept
    # The salvaged prefix is exactly the start of the full dataset.
    got, ref = _read(out), _read(full)
    n = len(got["rewards"])
    for key in ("observations", "actions", "rewards", "next_observations", "terminals"):
        np.testing.assert_array_equal(got[key], ref[key][:n], err_msg=key)
    assert "SALVAGED" in report.format()


def test_truncated_rosbags_mcap_message_names_the_file(tmp_path: Path, spec: Path) -> None:
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    file = next(bag.glob("*.mcap"))
    file.write_bytes(file.read_bytes()[:-200])
    with pytest.raises(BagConversionError, match=r"bag_mcap.*truncated.*--salvage"):
        convert_bags([bag], spec, tmp_path / "out.hdf5")


def _message_record_offsets(data: bytes, topic_channel: int | None = None) -> list[int]:
    """Offsets of message records (opcode 0x05) inside the uncompressed chunks rosbags writes."""
    import struct

    offsets = []
    pos = 8
    while pos < len(data) - 8:
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:  # chunk: start, end, size, crc, compression string, records length
            body = pos + 9
            comp_len = struct.unpack_from("<I", data, body + 28)[0]
            records_start = body + 32 + comp_len + 8
            inner = records_start
            end = body + length
            while inner < end:
                iop, ilen = data[inner], struct.unpack_from("<Q", data, inner + 1)[0]
                if iop == 0x05:
                    channel = struct.unpack_from("<H", data, inner + 9)[0]
                    if topic_channel is None or channel == topic_channel:
                        offsets.append(inner)
                inner += 9 + ilen
        pos += 9 + length
    return offsets


def test_corrupted_chunk_detected_by_counts(tmp_path: Path, spec: Path) -> None:
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    file = next(bag.glob("*.mcap"))
    data = bytearray(file.read_bytes())
    offsets = _message_record_offsets(bytes(data))
    data[offsets[10]] = 0x7F  # an unknown opcode: every reader silently skips that message
    file.write_bytes(bytes(data))
    out = tmp_path / "out.hdf5"
    with pytest.raises(BagConversionError, match=r"corrupted.*messages in the bag's index, \d+ read.*--salvage"):
        convert_bags([bag], spec, out)
    assert not out.exists()
    report = convert_bags([bag], spec, out, salvage=True)
    assert any("index" in w for w in report.bags[0].warnings)
    counts = report.bags[0].topics
    assert sum(c["expected"] - c["read"] for c in counts.values()) == 1


def test_corrupted_compressed_chunk_is_skipped_with_salvage(tmp_path: Path, spec: Path) -> None:
    bag = bb.write_mcap_ros2(tmp_path / "bag.mcap", _long_recording(), chunk_size=2048)
    data = bytearray(bag.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 16] = b"\xab" * 16
    bag.write_bytes(bytes(data))
    out = tmp_path / "out.hdf5"
    with pytest.raises(BagConversionError, match=r"corrupt|damaged|missing"):
        convert_bags([bag], spec, out)
    assert not out.exists()
    report = convert_bags([bag], spec, out, salvage=True)
    assert report.kept > 0
    assert report.bags[0].salvage["chunks_skipped"] + len(report.bags[0].warnings) > 0


# -- wrong or odd content ----------------------------------------------------------------------


def test_empty_bag(tmp_path: Path, spec: Path) -> None:
    bag = _make_bag(tmp_path, "mcap", [])
    with pytest.raises(BagConversionError, match="empty"):
        convert_bags([bag], spec, tmp_path / "out.hdf5")


def test_absent_topic_lists_topics_present(tmp_path: Path, spec: Path) -> None:
    types = {k: v for k, v in bb.TYPES.items() if k != "/js"}
    records = [r for r in bb.standard_recording() if r.topic != "/js"]
    bag = _make_bag(tmp_path, "sqlite3", records, types=types)
    with pytest.raises(BagConversionError, match=r"needs topic\(s\) \['/js'\].*Topics in the bag: /cmd \(sensor_msgs/msg/JointState\), /eef"):
        convert_bags([bag], spec, tmp_path / "out.hdf5")


def test_wrong_message_type(tmp_path: Path, spec: Path) -> None:
    types = dict(bb.TYPES)
    types["/eef"] = "geometry_msgs/msg/PointStamped"
    ts = bb.TS.types
    records = []
    for r in bb.standard_recording():
        if r.topic == "/eef":
            r = bb.Record(r.log, r.topic, ts["geometry_msgs/msg/PointStamped"](
                header=r.msg.header, point=ts["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0)))
        records.append(r)
    bag = _make_bag(tmp_path, "mcap", records, types=types)
    with pytest.raises(BagConversionError, match=r"wrong message type: /eef is geometry_msgs/msg/PointStamped.*expects geometry_msgs/msg/PoseStamped"):
        convert_bags([bag], spec, tmp_path / "out.hdf5")


def test_nan_steps_are_dropped_and_counted(tmp_path: Path, spec: Path) -> None:
    records = bb.recording([bb.Episode(states=5, commands=4, success_at=4, nan_at={2})])
    bag = _make_bag(tmp_path, "mcap", records)
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    assert report.dropped == {"nonfinite:pos[0]": 1, "next_nonfinite:pos[0]": 1}
    got = _read(out)
    assert np.isfinite(got["observations"]).all() and np.isfinite(got["next_observations"]).all()
    np.testing.assert_array_equal(got["observations"][:, 0], [0.0, 3.0])
    with pytest.raises(BagConversionError, match=r"--strict: 2 step\(s\) would be dropped"):
        convert_bags([bag], spec, tmp_path / "strict.hdf5", strict=True)
    assert not (tmp_path / "strict.hdf5").exists()


def test_stamps_out_of_order_still_align(tmp_path: Path, spec: Path) -> None:
    records = bb.standard_recording()
    # Swap the log order of two /js messages and two commands: stamps now arrive out of order.
    js = [i for i, r in enumerate(records) if r.topic == "/js"]
    cmd = [i for i, r in enumerate(records) if r.topic == "/cmd"]
    for a, b in ((js[1], js[2]), (cmd[1], cmd[2])):
        records[a].msg, records[b].msg = records[b].msg, records[a].msg
    bag = _make_bag(tmp_path, "mcap", records)
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    assert report.bags[0].out_of_order == {"/js": 1, "command": 1}


def test_episode_with_no_steps_is_counted(tmp_path: Path, spec: Path) -> None:
    records = bb.recording([
        bb.Episode(states=4, commands=3, success_at=3),
        bb.Episode(states=1, commands=0),  # reset, then nothing commanded
        bb.Episode(states=3, commands=2),
    ])
    bag = _make_bag(tmp_path, "mcap", records)
    report = convert_bags([bag], spec, tmp_path / "out.hdf5")
    got = _read(tmp_path / "out.hdf5")
    assert report.episodes == 2 and report.kept == 5
    np.testing.assert_array_equal(got["episode_ids"], [0, 0, 0, 1, 1])
    np.testing.assert_array_equal(got["observations"][3:, 0], [200.0, 201.0])


def test_gap_splits_episode_with_timeout(tmp_path: Path, spec: Path) -> None:
    records = bb.recording([bb.Episode(states=6, commands=5, drop={("/cmd", 2)})])
    bag = _make_bag(tmp_path, "mcap", records)
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    got = _read(out)
    # Without command 2, transition 1 -> 3 would skip a step: the episode is cut after 1.
    np.testing.assert_array_equal(got["observations"][:, 0], [0.0, 1.0, 3.0, 4.0])
    np.testing.assert_array_equal(got["next_observations"][:, 0], [1.0, 2.0, 4.0, 5.0])
    np.testing.assert_array_equal(got["timeouts"], [False, True, False, True])
    assert report.bags[0].gaps == 1


def test_horizon_truncates(tmp_path: Path) -> None:
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("horizon: 50", "horizon: 3"))
    bag = _make_bag(tmp_path, "mcap", bb.recording([bb.Episode(states=6, commands=5)]))
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    got = _read(out)
    np.testing.assert_array_equal(got["timeouts"], [False, False, True])
    assert report.dropped == {"past_horizon": 2} and report.ended_by == {"horizon": 1}


def test_reward_from_success(tmp_path: Path) -> None:
    text = bb.TINY_SPEC.replace(
        'reward: {source: topic, topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[0]", name: reward}',
        "reward: {source: success}",
    )
    spec = bb.write_spec(tmp_path, text)
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    convert_bags([bag], spec, out)
    np.testing.assert_array_equal(_read(out)["rewards"], np.array([0, 0, 0, 1, 0, 0], dtype=np.float32))


def test_failed_conversion_leaves_no_file(tmp_path: Path, spec: Path) -> None:
    out = tmp_path / "out.hdf5"
    out.write_bytes(b"previous")
    bag = _make_bag(tmp_path, "mcap", [])
    with pytest.raises(BagConversionError):
        convert_bags([bag], spec, out)
    assert out.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.hdf5")] == []


# -- CLI ---------------------------------------------------------------------------------------


def test_cli_strips_ros_args_and_writes_report(tmp_path: Path, spec: Path, capsys) -> None:
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    report_json = tmp_path / "report.json"
    rc = main([str(bag), "--spec", str(spec), "--out", str(out), "--no-progress",
               "--report-json", str(report_json), "--ros-args", "-r", "__node:=conv", "--"])
    assert rc == 0
    assert "kept 6 transitions" in capsys.readouterr().out
    assert json.loads(report_json.read_text())["kept"] == 6
    assert strip_ros_args(["a", "--ros-args", "-p", "x:=1"]) == ["a"]


def test_cli_error_exit_names_the_problem(tmp_path: Path, spec: Path, capsys) -> None:
    rc = main([str(tmp_path / "nope"), "--spec", str(spec), "--out", str(tmp_path / "o.hdf5")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nope: no such file or directory" in err


def test_random_bytes_named_mcap_are_not_an_mcap_file_not_a_truncated_one(tmp_path: Path, spec: Path, capsys) -> None:
    bag = tmp_path / "x.mcap"
    bag.write_bytes(np.random.default_rng(8).bytes(5000))
    for salvage in ([], ["--salvage"]):  # --salvage cannot help, and says the same
        rc = main([str(bag), "--spec", str(spec), "--out", str(tmp_path / "o.hdf5"), *salvage])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and "not an MCAP file (bad magic" in err, err
    assert not list(tmp_path.glob("o.hdf5*"))


def test_cli_bad_spec(tmp_path: Path, capsys) -> None:
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    rc = main([str(bag), "--spec", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o.hdf5")])
    assert rc == 2 and "task spec" in capsys.readouterr().err


def test_not_a_bag(tmp_path: Path, spec: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagConversionError, match="not a bag"):
        convert_bags([tmp_path / "notes.txt"], spec, tmp_path / "o.hdf5")
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(BagConversionError, match="no bag found"):
        convert_bags([empty], spec, tmp_path / "o.hdf5")
    shutil.rmtree(empty)


def test_grid_steps_match_command_steps_on_lockstep_data(tmp_path: Path) -> None:
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("step_source: command", "step_source: grid"))
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    # The commands pause for two periods at the reset (longer than gap_s): the grid has no steps
    # there and starts again at the next episode's first command.
    assert report.steps == 8
    assert report.dropped == {"next_stale:/eef": 1, "stale:/eef": 1}


def test_grid_step_without_a_fresh_command_is_dropped(tmp_path: Path) -> None:
    # gap_s above two periods: one lost command is a hole in the grid, not a pause that ends the episode
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("step_source: command", "step_source: grid, gap_s: 0.25"))
    bag = _make_bag(tmp_path, "mcap", bb.recording([bb.Episode(states=6, commands=5, drop={("/cmd", 2)})]))
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    got = _read(out)
    np.testing.assert_array_equal(got["observations"][:, 0], [0.0, 1.0, 3.0, 4.0])
    np.testing.assert_array_equal(got["next_observations"][:, 0], [1.0, 2.0, 4.0, 5.0])
    np.testing.assert_array_equal(got["timeouts"], [False, False, False, True])
    assert report.dropped == {"stale:command": 1} and report.bags[0].gaps == 0


def test_grid_ends_the_episode_where_the_commands_pause_longer_than_gap_s(tmp_path: Path) -> None:
    # default gap_s (one period + tolerance): a lost command is a pause, as with step_source: command
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("step_source: command", "step_source: grid"))
    bag = _make_bag(tmp_path, "mcap", bb.recording([bb.Episode(states=6, commands=5, drop={("/cmd", 2)})]))
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    got = _read(out)
    np.testing.assert_array_equal(got["observations"][:, 0], [0.0, 1.0, 3.0, 4.0])
    np.testing.assert_array_equal(got["next_observations"][:, 0], [1.0, 2.0, 4.0, 5.0])
    np.testing.assert_array_equal(got["timeouts"], [False, True, False, True])
    assert report.dropped == {} and report.bags[0].gaps == 1


def test_log_time_alignment(tmp_path: Path) -> None:
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("stamp: header", "stamp: log"))
    bag = _make_bag(tmp_path, "sqlite3", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    assert report.dropped == {"next_stale:/eef": 1, "stale:/eef": 1}


def test_joints_are_read_by_name_and_a_missing_one_is_refused(tmp_path: Path, spec: Path) -> None:
    def recorded(names: list[str]) -> list[bb.Record]:
        out = []
        for r in bb.standard_recording():
            if r.topic == "/js":  # the same joints, listed the other way round (a merged joint_state_broadcaster)
                r = bb.Record(r.log, r.topic, bb.joint_state(r.msg.header.stamp.sec * 1_000_000_000
                                                             + r.msg.header.stamp.nanosec, names, r.msg.position[::-1]))
            out.append(r)
        return out

    bag = _make_bag(tmp_path, "mcap", recorded(["finger", "arm"]))
    convert_bags([bag], spec, tmp_path / "out.hdf5")
    _assert_expected(tmp_path / "out.hdf5", bb.expected_standard())
    shutil.rmtree(bag)
    bag = _make_bag(tmp_path, "mcap", recorded(["fingers", "arm"]))
    with pytest.raises(BagConversionError, match=r"unreadable messages: /js: .*joint 'finger' missing"):
        convert_bags([bag], spec, tmp_path / "missing.hdf5")


def test_aligner_memory_stays_bounded_without_commands() -> None:
    from fdq_ros.convert.align import AlignConfig, StepAligner

    aligner = StepAligner(AlignConfig(topics=["/a"], scalar_names=["a"], obs_order=None,
                                      period_ns=bb.PERIOD, tolerance_ns=bb.PERIOD // 2, settle_ns=10 * bb.PERIOD))
    for k in range(20000):
        t = k * bb.PERIOD
        aligner.add_feature(0, t, t, (float(k),))
        aligner.add_success(t, t, 0.0)
        aligner.add_episode(t, t, 0.0)
        aligner.add_reward(t, t, 0.0)
        if k % 100 == 0:
            aligner.trim()
    assert len(aligner.features[0].stamps) < 2500 and len(aligner.features[0]) < 200
    aligner.add_command(19999 * bb.PERIOD, 20000 * bb.PERIOD, (0.0,))  # answers the last state
    t = 20001 * bb.PERIOD
    aligner.add_feature(0, t, t, (1.0,))
    aligner.add_success(t, t, 0.0)
    aligner.add_episode(t, t, 0.0)
    aligner.add_reward(t, t, 0.0)
    aligner.advance(t)
    (step,) = aligner.events
    assert step.obs == (19999.0,) and step.obs_problem is None  # the sample before the command kept


def test_salvage_undoes_rosbag2_message_compression(tmp_path: Path, spec: Path) -> None:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    bag = tmp_path / "bag"
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with writer:
        conns = {t: writer.add_connection(t, m, typestore=bb.TS) for t, m in bb.TYPES.items()}
        for rec in bb.standard_recording():
            writer.write(conns[rec.topic], rec.log, bb.TS.serialize_cdr(rec.msg, bb.TYPES[rec.topic]))
    out = tmp_path / "out.hdf5"
    convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    report = convert_bags([bag], spec, out, salvage=True)  # record by record, same result
    _assert_expected(out, bb.expected_standard())
    assert report.bags[0].salvage["chunks_skipped"] == 0 and not report.bags[0].warnings


def test_success_that_does_not_end_the_episode(tmp_path: Path) -> None:
    spec = bb.write_spec(tmp_path, bb.TINY_SPEC.replace("success_ends_episode: true", "success_ends_episode: false"))
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    expected = bb.expected_standard()
    expected["terminals"] = np.zeros(6, bool)
    expected["timeouts"] = np.array([False, False, False, True, False, True])
    _assert_expected(out, expected)
    assert report.successes == 1 and report.terminals == 0 and report.ended_by == {"episode": 1, "end": 1}


def test_duplicate_and_late_commands_are_dropped(tmp_path: Path, spec: Path) -> None:
    records = bb.standard_recording()
    cmds = [r for r in records if r.topic == "/cmd"]
    records.append(bb.Record(cmds[1].log + 1, "/cmd", cmds[1].msg))  # same stamp again, right after
    records.append(bb.Record(cmds[2].log + 2 * bb.PERIOD, "/cmd", cmds[2].msg))  # after its step resolved
    bag = _make_bag(tmp_path, "mcap", sorted(records))
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    assert report.dropped == {"duplicate:command": 1, "late:command": 1, "next_stale:/eef": 1, "stale:/eef": 1}
    assert not any(f["lying"] for f in report.stamps.values())


def test_a_stamp_far_from_its_receive_time_is_a_lying_stamp_and_dropped(tmp_path: Path, spec: Path) -> None:
    """A command logged a second after its stamp (a clock step, a stuck driver): its step was resolved
    long ago, and nothing may be placed by a stamp that far from when it arrived; counted per topic."""
    records = bb.standard_recording()
    cmds = [r for r in records if r.topic == "/cmd"]
    eef = [r for r in records if r.topic == "/eef"]
    records.append(bb.Record(cmds[3].log + 10 * bb.PERIOD, "/cmd", cmds[2].msg))
    records.append(bb.Record(eef[2].log + 10 * bb.PERIOD, "/eef", eef[1].msg))
    bag = _make_bag(tmp_path, "mcap", sorted(records))
    out = tmp_path / "out.hdf5"
    report = convert_bags([bag], spec, out)
    _assert_expected(out, bb.expected_standard())
    assert report.bags[0].lying_stamps == {"/cmd": 1, "/eef": 1}
    assert report.stamps["/cmd"]["lying"] == 1 and report.stamps["/cmd"]["judged"]
    assert "lying stamps" in report.format()
    (tmp_path / "skew").mkdir()
    loose = bb.write_spec(tmp_path / "skew", bb.TINY_SPEC.replace("step_source: command}",
                                                                  "step_source: command, max_stamp_skew_s: 2.0}"))
    report = convert_bags([bag], loose, out)  # the setting moves the line: then the late command is merely late
    assert report.dropped["late:command"] == 1
    assert not report.bags[0].lying_stamps


def test_strict_error_type(tmp_path: Path, spec: Path) -> None:
    from fdq_ros.convert.converter import StrictModeError

    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    with pytest.raises(StrictModeError):
        convert_bags([bag], spec, tmp_path / "out.hdf5", strict=True)


def test_cli_reward_signal_relabels_rewards(tmp_path: Path, capsys) -> None:
    text = bb.TINY_SPEC + (
        'signals:\n  success_as_reward: {topic: /task_state, type: sensor_msgs/msg/JointState, field: "position[1]", '
        "name: success}\n"
    )
    spec = bb.write_spec(tmp_path, text)
    bag = _make_bag(tmp_path, "mcap", bb.standard_recording())
    plain, relabelled = tmp_path / "plain.hdf5", tmp_path / "relabelled.hdf5"
    assert main([str(bag), "--spec", str(spec), "--out", str(plain), "--no-progress"]) == 0
    assert main([str(bag), "--spec", str(spec), "--out", str(relabelled), "--no-progress",
                 "--reward-signal", "success_as_reward"]) == 0
    got, base = _read(relabelled), _read(plain)
    np.testing.assert_array_equal(got["rewards"], np.array([0, 0, 0, 1, 0, 0], dtype=np.float32))
    assert not np.array_equal(got["rewards"], base["rewards"])
    np.testing.assert_array_equal(got["observations"], base["observations"])
    with h5py.File(relabelled, "r") as f:
        assert "success_as_reward" in json.dumps(dict(f.attrs), default=str)

    rc = main([str(bag), "--spec", str(spec), "--out", str(tmp_path / "x.hdf5"), "--reward-signal", "dense"])
    err = capsys.readouterr().err
    assert rc == 2 and "'dense'" in err and "success_as_reward" in err
    assert not (tmp_path / "x.hdf5").exists()


def test_bag_to_dataset_takes_ros_parameters(tmp_path, capsys):
    """`ros2 run fdq_ros bag_to_dataset --ros-args -p ...` exited 2 asking for positional arguments: its
    settings are ConvertConfig's fields, as flags (fdq-convert) and as ROS parameters."""
    from fdq_core.data.hdf5 import read_hdf5
    from fdq_ros.tools.bag_to_dataset import main as bag_to_dataset

    spec = bb.write_spec(tmp_path)
    bag = bb.write_rosbags(tmp_path / "bag", bb.standard_recording())
    out = tmp_path / "d.hdf5"
    assert bag_to_dataset(["--ros-args", "-p", f"bags:=[{bag}]", "-p", f"spec:={spec}", "-p", f"out:={out}",
                           "-p", "progress:=false"]) == 0
    data = read_hdf5(out)
    assert len(data) == len(bb.expected_standard()["actions"])
    capsys.readouterr()
    assert bag_to_dataset(["--ros-args", "-p", f"spec:={spec}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == ["bag_to_dataset: error: set the parameters bags, out (-p bags:=\"[a, b]\" -p "
                                "spec:=lift -p out:=data.hdf5, or a --params-file)"]
    assert bag_to_dataset(["--ros-args", "-p", "bagz:=[x]"]) == 2
    assert "bagz" in capsys.readouterr().err


def test_bag_to_dataset_speaks_under_its_own_name(capsys):
    """Its --help and errors said `usage: fdq-convert`: a user of `ros2 run fdq_ros bag_to_dataset` is told
    its own command, and how to give the settings as ROS parameters."""
    from fdq_ros.tools.bag_to_dataset import main as bag_to_dataset

    with pytest.raises(SystemExit) as done:
        bag_to_dataset(["--help"])
    assert done.value.code == 0
    help_text = capsys.readouterr().out
    assert help_text.startswith("usage: bag_to_dataset ") and "fdq-convert" not in help_text
    assert "--ros-args -p bags:=" in help_text
    with pytest.raises(SystemExit) as done:
        bag_to_dataset([])
    assert done.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "bag_to_dataset: error: the following arguments are required: BAG, --spec, --out")
