"""Datasets: validation, HDF5 and robomimic round trips, the block writer, files of the former
writers, fractions, atomic writes."""

import json

import h5py
import numpy as np
import pytest

from fdq_core.data import DatasetError, Normalizer, TransitionDataset, read_hdf5, write_hdf5
from fdq_core.data.hdf5 import ARRAY_KEYS, DatasetWriteError, DatasetWriter
from helpers import linear_system_dataset


def test_hdf5_round_trip_keeps_arrays_and_attributes(tmp_path):
    ds = linear_system_dataset(300)
    ds.feature_names = [f"f{i}" for i in range(ds.obs_dim)]
    path = write_hdf5(tmp_path / "d.hdf5", ds, {"control_rate_hz": 20.0, "source_bags": [{"path": "a", "sha256": "x"}]})
    back = read_hdf5(path)
    for key in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key))
    assert back.feature_names == ds.feature_names
    assert back.attrs["control_rate_hz"] == 20.0
    assert back.attrs["source_bags"] == [{"path": "a", "sha256": "x"}]
    assert back.attrs["fdq_format_version"] == 2
    with h5py.File(path) as f:  # D4RL keys at the root, readable by any D4RL loader
        assert set(f.keys()) == {"observations", "actions", "rewards", "next_observations", "terminals", "timeouts"}


def test_robomimic_layout_is_read(tmp_path):
    path = tmp_path / "robomimic.hdf5"
    rng = np.random.default_rng(0)
    lengths = [4, 3]
    with h5py.File(path, "w") as f:
        for i, n in enumerate(lengths):
            demo = f.create_group(f"data/demo_{i}")
            for group in ("obs", "next_obs"):
                demo[f"{group}/robot0_eef_pos"] = rng.normal(size=(n, 3))
                demo[f"{group}/robot0_eef_quat"] = rng.normal(size=(n, 4))
                demo[f"{group}/robot0_gripper_qpos"] = rng.normal(size=(n, 2))
                demo[f"{group}/object"] = rng.normal(size=(n, 10))
            demo["actions"] = rng.uniform(-1, 1, (n, 7))
            demo["rewards"] = np.r_[np.zeros(n - 1), 1.0]
            demo["dones"] = np.r_[np.zeros(n - 1), 1 if i == 0 else 0].astype(np.int64)
        f.create_group("mask")
    ds = read_hdf5(path)
    assert len(ds) == 7 and ds.obs_dim == 19 and ds.act_dim == 7
    with h5py.File(path) as f:
        np.testing.assert_allclose(ds.observations[4, :3], f["data/demo_1/obs/robot0_eef_pos"][0], rtol=1e-6)
        np.testing.assert_allclose(ds.next_observations[3, 9:], f["data/demo_0/next_obs/object"][3], rtol=1e-6)
    assert ds.terminals.tolist() == [False, False, False, True, False, False, False]
    assert ds.timeouts.tolist() == [False, False, False, False, False, False, True]
    assert ds.feature_names[:3] == ["robot0_eef_pos[0]", "robot0_eef_pos[1]", "robot0_eef_pos[2]"]


def test_nan_is_refused_naming_the_key():
    ds = linear_system_dataset(100)
    obs = ds.observations.copy()
    obs[17, 2] = np.nan
    with pytest.raises(DatasetError, match=r"'observations' has 1 NaN/inf.*row 17"):
        TransitionDataset(obs, ds.actions, ds.rewards, ds.next_observations, ds.terminals, ds.timeouts)
    with pytest.raises(DatasetError, match="'rewards'"):
        TransitionDataset(ds.observations, ds.actions, np.full(100, np.inf), ds.next_observations, ds.terminals, ds.timeouts)


