"""robomimic files onto a task spec: `fdq-train` reads robomimic's keys onto the Lift spec's features
(given, or found from the file's env), the exported policy passes the deployment check without a
task, a file that does not fit is refused in one line, and the run's config names its data."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml

from fdq_core.cli import train_main
from fdq_core.data.hdf5 import file_sha256
from fdq_core.export import load_policy
from fdq_ros.spec.contract import PolicyMismatchError, check_policy_matches_spec, spec_from_metadata
from fdq_ros.spec.task_spec import load_task_spec, parse_task_spec

# robomimic Lift low-dim keys and widths (object = cube_pos, cube_quat, gripper_to_cube_pos).
LIFT_KEYS = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 10}
TOY = ["--steps", "4", "--batch-size", "8", "--log-interval", "2", "--no-progress", "--pretrain-rate", "0.5"]


def write_robomimic(path, keys=LIFT_KEYS, env_name: str | None = "Lift", lengths=(6, 5), seed=0) -> None:
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if env_name:
            data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {}})
        for i, n in enumerate(lengths):
            demo = data.create_group(f"demo_{i}")
            for group in ("obs", "next_obs"):
                for key, width in keys.items():
                    demo[f"{group}/{key}"] = rng.normal(size=(n, width))
            demo["actions"] = rng.uniform(-1, 1, (n, 7))
            demo["rewards"] = np.r_[np.zeros(n - 1), 1.0]
            demo["dones"] = np.r_[np.zeros(n - 1), 1].astype(np.int64)


def _policy_meta(run):
    return load_policy(run / "policy.pt2")[1]


@pytest.mark.parametrize("spec_args", [["--spec", "lift"], []], ids=["given", "from-env-args"])
def test_policy_from_robomimic_file_deploys_on_lift_without_task(tmp_path, capsys, spec_args):
    path = tmp_path / "lift_mg.hdf5"
    write_robomimic(path)
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), *TOY, *spec_args]) == 0
    assert "onto task spec lift" in capsys.readouterr().err
    meta = _policy_meta(tmp_path / "run")
    lift = load_task_spec("lift")
    assert meta["feature_names"] == lift.feature_names and meta["task"] == "lift"
    embedded = spec_from_metadata(meta, "policy.pt2")
    assert embedded is not None and embedded.fingerprint() == lift.fingerprint()
    check_policy_matches_spec(meta, embedded, "policy.pt2")  # what the policy node does without `task`
    check_policy_matches_spec(meta, lift, "policy.pt2")  # and with task=lift
    # The embedded spec stands for its fingerprint: the same names on other topics are refused.
    moved = lift.to_dict()
    moved["observation"][3]["topic"] = "/elsewhere/object_pose"
    moved["observation"][4]["topic"] = "/elsewhere/object_pose"
    with pytest.raises(PolicyMismatchError, match="fingerprint differs"):
        check_policy_matches_spec(meta, parse_task_spec(moved, "moved.yaml"), "policy.pt2")


def test_object_block_lands_on_the_spec_features(tmp_path):
    from fdq_core.data.robomimic_spec import read_with_spec

    path = tmp_path / "lift.hdf5"
    write_robomimic(path)
    ds, _ = read_with_spec(path, "lift")
    names = load_task_spec("lift").feature_names
    with h5py.File(path) as f:
        obj = f["data/demo_0/obs/object"][0]
        gripper = f["data/demo_0/next_obs/robot0_gripper_qpos"][2]
    np.testing.assert_allclose(ds.observations[0, names.index("cube_quat[0]")], obj[3], rtol=1e-6)
    np.testing.assert_allclose(ds.observations[0, names.index("gripper_to_cube_pos[2]")], obj[9], rtol=1e-6)
    np.testing.assert_allclose(ds.next_observations[2, names.index("robot0_gripper_qpos[0]")], gripper[0], rtol=1e-6)


def test_can_object_block_is_reordered_into_the_spec(tmp_path):
    """robomimic's Can object block is pos, quat, to_eef_pos, to_eef_quat; the spec puts the pair first."""
    from fdq_core.data.robomimic_spec import read_with_spec

    path = tmp_path / "can.hdf5"
    write_robomimic(path, {**LIFT_KEYS, "object": 14}, env_name="PickPlaceCan")
    ds, note = read_with_spec(path, None)
    names = load_task_spec("can").feature_names
    assert "task spec can" in note and ds.feature_names == names
    with h5py.File(path) as f:
        obj = f["data/demo_0/obs/object"][1]
    np.testing.assert_allclose(ds.observations[1, names.index("Can_pos[0]")], obj[0], rtol=1e-6)
    np.testing.assert_allclose(ds.observations[1, names.index("Can_to_robot0_eef_pos[0]")], obj[7], rtol=1e-6)
    np.testing.assert_allclose(ds.observations[1, names.index("Can_to_robot0_eef_quat[3]")], obj[13], rtol=1e-6)


