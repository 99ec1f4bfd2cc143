"""The training device (TrainConfig.device, `--device`): a device this machine lacks is refused in one
line before anything is written; on a GPU (the tests marked `cuda`, skipped without one) a run trains
there without a host sync per update, resumes exactly, and exports a policy that runs on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fdq_core import precision
from fdq_core.algos import ALGORITHMS, make_algo_config
from fdq_core.batch import TensorBatchSampler
from fdq_core.cli import train_main, train_online_main
from fdq_core.data import write_hdf5
from fdq_core.data.dataset import Normalizer
from fdq_core.export import load_policy
from fdq_core.metrics import read_metrics
from fdq_core.training import TrainConfig, Trainer
from helpers import cuda, linear_system_dataset


@pytest.mark.parametrize("device,message", [("gpu", "is not a torch device"), ("xla", "trains on cpu, cuda or mps")])
def test_a_device_that_is_not_one_is_refused(device, message):
    with pytest.raises(precision.DeviceError, match=message):
        precision.check_device(device)


def test_a_gpu_index_beyond_the_machines_is_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert precision.check_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(precision.DeviceError, match=r"has 1 GPU\(s\) \(cuda:0..cuda:0\)"):
        precision.check_device("cuda:1")


def test_cuda_on_a_machine_without_a_gpu_is_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(precision.DeviceError, match="use --device cpu"):
        precision.check_device("cuda")
    assert precision.check_device("cpu") == torch.device("cpu")


@pytest.mark.parametrize("tool", ["fdq-train", "fdq-train-online"])
def test_the_training_tools_refuse_a_missing_device_in_one_line(monkeypatch, tmp_path, capsys, tool):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "run"
    if tool == "fdq-train":
        data = write_hdf5(tmp_path / "toy.hdf5", linear_system_dataset(100))
        code = train_main(["--dataset", str(data), "--out", str(out), "--steps", "2", "--batch-size", "16",
                           "--device", "cuda", "--no-progress"])
    else:
        code = train_online_main(["--env", "pendulum", "--out", str(out), "--steps", "10", "--start-steps", "5", "--device", "cuda",
                                  "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith(f"{tool}: error: device 'cuda':") and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_metrics_stay_tensors_until_the_log_interval_reads_them(tmp_path):
    """What makes a GPU update sync-free: an update hands back 0-d tensors, and the logged value is
    their float64 mean over the interval (the same figure Python floats gave)."""
    dataset = linear_system_dataset(400)
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0)
    algo = ALGORITHMS["td3_bc"](dataset.obs_dim, dataset.act_dim, make_algo_config("td3_bc", {"hidden_sizes": [16, 16]}))
    algo.start_training()
    torch.manual_seed(0)
    values = [algo.update(sampler.sample(32)) for _ in range(4)]
    assert all(isinstance(v, torch.Tensor) and v.dim() == 0 for m in values for v in m.values())
    config = TrainConfig(algo="td3_bc", total_steps=40, pretrain_rate=0.5, batch_size=32, log_interval=10,
                         progress=False, monitor=False, algo_params={"hidden_sizes": [16, 16]})
    Trainer(config, dataset, tmp_path / "run").run()
    steps, losses = read_metrics(tmp_path / "run" / "metrics.csv")["losses/critic_loss"]
    assert list(steps) == [30, 40] and np.all(np.isfinite(losses)) and losses.dtype == np.float64


def _cuda_config(**kw) -> TrainConfig:
    return TrainConfig(**{"algo": "td3_bc", "total_steps": 300, "pretrain_rate": 0.2, "batch_size": 64,
                          "log_interval": 100, "checkpoint_interval": 150, "device": "cuda", "progress": False,
                          "monitor": False, "algo_params": {"hidden_sizes": [32, 32]}, **kw})


def _updates_without_host_sync(updates, sampler: TensorBatchSampler, n: int = 4) -> None:
    """`n` RL updates under torch's sync debug mode, which raises at any host synchronisation."""
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(n):
            updates.update(sampler.sample(64))
    finally:
        torch.cuda.set_sync_debug_mode("default")


@cuda
@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_an_update_on_the_gpu_waits_for_the_host_nowhere(name):
    """torch's sync debug mode raises at any host synchronisation: drawing a batch, pretraining and
    every algorithm's RL update must have none."""
    dataset = linear_system_dataset(2000)
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0, device="cuda")
    algo = ALGORITHMS[name](dataset.obs_dim, dataset.act_dim, make_algo_config(name, {"hidden_sizes": [32, 32]}),
                            device="cuda")
    for _ in range(3):  # warm-up: lazy initialisation may sync once
        algo.pretrain_update(sampler.sample(64))
    algo.start_training()
    for _ in range(3):
        algo.update(sampler.sample(64))
    _updates_without_host_sync(algo, sampler)