def test_mismatched_lengths_and_missing_keys_are_refused(tmp_path):
    ds = linear_system_dataset(100)
    with pytest.raises(DatasetError, match="'actions' has 99 rows"):
        TransitionDataset(ds.observations, ds.actions[:99], ds.rewards, ds.next_observations, ds.terminals, ds.timeouts)
    path = tmp_path / "partial.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"] = ds.observations
        f["actions"] = ds.actions
    with pytest.raises(DatasetError, match=r"lacks the D4RL key\(s\) \['rewards', 'next_observations'"):
        read_hdf5(path)


def test_not_an_hdf5_file_is_a_clear_error(tmp_path):
    path = tmp_path / "broken.hdf5"
    path.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        read_hdf5(path)
    with pytest.raises(DatasetError, match="not found"):
        read_hdf5(tmp_path / "absent.hdf5")


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    ds = linear_system_dataset(50)
    target = tmp_path / "out.hdf5"

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(h5py.File, "create_dataset", boom)
    with pytest.raises(RuntimeError):
        write_hdf5(target, ds)
    assert list(tmp_path.iterdir()) == []


def test_block_writer_matches_write_hdf5_whatever_the_pieces(tmp_path):
    ds = linear_system_dataset(1000)
    whole = write_hdf5(tmp_path / "whole.hdf5", ds, {"task_name": "lift"})
    pieces = tmp_path / "pieces.hdf5"
    extra = np.arange(1000, dtype=np.int64) // 50
    with DatasetWriter(pieces, ds.obs_dim, ds.act_dim, extra={"episode_ids": np.int64}, block=64) as writer:
        for start, stop in [(0, 1), (1, 64), (64, 300), (300, 300), (300, 1000)]:
            writer.append({**{k: getattr(ds, k)[start:stop] for k in ARRAY_KEYS}, "episode_ids": extra[start:stop]})
        assert writer.count == 1000
        writer.commit({**ds.attrs, "task_name": "lift", "feature_names": ds.feature_names})
    a, b = read_hdf5(whole), read_hdf5(pieces)
    for key in ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    assert a.attrs == b.attrs and a.attrs["num_transitions"] == 1000
    with h5py.File(pieces) as f:
        np.testing.assert_array_equal(f["episode_ids"][()], extra)
        assert f["observations"].chunks == (64, ds.obs_dim)
        assert (f["observations"].compression, f["observations"].shuffle) == ("gzip", True)


def test_block_writer_refuses_wrong_columns(tmp_path):
    ds = linear_system_dataset(10)
    with DatasetWriter(tmp_path / "d.hdf5", ds.obs_dim, ds.act_dim) as writer:
        columns = {k: getattr(ds, k) for k in ARRAY_KEYS}
        with pytest.raises(ValueError, match="columns"):
            writer.append({k: v for k, v in columns.items() if k != "timeouts"})
        with pytest.raises(ValueError, match="'actions' has rows of shape"):
            writer.append({**columns, "actions": ds.actions[:, :1]})
        with pytest.raises(ValueError, match="different row counts"):
            writer.append({**columns, "rewards": ds.rewards[:5]})
    assert list(tmp_path.iterdir()) == []


def test_block_writer_publishes_only_on_commit(tmp_path):
    ds = linear_system_dataset(10)
    target = tmp_path / "d.hdf5"
    target.write_bytes(b"previous")
    columns = {k: getattr(ds, k) for k in ARRAY_KEYS}
    with pytest.raises(KeyError), DatasetWriter(target, ds.obs_dim, ds.act_dim) as writer:
        writer.append(columns)
        raise KeyError("interrupted")
    with DatasetWriter(target, ds.obs_dim, ds.act_dim) as writer:
        writer.append(columns)  # left without commit: discarded
    writer = DatasetWriter(target, ds.obs_dim, ds.act_dim)
    writer.append(columns)
    with pytest.raises(DatasetWriteError, match="nothing was written"):
        writer.commit({"bad": object()})  # HDF5 cannot store it
    assert target.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.hdf5"]


