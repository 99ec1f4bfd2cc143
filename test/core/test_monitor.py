"""The deployment monitor: the refit next-state head, its calibration, and monitor.pt2 (round trip,
plain-torch load, damage refused)."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch

from fdq_core.export import METADATA_FILE, PolicyFileError
from fdq_core.metrics import read_metrics
from fdq_core.monitor import FORMAT, QUANTILES, SCORE, LoadedMonitor
from fdq_core.training import TrainConfig, Trainer, write_run_monitor
from helpers import linear_system_dataset


def config(**kw) -> TrainConfig:
    """Pretrain 300 steps, then 300 RL steps at a high critic learning rate: the trunk moves far
    enough that the pretrained head no longer fits it (held-out MSE ~0.5 stale vs ~0.006 refit)."""
    algo = {"hidden_sizes": [64, 64], "critic_lr": 3e-3, "pretrain_lr": 1e-3, **kw.pop("algo_params", {})}
    base = dict(total_steps=600, pretrain_rate=0.5, batch_size=64, log_interval=100, checkpoint_interval=10_000,
                progress=False, algo_params=algo)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def dataset():
    return linear_system_dataset(2000)


@pytest.fixture(scope="module")
def run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    trainer = Trainer(config(), dataset, out)
    trainer.run()
    return trainer


def heldout_raw(trainer: Trainer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The held-out transitions in raw units, as a deployed robot would see them."""
    batch = trainer.heldout_batch
    assert batch is not None
    mean, std = trainer.normalizer.mean, trainer.normalizer.std
    return (batch.observations.numpy() * std + mean, batch.actions.numpy(), batch.next_observations.numpy() * std + mean)


def test_the_refit_head_predicts_better_than_the_stale_one_after_rl(run):
    summary = json.loads((run.out_dir / "summary.json").read_text())["monitor"]
    assert summary["network_head"] == "pretrained (stale after RL)"
    assert summary["refit_head_heldout_mse"] < 0.2 * summary["network_head_heldout_mse"]
    # the stale head is the network's own: its error is what the algorithm measures on the held-out batch
    assert summary["network_head_heldout_mse"] == pytest.approx(
        run.algo.critic.predict_next(run.heldout_batch.observations, run.heldout_batch.actions)[0]
        .sub(run.heldout_batch.next_observations).pow(2).mean().item(), rel=1e-4)
    metrics = read_metrics(run.out_dir / "metrics.csv")
    assert metrics["monitor/refit_head_heldout_mse"][1][-1] == pytest.approx(summary["refit_head_heldout_mse"])
    assert metrics["monitor/network_head_heldout_mse"][0][-1] == 600
    quantiles = [summary["calibration"]["quantiles"][str(q)] for q in QUANTILES]
    assert quantiles == sorted(quantiles) and quantiles[0] > 0


def test_with_the_joint_loss_both_heads_are_reported(dataset, tmp_path):
    trainer = Trainer(config(total_steps=300, pretrain_rate=0.0, algo_params={"joint_loss_weight": 1.0}), dataset, tmp_path)
    trainer.run()
    report = json.loads((tmp_path / "summary.json").read_text())["monitor"]
    assert report["network_head"] == "joint-trained"
    # least squares on the training features is at least as good as the head SGD trained on them
    assert report["refit_head_heldout_mse"] <= 1.05 * report["network_head_heldout_mse"]
    assert report["network_head_heldout_mse"] < 1.0  # the joint-trained head did learn the dynamics


