"""Datasets: validation, HDF5 and robomimic round trips, fractions, atomic writes."""

import h5py
import numpy as np
import pytest

from fdq_core.data import DatasetError, Normalizer, TransitionDataset, read_hdf5, write_hdf5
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
    assert back.attrs["fdq_format_version"] == 1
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