def test_attributes_round_trip_including_json_looking_strings(tmp_path):
    attrs = {"none": None, "number_text": "42", "null_text": "null", "quoted": '"x"', "yaml": "a: 1\nb: [2]\n",
             "rate": 20.0, "flag": True, "count": 3, "tuple": (1, 2), "extra": {"k": [1]}}
    back = read_hdf5(write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(10), attrs)).attrs
    assert {k: back[k] for k in attrs} == {**attrs, "tuple": [1, 2]}


@pytest.mark.parametrize("former", ["write_hdf5", "converter"])
def test_files_of_the_former_writers_read_as_before(tmp_path, former):
    """Before one writer: write_hdf5 (gzip 4, h5py's chunks, None as "null") and the converter's
    StreamingDatasetWriter (uncompressed, 4096-row chunks, + episode_ids, stamps_ns, num_transitions);
    both stored strings raw, numbers natively, lists/dicts and feature_names etc. as JSON text."""
    ds = linear_system_dataset(100)
    path = tmp_path / "old.hdf5"
    with h5py.File(path, "w") as f:
        for key in ARRAY_KEYS:
            if former == "write_hdf5":
                f.create_dataset(key, data=getattr(ds, key), compression="gzip", compression_opts=4)
            else:
                data = getattr(ds, key)
                f.create_dataset(key, data=data, maxshape=(None, *data.shape[1:]), chunks=(4096, *data.shape[1:]))
        attrs = {"task_name": "lift", "control_rate_hz": 20.0, "answer": "42", "flag": np.bool_(True),
                 "feature_names": json.dumps([f"f{i}" for i in range(5)]), "source_bags": json.dumps([{"path": "a"}]),
                 "fdq_format_version": 1, "obs_dim": 5, "act_dim": 2}
        if former == "write_hdf5":
            attrs["note"] = "null"
        else:
            f["episode_ids"] = np.zeros(100, np.int64)
            attrs["num_transitions"] = 100
        f.attrs.update(attrs)
    back = read_hdf5(path)
    for key in ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(back, key), getattr(ds, key))
    assert back.feature_names == [f"f{i}" for i in range(5)]
    expected = {"task_name": "lift", "control_rate_hz": 20.0, "answer": 42, "flag": True,
                "source_bags": [{"path": "a"}], "fdq_format_version": 1, "obs_dim": 5, "act_dim": 2}
    expected |= {"note": None} if former == "write_hdf5" else {"num_transitions": 100}
    assert back.attrs == expected


@pytest.mark.parametrize("fraction", [0.01, 0.03, 0.1, 0.3, 1.0])
def test_fractions_are_uniform_and_seeded(fraction):
    ds = linear_system_dataset(1000)
    a = ds.fraction(fraction, seed=3)
    b = ds.fraction(fraction, seed=3)
    assert len(a) == round(fraction * 1000)
    np.testing.assert_array_equal(a.observations, b.observations)
    if fraction < 1:
        assert not np.array_equal(a.observations, ds.fraction(fraction, seed=4).observations)


def test_episode_returns_split_at_terminals_and_timeouts():
    n = 6
    ds = TransitionDataset(
        np.zeros((n, 1)), np.zeros((n, 1)), np.arange(n, dtype=float), np.zeros((n, 1)),
        terminals=[0, 1, 0, 0, 0, 0], timeouts=[0, 0, 0, 1, 0, 0],
    )
    np.testing.assert_allclose(ds.episode_returns(), [0 + 1, 2 + 3, 4 + 5])


def test_normalizer_round_trip():
    obs = np.random.default_rng(0).normal(5, 3, (500, 4))
    norm = Normalizer.fit(obs)
    np.testing.assert_allclose(norm(obs).mean(0), 0, atol=1e-5)
    back = Normalizer.from_state_dict(norm.state_dict())
    np.testing.assert_array_equal(back.mean, norm.mean)


# -- content hash ---------------------------------------------------------------------------------