def test_monitor_round_trip_predicts_as_in_memory_and_scores_like_the_calibration(run):
    obs, act, nxt = heldout_raw(run)
    monitor = LoadedMonitor(run.out_dir / "monitor.pt2")
    from fdq_core.monitor import fit_monitor

    module, _ = fit_monitor(run.algo.critic, run.normalizer, run.sampler.take(run.pretrain_pool), run.heldout_batch,
                            delta=False)
    with torch.no_grad():
        expected = module(torch.as_tensor(obs), torch.as_tensor(act)).numpy()
    for i in range(5):
        got = monitor.predict(obs[i], act[i])
        assert got.dtype == np.float32 and got.shape == obs[i].shape
        np.testing.assert_allclose(got, expected[i], rtol=1e-5, atol=1e-5)
    calibration = monitor.calibration
    assert calibration["score"] == SCORE and set(calibration["quantiles"]) == {str(q) for q in QUANTILES}
    scores = np.array([monitor.score(o, a, n) for o, a, n in zip(obs, act, nxt, strict=True)])
    # the raw-unit score reproduces the calibration computed in the normaliser's units
    np.testing.assert_allclose(np.quantile(scores, QUANTILES), [calibration["quantiles"][str(q)] for q in QUANTILES],
                               rtol=1e-3)
    assert scores.mean() == pytest.approx(calibration["heldout_mse"], rel=1e-3)
    typical = int(np.argsort(scores)[len(scores) // 2])  # a held-out transition sits inside the calibrated range
    assert calibration["quantiles"]["0.5"] * 0.9 <= monitor.score(obs[typical], act[typical], nxt[typical]) \
        <= calibration["quantiles"]["0.999"]
    # a transition off the data's dynamics (one state feature 5 std away) scores far above the calibration
    shifted = nxt[0] + 5.0 * run.normalizer.std * (np.arange(len(nxt[0])) == 0)
    assert monitor.score(obs[0], act[0], shifted) > 10 * calibration["quantiles"]["0.999"]


def test_monitor_loads_with_plain_torch(run):
    extra = {METADATA_FILE: ""}
    program = torch.export.load(str(run.out_dir / "monitor.pt2"), extra_files=extra)
    meta = json.loads(extra[METADATA_FILE])
    assert meta["format"] == FORMAT and meta["calibration"]["score"] == SCORE
    obs, act, _ = heldout_raw(run)
    out = program.module()(torch.as_tensor(obs[:3]), torch.as_tensor(act[:3]))
    assert out.shape == (3, obs.shape[1])


@pytest.mark.parametrize("damage", ["flipped", "truncated", "empty"])
def test_a_damaged_monitor_is_refused(run, tmp_path, damage):
    data = (run.out_dir / "monitor.pt2").read_bytes()
    with zipfile.ZipFile(run.out_dir / "monitor.pt2") as archive:  # bytes inside the largest weight record
        info = max(archive.infolist(), key=lambda i: i.file_size)
    off = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.file_size // 2
    damaged = {"flipped": data[:off] + bytes(b ^ 0xFF for b in data[off:off + 8]) + data[off + 8:],
               "truncated": data[: len(data) // 2], "empty": b""}[damage]
    path = tmp_path / "monitor.pt2"
    path.write_bytes(damaged)
    with pytest.raises(PolicyFileError, match=r"^monitor file .*monitor\.pt2") as err:
        LoadedMonitor(path)
    assert "\n" not in str(err.value)


def test_a_policy_file_is_not_taken_for_a_monitor(run):
    with pytest.raises(PolicyFileError, match="not an fdq monitor"):
        LoadedMonitor(run.out_dir / "policy.pt2")


def test_a_monitor_file_is_not_taken_for_a_policy(run):
    """Before: served as the policy, a torch pytree dump of 8 lines (a deployment probe)."""
    from fdq_core.inference import LoadedPolicy

    with pytest.raises(PolicyFileError, match=r"is an fdq dynamics monitor .* serve the run's policy.pt2") as err:
        LoadedPolicy(run.out_dir / "monitor.pt2")
    assert "\n" not in str(err.value)


def test_a_finished_run_without_a_monitor_gets_the_same_one_afterwards(run, dataset, tmp_path):
    trainer = Trainer(config(monitor=False), dataset, tmp_path)
    trainer.run()
    assert not (tmp_path / "monitor.pt2").exists()
    assert json.loads((tmp_path / "summary.json").read_text())["monitor"] is None
    report = write_run_monitor(tmp_path, dataset)
    assert report["calibration"] == run.monitor_report["calibration"]
    obs, act, _ = heldout_raw(run)
    np.testing.assert_array_equal(LoadedMonitor(tmp_path / "monitor.pt2").predict(obs[0], act[0]),
                                  LoadedMonitor(run.out_dir / "monitor.pt2").predict(obs[0], act[0]))