def test_width_mismatch_is_one_line_naming_key_and_widths(tmp_path, capsys):
    path = tmp_path / "odd.hdf5"
    write_robomimic(path, {**LIFT_KEYS, "object": 14})
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), *TOY, "--spec", "lift"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "'object' is 14 wide in the file" in err and "cube_pos+cube_quat+gripper_to_cube_pos take 10" in err
    assert not (tmp_path / "run").exists()


def test_missing_key_and_spec_none(tmp_path, capsys):
    path = tmp_path / "nogripper.hdf5"
    write_robomimic(path, {k: w for k, w in LIFT_KEYS.items() if k != "robot0_gripper_qpos"})
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "a"), *TOY]) == 2
    assert "lacks ['robot0_gripper_qpos']" in capsys.readouterr().err
    # --spec none: robomimic's own names, no spec (deploying then needs a task)
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "b"), *TOY, "--spec", "none"]) == 0
    meta = _policy_meta(tmp_path / "b")
    assert "task_spec" not in meta and meta["feature_names"][0] == "robot0_eef_pos[0]"


def test_file_without_env_args_keeps_robomimic_names(tmp_path):
    path = tmp_path / "plain.hdf5"
    write_robomimic(path, env_name=None)
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), *TOY]) == 0
    meta = _policy_meta(tmp_path / "run")
    assert "task_spec" not in meta and meta["feature_names"][-1] == "object[9]"
    with pytest.raises(PolicyMismatchError, match="feature names differ"):
        check_policy_matches_spec(meta, load_task_spec("lift"), "policy.pt2")


def test_config_and_summary_name_the_dataset(tmp_path, capsys):
    path = tmp_path / "lift.hdf5"
    write_robomimic(path)
    run = tmp_path / "run"
    assert train_main(["--dataset", str(path), "--out", str(run), *TOY]) == 0
    config = yaml.safe_load((run / "config.yaml").read_text())
    summary = json.loads((run / "summary.json").read_text())
    expected = {"path": str(path), "content_sha256": file_sha256(path), "transitions": 11}
    assert {k: config["dataset"][k] for k in expected} == expected
    assert summary["dataset"] == expected
    # The same file resumes (a finished run: nothing to do), also from another path; a file of the
    # same size and shape but other content is refused.
    moved = tmp_path / "moved.hdf5"
    path.rename(moved)
    assert train_main(["--dataset", str(moved), "--out", str(run), *TOY]) == 0
    write_robomimic(path, seed=1)
    assert train_main(["--dataset", str(path), "--out", str(run), *TOY]) == 2
    assert "different dataset" in capsys.readouterr().err


def test_fdq_file_hash_is_its_stored_content_hash(tmp_path):
    """A converted file's hash stands for its verified per-column hashes: equal content, equal hash."""
    from fdq_core.data.hdf5 import dataset_content_sha256, write_hdf5
    from helpers import linear_system_dataset

    ds = linear_system_dataset(50)
    a, b = write_hdf5(tmp_path / "a.hdf5", ds), write_hdf5(tmp_path / "b.hdf5", ds)
    assert dataset_content_sha256(a) == dataset_content_sha256(b)
    ds.rewards[3] += 1.0
    assert dataset_content_sha256(write_hdf5(tmp_path / "c.hdf5", ds)) != dataset_content_sha256(a)