def test_content_hash_is_written_streaming_and_verified(tmp_path):
    from fdq_core.data.hdf5 import HASH_ATTR

    ds = linear_system_dataset(1000)
    whole = write_hdf5(tmp_path / "whole.hdf5", ds)
    pieces = tmp_path / "pieces.hdf5"
    with DatasetWriter(pieces, ds.obs_dim, ds.act_dim, block=64) as writer:
        for start, stop in [(0, 1), (1, 300), (300, 1000)]:
            writer.append({k: getattr(ds, k)[start:stop] for k in ARRAY_KEYS})
        writer.commit({**ds.attrs, "feature_names": ds.feature_names})
    with h5py.File(whole) as a, h5py.File(pieces) as b:
        hashes = json.loads(a.attrs[HASH_ATTR])
        assert set(hashes) == {*ARRAY_KEYS, "@attrs"}
        assert hashes == json.loads(b.attrs[HASH_ATTR])  # by content, not by how it was appended
    assert HASH_ATTR not in read_hdf5(whole).attrs


def test_a_vector_extra_column_is_stored_hashed_and_read_back_checked(tmp_path):
    from fdq_core.data.hdf5 import DatasetIntegrityError, read_column

    ds = linear_system_dataset(300)
    states = np.random.default_rng(0).normal(size=(300, 5))  # float64, five values per transition
    path = write_hdf5(tmp_path / "d.hdf5", ds, extra={"next_physics": states})
    assert read_column(path, "next_physics").dtype == np.float64
    np.testing.assert_array_equal(read_column(path, "next_physics"), states)
    assert read_column(path, "episode_ids") is None and len(read_hdf5(path)) == 300
    with h5py.File(path, "r+") as f:
        f["next_physics"][7, 2] += 1.0
    with pytest.raises(DatasetIntegrityError, match="column 'next_physics' does not match"):
        read_column(path, "next_physics")


def test_a_version_2_file_without_its_hash_is_refused(tmp_path):
    """Deleting the hash attribute is no way back to the rule of files written before it."""
    from fdq_core.data.hdf5 import DatasetIntegrityError

    path = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(200), {"task_name": "lift"})
    with h5py.File(path, "r+") as f:
        del f.attrs["content_sha256"]
        f["actions"][17, 0] += 1e-3
    with pytest.raises(DatasetIntegrityError, match=r"d\.hdf5 has no 'content_sha256' attribute, which its format "
                       "version 2 requires"):
        read_hdf5(path)


@pytest.mark.parametrize("edit", ["value", "attribute", "hash"])
def test_a_changed_file_is_refused_naming_it(tmp_path, edit):
    from fdq_core.data.hdf5 import DatasetIntegrityError

    path = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(200), {"task_name": "lift"})
    with h5py.File(path, "r+") as f:
        if edit == "value":
            f["actions"][17, 0] += 1e-3
        elif edit == "attribute":
            f.attrs["task_name"] = "can"
        else:
            f.attrs["content_sha256"] = "{not json"
    what = {"value": "column 'actions'", "attribute": "its attributes", "hash": "content_sha256"}[edit]
    with pytest.raises(DatasetIntegrityError, match=rf"{path}.*{what}"):
        read_hdf5(path)


def test_damaged_bytes_are_refused_never_read_as_other_data(tmp_path):
    """200 random bytes at many offsets (the HDF5 superblock and object headers first, then the
    compressed chunks): the file reads back exactly, or a DatasetError names it."""
    ds = linear_system_dataset(3000)
    clean = write_hdf5(tmp_path / "clean.hdf5", ds, {"task_name": "lift"})
    raw = clean.read_bytes()
    reference = read_hdf5(clean)
    rng = np.random.default_rng(5)
    offsets = [0, 96, 512, 1024, 2048, 4096, *rng.integers(0, len(raw) - 200, 14)]
    refused = 0
    for offset in offsets:
        damaged = bytearray(raw)
        damaged[offset : offset + 200] = np.random.default_rng(offset).integers(0, 256, 200, dtype=np.uint8).tobytes()
        path = tmp_path / f"damaged_{offset}.hdf5"
        path.write_bytes(bytes(damaged))
        try:
            back = read_hdf5(path)
        except DatasetError as err:
            assert str(path) in str(err) and "\n" not in str(err)
            refused += 1
            continue
        for key in ARRAY_KEYS:
            np.testing.assert_array_equal(getattr(back, key), getattr(reference, key), err_msg=f"offset {offset}")
        assert back.attrs == reference.attrs, offset
    assert refused >= len(offsets) // 2


