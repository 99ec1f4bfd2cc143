"""A split recording whose metadata.yaml is missing (the recorder was killed before writing it): rosbag2
names its files `<directory>_<N>`, and they are one bag, read in N's order, merged by log time — not
twelve bags of one episode each in name order (_10 before _2), which cut every episode at the file
boundaries and labelled each cut a timeout. Its truncated last file is salvaged with the others."""

from __future__ import annotations

import shutil
from pathlib import Path

import bag_builder as bb
import h5py
import numpy as np
import pytest

from fdq_ros.convert.converter import BagConversionError, convert_bags
from fdq_ros.convert.inspect import inspect_bags
from fdq_ros.convert.sources import resolve_bags

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts", "episode_ids")
FILES = 12


def _records() -> list[bb.Record]:
    return bb.recording([bb.Episode(states=12, commands=11, success_at=11 if e % 2 else None) for e in range(4)])


def _split(tmp_path: Path, storage: str) -> Path:
    """The recording cut into FILES storage files by log time, named as rosbag2 names them, no metadata.yaml."""
    records = _records()
    folder = tmp_path / "rec"
    folder.mkdir()
    suffix = ".mcap" if storage == "mcap" else ".db3"
    for k, chunk in enumerate(np.array_split(np.arange(len(records)), FILES)):
        one = bb.write_rosbags(tmp_path / f"rec_{k}", [records[i] for i in chunk], storage=storage)
        shutil.move(next(one.glob(f"*{suffix}")), folder / f"rec_{k}{suffix}")
        shutil.rmtree(one)
    return folder


def _read(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path) as f:
        return {k: f[k][()] for k in KEYS}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_split_without_metadata_is_one_bag_in_file_number_order(tmp_path, storage):
    spec = bb.write_spec(tmp_path)
    whole = bb.write_rosbags(tmp_path / "whole", _records(), storage=storage)
    convert_bags([whole], spec, tmp_path / "whole.hdf5")
    folder = _split(tmp_path, storage)
    (bag,) = resolve_bags([folder])
    assert [f.name for f in bag.files] == [f"rec_{k}{'.mcap' if storage == 'mcap' else '.db3'}" for k in range(FILES)]
    report = convert_bags([folder], spec, tmp_path / "split.hdf5")
    assert report.episodes == 4 and report.timeouts == 2
    expected, got = _read(tmp_path / "whole.hdf5"), _read(tmp_path / "split.hdf5")
    for k in KEYS:
        np.testing.assert_array_equal(got[k], expected[k], err_msg=k)
    assert len(inspect_bags([folder]).bags) == 1


def test_a_split_whose_last_file_is_truncated_salvages_every_file(tmp_path):
    spec = bb.write_spec(tmp_path)
    folder = _split(tmp_path, "mcap")
    last = folder / f"rec_{FILES - 1}.mcap"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 4])
    with pytest.raises(BagConversionError, match="--salvage"):
        convert_bags([folder], spec, tmp_path / "plain.hdf5")
    report = convert_bags([folder], spec, tmp_path / "salvaged.hdf5", salvage=True)
    whole = bb.write_rosbags(tmp_path / "whole", _records())
    convert_bags([whole], spec, tmp_path / "whole.hdf5")
    got, expected = _read(tmp_path / "salvaged.hdf5"), _read(tmp_path / "whole.hdf5")
    # Every file before the truncated one (and its readable part): the first rows exactly as the whole bag's.
    assert len(expected["actions"]) * 0.8 < len(got["actions"]) <= len(expected["actions"])
    n = len(got["actions"]) - 1  # the last kept row may end at the cut (its next state from later data)
    for k in ("observations", "actions", "episode_ids"):
        np.testing.assert_array_equal(got[k][:n], expected[k][:n], err_msg=k)
    (bag,) = report.bags
    assert bag.salvage["bytes_read"] < bag.salvage["bytes_total"]


def test_a_file_compressed_mcap_bag_is_inspected_as_it_converts(tmp_path):
    """`ros2 bag record --compression-mode file --compression-format zstd` writes x.mcap.zstd: fdq-inspect
    refused it as "not an MCAP file" (zstd's first bytes), while fdq-convert read it."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    spec = bb.write_spec(tmp_path)
    bag = tmp_path / "zstd"
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.FILE, CompressionFormat.ZSTD)
    with writer:
        conns = {t: writer.add_connection(t, m, typestore=bb.TS) for t, m in bb.TYPES.items()}
        for rec in _records():
            writer.write(conns[rec.topic], rec.log, bb.TS.serialize_cdr(rec.msg, bb.TYPES[rec.topic]))
    assert [p.name for p in bag.glob("*.zstd")]
    summary = inspect_bags([bag])
    assert summary.bags[0].messages == len(_records())
    whole = bb.write_rosbags(tmp_path / "whole", _records())
    convert_bags([whole], spec, tmp_path / "whole.hdf5")
    convert_bags([bag], spec, tmp_path / "zstd.hdf5")
    for k, v in _read(tmp_path / "whole.hdf5").items():
        np.testing.assert_array_equal(_read(tmp_path / "zstd.hdf5")[k], v, err_msg=k)
