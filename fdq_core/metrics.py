"""Metric sinks (CSV always, TensorBoard when installed) and the feature-rank analysis (Table 1)."""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from fdq_core.atomic import atomic_path

CSV_FIELDS = ("step", "metric", "value")

# The open log interval's sums of each metric: tensors on the training device (floats once restored
# from a checkpoint).
MetricSums = dict[str, torch.Tensor | float]


def add_metrics(sums: MetricSums, metrics: Mapping[str, torch.Tensor]) -> None:
    """Add one update's metrics (0-d tensors) to the interval's sums, where they are and in float64
    (what Python floats summed them in before): the host waits for none of it until `interval_means`."""
    for k, v in metrics.items():
        sums[k] = sums.get(k, 0.0) + v.double()


def interval_means(sums: MetricSums, count: int) -> dict[str, float]:
    """The interval's mean of each metric, read back to the host (once per log interval)."""
    return {k: float(v) / max(count, 1) for k, v in sums.items()}


def host_sums(sums: MetricSums) -> dict[str, float]:
    """The sums as floats, for a checkpoint (which then loads on any device)."""
    return {k: float(v) for k, v in sums.items()}


class MetricsLogger:
    """Long-format CSV (step, metric, value): phases log different metrics, so no fixed columns.

    On resume, rows after the checkpoint's step are dropped first, so the file equals that of an
    uninterrupted run.
    """

    def __init__(self, out_dir: Path, resume_step: int | None = None, tensorboard: bool = True) -> None:
        self.path = out_dir / "metrics.csv"
        if resume_step is None or not self.path.exists():
            with open(self.path, "w", newline="") as f:
                csv.writer(f).writerow(CSV_FIELDS)
        else:
            self._truncate_after(resume_step)
        self._file = open(self.path, "a", newline="")
        self._writer = csv.writer(self._file)
        self._tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # TensorBoard is optional
                pass
            else:
                self._tb = SummaryWriter(str(out_dir / "tensorboard"), purge_step=resume_step)

    def _truncate_after(self, step: int) -> None:
        with open(self.path, newline="") as f:
            rows = [r for r in csv.reader(f)][1:]
        with atomic_path(self.path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(CSV_FIELDS)
            w.writerows(r for r in rows if r and int(r[0]) <= step)

    def log(self, step: int, metrics: dict[str, float]) -> None:
        for name, value in metrics.items():
            self._writer.writerow((step, name, repr(float(value))))
            if self._tb is not None:
                self._tb.add_scalar(name, value, step)
        self._file.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """metrics.csv -> {metric: (steps, values)}."""
    series: dict[str, tuple[list[int], list[float]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            steps, values = series.setdefault(row["metric"], ([], []))
            steps.append(int(row["step"]))
            values.append(float(row["value"]))
    return {k: (np.asarray(s), np.asarray(v)) for k, (s, v) in series.items()}


def feature_rank(features: torch.Tensor, delta: float = 0.01) -> dict[str, float]:
    """Rank of a feature matrix H (samples x features), as in the paper's Table 1.

    `rank`: numerical rank (singular values above max(S) * max(H.shape) * eps, numpy's rule, in
    float64); `srank`: effective rank, the fewest singular values holding (1 - delta) of their sum
    (Kumar et al., 2021), which is less sensitive to tiny singular values.
    """
    h = features.detach().to(torch.float64)
    s = torch.linalg.svdvals(h)
    tol = s.max() * max(h.shape) * torch.finfo(torch.float64).eps
    cumulative = torch.cumsum(s, 0) / s.sum().clamp_min(1e-12)
    srank = int(torch.searchsorted(cumulative, torch.tensor(1.0 - delta, dtype=torch.float64)).item()) + 1
    return {"rank": int((s > tol).sum().item()), "srank": min(srank, len(s)), "max_rank": min(h.shape)}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a success rate (95% by default): unlike the normal approximation it
    stays inside [0, 1] and is not empty at 0 or n successes, which is where small evaluations land."""
    if n <= 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))