def test_fdq_train_refuses_a_damaged_dataset_in_one_line(tmp_path, capsys):
    from fdq_core.cli import train_main

    path = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(200))
    with h5py.File(path, "r+") as f:
        f["rewards"][3] = 42.0
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), "--steps", "10"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fdq-train: error: ") and str(path) in err and "\n" not in err
    assert not (tmp_path / "run").exists()


def test_a_d4rl_file_reads_as_d4rl_qlearning_dataset_does(tmp_path):
    """D4RL's own layout (no next_observations, as its Adroit and MuJoCo files ship): s' is the next
    row's s, a timed-out step and the file's last step are dropped, and the step before each dropped
    one ends its episode (a timeout), so episode returns stay per episode."""
    obs = np.arange(8, dtype=np.float32).reshape(8, 1)
    terminals = np.array([0, 0, 1, 0, 0, 0, 0, 0], bool)  # episode 1 ends in a terminal at row 2
    timeouts = np.array([0, 0, 0, 0, 0, 1, 0, 0], bool)  # episode 2 times out at row 5; episode 3 is open
    with h5py.File(tmp_path / "door-human.hdf5", "w") as f:
        f["observations"], f["actions"] = obs, np.zeros((8, 2), np.float32)
        f["rewards"], f["terminals"], f["timeouts"] = np.arange(8.0), terminals, timeouts
        f["infos/qpos"] = np.zeros((8, 3))
    ds = read_hdf5(tmp_path / "door-human.hdf5")
    assert ds.observations[:, 0].tolist() == [0, 1, 2, 3, 4, 6]  # rows 5 (timeout) and 7 (last) dropped
    assert ds.next_observations[:, 0].tolist() == [1, 2, 3, 4, 5, 7]
    assert ds.terminals.tolist() == [False, False, True, False, False, False]
    assert ds.timeouts.tolist() == [False, False, False, False, True, True]
    assert ds.episode_returns().tolist() == [3.0, 7.0, 6.0] and ds.attrs["source_format"] == "d4rl"


def _write_d4rl(path, n=8, drop=(), **columns):
    """A D4RL-style file of `n` rows (obs row i = [i, 10 i]), keys in `drop` left out, `columns` replacing keys."""
    cols = {"observations": np.stack([np.arange(n), 10 * np.arange(n)], 1).astype(np.float32),
            "actions": np.zeros((n, 2), np.float32), "rewards": np.arange(n, dtype=np.float32),
            "next_observations": np.stack([np.arange(1, n + 1), 10 * np.arange(1, n + 1)], 1).astype(np.float32),
            "terminals": np.eye(n, dtype=bool)[3], "timeouts": np.eye(n, dtype=bool)[5]} | columns
    with h5py.File(path, "w") as f:
        for key, value in cols.items():
            if key not in drop:
                f[key] = value
    return path


@pytest.mark.parametrize("key, rows", [("actions", 7), ("actions", 11), ("actions", 5), ("rewards", 5),
                                       ("terminals", 6), ("timeouts", 9)])