@cuda
def test_a_gpu_run_resumes_exactly_and_exports_a_cpu_policy(tmp_path):
    dataset = linear_system_dataset(2000)
    whole = Trainer(_cuda_config(), dataset, tmp_path / "whole")
    whole.run()
    stopped = Trainer(_cuda_config(), dataset, tmp_path / "cut")
    inner = stopped.algo.update
    stopped.algo.update = lambda b: (stopped.request_stop() if stopped.step + 1 >= 170 else None, inner(b))[1]
    assert not stopped.run().finished
    resumed = Trainer(_cuda_config(), dataset, tmp_path / "cut")
    assert resumed.run().finished
    for a, b in zip(whole.algo.actor.parameters(), resumed.algo.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    assert read_metrics(tmp_path / "cut" / "metrics.csv").keys() == read_metrics(tmp_path / "whole" / "metrics.csv").keys()
    policy, meta = load_policy(tmp_path / "whole" / "policy.pt2")
    obs = dataset.observations[:8]
    on_cpu = policy(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(on_cpu, whole.policy_fn()(obs), atol=1e-5)


def _graph_run(name: str, graphed: bool, steps: int = 12):
    """Pretraining, then `steps` RL updates of `name` on the GPU, eagerly or replayed as CUDA graphs."""
    from fdq_core.graphs import CudaGraphReplayer

    dataset = linear_system_dataset(2000)
    torch.manual_seed(0)
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0, device="cuda")
    algo = ALGORITHMS[name](dataset.obs_dim, dataset.act_dim, make_algo_config(name, {"hidden_sizes": [32, 32]}),
                            device="cuda")
    updates = CudaGraphReplayer(algo) if graphed else algo
    for _ in range(4):
        updates.pretrain_update(sampler.sample(64))
    algo.start_training()
    losses = []
    for _ in range(steps):
        losses.append({k: float(v) for k, v in updates.update(sampler.sample(64)).items()})
    return algo, updates, losses


@cuda
@pytest.mark.parametrize("name", sorted(n for n in ALGORITHMS if ALGORITHMS[n].uses_q_network))
def test_updates_replayed_as_cuda_graphs_are_the_eager_updates(name):
    """The same kernels on the same inputs and random numbers: a graphed run's losses and weights are
    an eager run's (to float32 rounding), and its replays wait for the host nowhere."""
    eager, _, eager_losses = _graph_run(name, graphed=False)
    algo, replayer, losses = _graph_run(name, graphed=True)
    assert replayer.graphs  # captured, not only warmed up
    for a, b in zip(eager_losses, losses, strict=True):
        assert a.keys() == b.keys()
        np.testing.assert_allclose([b[k] for k in a], [a[k] for k in a], rtol=1e-4, atol=1e-5)
    for key, module in eager.modules().items():
        for a, b in zip(module.parameters(), algo.modules()[key].parameters(), strict=True):
            torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)
    sampler = TensorBatchSampler(linear_system_dataset(2000), Normalizer.identity(5), seed=1, device="cuda")
    _updates_without_host_sync(replayer, sampler)


@cuda
def test_a_graphed_gpu_run_resumes_and_exports_a_cpu_policy(tmp_path):
    dataset = linear_system_dataset(2000)
    eager = Trainer(_cuda_config(), dataset, tmp_path / "eager")
    eager.run()
    whole = Trainer(_cuda_config(cuda_graphs=True), dataset, tmp_path / "whole")
    whole.run()
    for a, b in zip(eager.algo.actor.parameters(), whole.algo.actor.parameters(), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-4)
    stopped = Trainer(_cuda_config(cuda_graphs=True), dataset, tmp_path / "cut")
    stopped.on_progress = lambda row: stopped.request_stop() if row["step"] >= 200 else None
    assert not stopped.run().finished
    resumed = Trainer(_cuda_config(cuda_graphs=True), dataset, tmp_path / "cut")
    assert resumed.run().finished
    for a, b in zip(whole.algo.actor.parameters(), resumed.algo.actor.parameters(), strict=True):
        torch.testing.assert_close(b, a, rtol=1e-3, atol=1e-4)
    policy, _ = load_policy(tmp_path / "whole" / "policy.pt2")
    obs = dataset.observations[:8]
    np.testing.assert_allclose(policy(torch.as_tensor(obs)).numpy(), whole.policy_fn()(obs), atol=1e-5)