@pytest.mark.parametrize(("task", "env_name", "object_width"), [("lift", "Lift", 10), ("can", "PickPlaceCan", 14)])
def test_fdq_writes_robomimic_layout_that_reads_back_onto_the_spec(tmp_path, task, env_name, object_width):
    """write_robomimic is read_with_spec's inverse: the same transitions come back in the spec's order,
    one demo per episode, dones = terminals, masks of successful and failed demos, the env named."""
    from fdq_core.data.robomimic_spec import load_spec_layout, read_with_spec
    from fdq_core.data.robomimic_spec import write_robomimic as write_fdq

    source = tmp_path / "source.hdf5"
    write_robomimic(source, {**LIFT_KEYS, "object": object_width}, env_name=env_name, lengths=(6, 5, 4))
    original, _ = read_with_spec(source, task)
    original.terminals[14], original.timeouts[14] = False, True  # the last demo: a failure (timeout)
    path = write_fdq(tmp_path / "out.hdf5", original, load_spec_layout(task))
    back, note = read_with_spec(path, None)
    assert f"task spec {task}" in note and back.feature_names == original.feature_names
    for key in ("observations", "next_observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(back, key), getattr(original, key), err_msg=key)
    with h5py.File(path) as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
        assert [f["data"][f"demo_{i}"].attrs["num_samples"] for i in range(3)] == [6, 5, 4]
        assert f["data"].attrs["total"] == 15
        assert json.loads(f["data"].attrs["env_args"])["env_name"] == env_name
        assert [m.decode() for m in f["mask/successful"][()]] == ["demo_0", "demo_1"]
        assert [m.decode() for m in f["mask/failed"][()]] == ["demo_2"]
        assert f["data/demo_0/obs/object"].shape == (6, object_width)


def test_write_robomimic_refuses_a_dataset_of_another_width(tmp_path):
    from fdq_core.data import DatasetError
    from fdq_core.data.robomimic_spec import load_spec_layout
    from fdq_core.data.robomimic_spec import write_robomimic as write_fdq
    from helpers import linear_system_dataset

    with pytest.raises(DatasetError, match="5 wide"):
        write_fdq(tmp_path / "out.hdf5", linear_system_dataset(100), load_spec_layout("lift"))
    assert not (tmp_path / "out.hdf5").exists()


@pytest.mark.parametrize("env_name", ["Lift", None], ids=["spec-from-env-args", "no-spec"])
def test_a_file_written_without_next_obs_is_refused_naming_the_demo(tmp_path, capsys, env_name):
    """robomimic's --exclude-next-obs: s' is not derived (each demo's last step has none, and robomimic's
    own offline-RL algorithms need next_obs too): one line naming the demo and what to write."""
    path = tmp_path / "no_next.hdf5"
    write_robomimic(path, env_name=env_name)
    with h5py.File(path, "r+") as f:
        for demo in f["data"].values():
            del demo["next_obs"]
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), *TOY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fdq-train: error: ") and "\n" not in err and "damaged" not in err
    assert "data/demo_0 has no next_obs" in err and "--exclude-next-obs" in err and str(path) in err
    assert not (tmp_path / "run").exists()


def test_a_key_short_in_one_demo_is_named(tmp_path, capsys):
    path = tmp_path / "short.hdf5"
    write_robomimic(path, env_name=None)
    with h5py.File(path, "r+") as f:
        del f["data/demo_1/actions"]
        f["data/demo_1/actions"] = np.zeros((3, 7))
    assert train_main(["--dataset", str(path), "--out", str(tmp_path / "run"), *TOY]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path}: data/demo_1: 'actions' has 3 rows but 'obs/robot0_eef_pos' has 5" in err and "\n" not in err


@pytest.mark.parametrize("masks", [True, False], ids=["mask/successful", "sparse-rewards"])
def test_done_mode_2_failed_demos_end_in_a_timeout_so_the_success_filter_drops_them(tmp_path, masks):
    """robomimic's default done_mode 2 sets done at the end of every demo; a failed demo's end was read
    as a task end, so filtered BC (--filter success) kept all 12 of 12 demos (a training probe)."""
    from fdq_core.data.formats import read_dataset

    path = tmp_path / "mg.hdf5"
    write_robomimic(path, lengths=(6, 5, 7, 4))
    with h5py.File(path, "a") as f:
        for name in ("demo_1", "demo_3"):  # failed: never rewarded, done at their end all the same
            del f[f"data/{name}/rewards"]
            f[f"data/{name}/rewards"] = np.zeros(len(f[f"data/{name}/dones"]))
        if masks:
            f["mask/successful"] = np.array([b"demo_0", b"demo_2"])
    data, _line = read_dataset(path, spec="lift")
    assert data.terminals.sum() == 2 and data.timeouts.sum() == 2
    kept = data.successful_episodes()
    assert len(kept) == 6 + 7
