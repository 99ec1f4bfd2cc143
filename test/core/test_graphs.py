"""Updates replayed as CUDA graphs (TrainConfig.cuda_graphs, fdq_core/graphs.py). Here, without a GPU:
the refusals, and the replayer's bookkeeping (one graph per phase and update variant, warm-up updates
that count, batches copied into the graph's inputs) with a stand-in graph that behaves like a captured
one: its capture leaves no trace and each replay does the captured work once. On a GPU,
test/core/test_device.py runs the real capture."""

from __future__ import annotations

import copy
from collections.abc import Callable

import pytest
import torch

from fdq_core.algos import ALGORITHMS, make_algo_config
from fdq_core.algos.base import Metrics, OfflineAlgorithm
from fdq_core.batch import TensorBatchSampler
from fdq_core.cli import train_main
from fdq_core.data import write_hdf5
from fdq_core.data.dataset import Normalizer
from fdq_core.graphs import CudaGraphReplayer, graph_refusal
from fdq_core.training import TrainConfig
from helpers import linear_system_dataset


class RecordedGraph:
    """A CUDA graph's behaviour on the CPU: `replay` does the recorded work into the recorded outputs."""

    work: Callable[[], Metrics]
    outputs: Metrics

    def replay(self) -> None:
        for name, value in self.work().items():
            self.outputs[name].copy_(value)


def capture_without_trace(algo: OfflineAlgorithm) -> Callable[[RecordedGraph, Callable[[], Metrics]], Metrics]:
    """As a CUDA capture: the work is recorded, and nothing it did (weights, optimiser state, random
    numbers) remains."""

    def capture(graph: RecordedGraph, work: Callable[[], Metrics]) -> Metrics:
        state, rng = copy.deepcopy(algo.state_dict()), torch.get_rng_state()
        outputs = work()
        algo.load_state_dict(state)
        torch.set_rng_state(rng)
        graph.work, graph.outputs = work, outputs
        return outputs

    return capture


def _run(name: str, graphed: bool, pretrain: int = 5, train: int = 9):
    dataset = linear_system_dataset(600)
    torch.manual_seed(0)
    algo = ALGORITHMS[name](dataset.obs_dim, dataset.act_dim, make_algo_config(name, {"hidden_sizes": [16, 16]}))
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=0)
    updates = CudaGraphReplayer(algo, warmup=2, graph_factory=RecordedGraph,
                                capture=capture_without_trace(algo)) if graphed else algo
    losses = []
    for _ in range(pretrain):
        losses.append(float(updates.pretrain_update(sampler.sample(32))["pretrain/dynamics_loss"]))
    algo.start_training()
    for _ in range(train):
        metrics = updates.update(sampler.sample(32))
        losses.append({k: float(v) for k, v in metrics.items()})
    return algo, updates, losses


@pytest.mark.parametrize("name", ["td3_bc", "iql"])
def test_replayed_updates_are_the_eager_updates(name):
    """Each update happens once (warm-up ones eagerly, then replays of the captured work), on that
    update's own batch, with the update counter and TD3's delayed actor step as in an eager run."""
    eager, _, eager_losses = _run(name, graphed=False)
    algo, replayer, losses = _run(name, graphed=True)
    assert losses == eager_losses
    assert algo.num_updates == eager.num_updates == 9
    for key, module in eager.modules().items():
        for a, b in zip(module.parameters(), algo.modules()[key].parameters(), strict=True):
            assert torch.equal(a, b), key
    # TD3+BC: the updates with and without the delayed actor step are two graphs
    variants = [("train", True), ("train", False)] if name == "td3_bc" else [("train", None)]
    assert sorted(replayer.graphs, key=str) == sorted([("pretrain",), *variants], key=str)
    assert all(n == 2 for n in replayer.eager_calls.values())
    # capture-only settings do not reach checkpoints
    assert not any(g["capturable"] for o in algo.optimizers().values() for g in o.param_groups)


def test_settings_a_graph_cannot_honour_are_refused():
    config = make_algo_config("td3_bc", {})
    assert graph_refusal(config, "constant") is None
    assert "actor_lr_schedule constant" in graph_refusal(config, "cosine")
    assert "bf16" in graph_refusal(make_algo_config("td3_bc", {"bf16": True}), "constant")
    assert "fused_optimizer" in graph_refusal(make_algo_config("td3_bc", {"fused_optimizer": False}), "constant")
    with pytest.raises(ValueError, match="use device cuda"):
        TrainConfig(algo="td3_bc", cuda_graphs=True)


def test_fdq_train_refuses_graphs_off_the_gpu_in_one_line(tmp_path, capsys):
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(300))
    rc = train_main(["--dataset", str(data), "--algo", "td3_bc", "--cuda-graphs", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "cuda_graphs" in err and "use device cuda" in err
    assert not (tmp_path / "run").exists()