def test_a_d4rl_file_without_next_observations_refuses_a_length_mismatch(tmp_path, capsys, key, rows):
    """s' is derived from the rows, so a key one row short or long would shift or break it: refused
    before, in the full-key file's words, and by fdq-train in one line with nothing in --out."""
    width = {"actions": (rows, 2)}.get(key, (rows,))
    path = _write_d4rl(tmp_path / "d.hdf5", drop=("next_observations",), **{key: np.zeros(width, np.float32)})
    with pytest.raises(DatasetError, match=rf"d\.hdf5: '{key}' has {rows} rows but 'observations' has 8"):
        read_hdf5(path)
    from fdq_core.cli import train_main

    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), "--steps", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fdq-train: error: ") and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_an_old_d4rl_file_without_timeouts_reads_with_every_timeout_false(tmp_path):
    """D4RL's v0 files have no `timeouts`: read as d4rl.qlearning_dataset does (all False, episodes end
    only at terminals), and the read's note line says so; a file whose fdq hash names timeouts stays refused."""
    from fdq_core.data.formats import read_dataset

    path = _write_d4rl(tmp_path / "old.hdf5", drop=("timeouts",))
    ds, note = read_dataset(path)
    assert len(ds) == 8 and not ds.timeouts.any() and ds.terminals.tolist() == np.eye(8, dtype=bool)[3].tolist()
    np.testing.assert_array_equal(ds.next_observations[:, 0], np.arange(1, 9))
    assert "no 'timeouts'" in note and "end only at its 1 terminals" in note and str(path) in note
    written = write_hdf5(tmp_path / "fdq.hdf5", linear_system_dataset(20))
    with h5py.File(written, "r+") as f:
        del f["timeouts"]
    with pytest.raises(DatasetError, match="column 'timeouts' \\(missing\\)"):
        read_hdf5(written)
    with pytest.raises(DatasetError, match="lacks the D4RL key"):  # no s' and no episode ends: not guessed
        read_hdf5(_write_d4rl(tmp_path / "neither.hdf5", drop=("timeouts", "next_observations")))


@pytest.mark.parametrize("drop", [(), ("next_observations",)], ids=["full", "no-next"])
def test_a_non_utf8_bytes_attribute_is_refused_naming_file_and_attribute(tmp_path, drop):
    path = _write_d4rl(tmp_path / "latin.hdf5", drop=drop)
    with h5py.File(path, "r+") as f:
        f.attrs["env"] = np.bytes_(b"caf\xe9")
        f.attrs["fine"] = np.bytes_(b"hopper")
    with pytest.raises(DatasetError, match=r"latin\.hdf5: attribute 'env' holds bytes that are not UTF-8") as err:
        read_hdf5(path)
    assert "damaged" not in str(err.value)


def test_a_nan_in_a_derived_d4rl_file_is_named_by_the_files_row(tmp_path):
    """Row 6 of the file is row 5 of the derived transitions (timed-out row 5 is dropped): name the file's."""
    obs = np.stack([np.arange(8), 10 * np.arange(8)], 1).astype(np.float32)
    obs[6, 1] = np.nan
    path = _write_d4rl(tmp_path / "nan.hdf5", drop=("next_observations",), observations=obs)
    with pytest.raises(DatasetError, match=r"nan\.hdf5: 'observations' has NaN/inf .* at row 6 of the file"):
        read_hdf5(path)
    actions = np.zeros((8, 2), np.float32)
    actions[5] = np.inf  # the timed-out row's action is dropped by the rule: read as before
    assert len(read_hdf5(_write_d4rl(tmp_path / "ok.hdf5", drop=("next_observations",), actions=actions))) == 6


@pytest.mark.parametrize("drop", [(), ("next_observations",)], ids=["full", "no-next"])
def test_flat_actions_of_a_1d_action_space_read_as_one_column(tmp_path, drop):
    path = _write_d4rl(tmp_path / "flat.hdf5", drop=drop, actions=np.linspace(-1, 1, 8, dtype=np.float32))
    ds = read_hdf5(path)
    assert ds.act_dim == 1 and ds.actions.shape == (len(ds), 1)
    assert ds.actions[0, 0] == -1.0
