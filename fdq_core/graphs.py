"""Each update replayed as one captured CUDA graph (TrainConfig.cuda_graphs).

On a GPU an update of fdq's 256-wide MLPs is bound by kernel launches, not by arithmetic: a few
hundred launches of a few microseconds of host work each, for kernels that finish sooner. A CUDA
graph records them once and then launches them all with one call, so the host no longer paces the
GPU. What a capture needs, and where fdq provides it:
- no host synchronisation inside an update (every algorithm's update is sync-free, test/core/test_device.py);
- the same Python control flow at every replay: the update's `update_variant()` (TD3's delayed actor
  step) picks one graph per variant;
- static inputs: each batch is copied into the graph's own tensors before a replay;
- optimisers that may be captured: fused Adam (fdq's default) reads its step count on the device and
  ignores `capturable`, which is set for the capture only, so checkpoints stay those of an eager run;
- lazy initialisation (optimiser state, cuBLAS workspaces) before the capture: the first `warmup`
  updates of each graph run eagerly, on a side stream, as real updates (nothing is run twice).
Learning rates are baked into a graph, so a scheduled learning rate is refused (TrainConfig), as
are bf16 autocast (its weight cache cannot be captured) and the unfused optimiser.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Hashable
from dataclasses import fields
from typing import Any

import torch

from fdq_core.algos.base import Metrics, OfflineAlgorithm
from fdq_core.batch import Batch

BATCH_FIELDS = tuple(f.name for f in fields(Batch))


def graph_refusal(algo_config: Any, actor_lr_schedule: str) -> str | None:
    """Why these settings cannot run as captured graphs, or None when they can."""
    if getattr(algo_config, "bf16", False):
        return "bf16 autocast caches bf16 weight copies, which a CUDA graph cannot capture: leave bf16 off"
    if not getattr(algo_config, "fused_optimizer", True):
        return "the unfused optimiser keeps its step count on the host: leave fused_optimizer on"
    if actor_lr_schedule != "constant":
        return f"a graph bakes the learning rates in, so actor_lr_schedule {actor_lr_schedule!r} would not " \
               "change them: use actor_lr_schedule constant"
    return None


class CudaGraphReplayer:
    """Runs an algorithm's updates (`update`, `pretrain_update`, as the algorithm does) through CUDA
    graphs: one per phase and update variant, captured after `warmup` eager calls of it.

    `graph_factory` and `capture` make and record the graphs (torch.cuda.CUDAGraph, `capture_cuda_graph`);
    a test substitutes both to check the bookkeeping where there is no GPU."""

    def __init__(self, algo: OfflineAlgorithm, warmup: int = 2, graph_factory: Callable[[], Any] | None = None,
                 capture: Callable[[Any, Callable[[], Metrics]], Metrics] | None = None) -> None:
        self.algo = algo
        self.warmup = warmup
        self.graph_factory = graph_factory or torch.cuda.CUDAGraph
        self.capture = capture or capture_cuda_graph
        on_gpu = algo.device.type == "cuda"
        self.side_stream = torch.cuda.Stream(device=algo.device) if on_gpu else None  # for the warm-up
        self.graphs: dict[Hashable, tuple[Any, Batch, Metrics]] = {}
        self.eager_calls: Counter[Hashable] = Counter()

    def update(self, batch: Batch) -> Metrics:
        """One RL update, as `OfflineAlgorithm.update`."""
        metrics = self._run(("train", self.algo.update_variant()), self.algo.update_body, batch)
        self.algo.num_updates += 1
        return metrics

    def pretrain_update(self, batch: Batch) -> Metrics:
        """One forward-dynamics step, as `OfflineAlgorithm.pretrain_update`."""
        return self._run(("pretrain",), self.algo.pretrain_update, batch)

    def _run(self, key: Hashable, step: Callable[[Batch], Metrics], batch: Batch) -> Metrics:
        entry = self.graphs.get(key)
        if entry is None:
            if self.eager_calls[key] < self.warmup:
                self.eager_calls[key] += 1
                return self._eager(step, batch)
            entry = self.graphs[key] = self._capture(step, batch)
        graph, static, outputs = entry
        for name in BATCH_FIELDS:
            getattr(static, name).copy_(getattr(batch, name))
        graph.replay()
        return outputs  # overwritten by the next replay: the trainer adds them up before that

    def _eager(self, step: Callable[[Batch], Metrics], batch: Batch) -> Metrics:
        """A warm-up update on the side stream (lazy initialisation there, as a capture wants it)."""
        if self.side_stream is None:
            return step(batch)
        current = torch.cuda.current_stream(self.algo.device)
        self.side_stream.wait_stream(current)
        with torch.cuda.stream(self.side_stream):
            metrics = step(batch)
        current.wait_stream(self.side_stream)
        return metrics

    def _capture(self, step: Callable[[Batch], Metrics], batch: Batch) -> tuple[Any, Batch, Metrics]:
        static = Batch(**{name: getattr(batch, name).clone() for name in BATCH_FIELDS})
        graph = self.graph_factory()
        self._set_capturable(True)  # the optimisers' capture check; fused Adam's kernels ignore it
        try:
            outputs = self.capture(graph, lambda: step(static))
        finally:
            self._set_capturable(False)
        return graph, static, outputs

    def _set_capturable(self, on: bool) -> None:
        for optimizer in self.algo.optimizers().values():
            for group in optimizer.param_groups:
                group["capturable"] = on


def capture_cuda_graph(graph: torch.cuda.CUDAGraph, work: Callable[[], Metrics]) -> Metrics:
    """Record `work` into `graph` (nothing runs until `graph.replay()`); its outputs, which each replay
    overwrites."""
    with torch.cuda.graph(graph):
        return work()
