"""Plots: learning curves with the pretraining phase marked (the paper's Fig. 3)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fdq_core.atomic import atomic_path  # noqa: E402
from fdq_core.metrics import read_metrics  # noqa: E402


def save_figure(fig: plt.Figure, out_png: str | os.PathLike, dpi: int = 110) -> Path:
    """Write a figure as PNG atomically (a temporary file renamed into place) and close it."""
    out_png = Path(out_png)
    try:
        with atomic_path(out_png, suffix=".tmp.png") as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return out_png


def learning_curve_panels(series: dict, pretrain_steps: int,
                          dynamics_trained: bool | None = None) -> list[tuple[str, list[str]]]:
    """(title, metric names) of each panel of learning_curve.png. Only what the run trained: without
    pretraining (or the joint loss) the dynamics head never learns, and its held-out MSE, a constant
    of the initial weights, is left out (`dynamics_trained`; None: trained if the run pretrained or
    logged a dynamics loss)."""
    if dynamics_trained is None:
        dynamics_trained = pretrain_steps > 0 or any(k.endswith("dynamics_loss") for k in series)
    evaluation = [k for k in series if k.startswith("eval/")]
    panels = [
        ("Dynamics MSE", [k for k in series if "dynamics" in k] if dynamics_trained else []),
        ("RL losses", [k for k in series if k.startswith("losses/") and "dynamics" not in k]),
        ("Success rate", [k for k in evaluation if k == "eval/success_rate"]),
        ("Evaluation return", [k for k in evaluation if k.endswith("return_mean")]),
    ]
    return [(title, keys) for title, keys in panels if keys]


def plot_learning_curve(metrics_csv: str | os.PathLike, out_png: str | os.PathLike, pretrain_steps: int,
                        dynamics_trained: bool | None = None, x_label: str = "gradient step") -> Path:
    """Losses and evaluation against the metrics' step (gradient steps offline, environment steps
    online), the pretraining phase shaded (panels: learning_curve_panels)."""
    series = read_metrics(metrics_csv)
    panels = learning_curve_panels(series, pretrain_steps, dynamics_trained)
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.6 * max(1, len(panels))), sharex=True, squeeze=False)
    for ax, (title, keys) in zip(axes[:, 0], panels, strict=False):
        for key in keys:
            steps, values = series[key]
            ax.plot(steps, values, marker="." if len(steps) < 30 else None, label=key)
        if pretrain_steps > 0:
            ax.axvspan(0, pretrain_steps, color="tab:orange", alpha=0.15, label="pretraining")
            ax.axvline(pretrain_steps, color="tab:orange", lw=1)
        if title == "Success rate":
            ax.set_ylim(-0.03, 1.03)  # a rate: the whole range, not a zoom into noise
        ax.set_title(title)
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(x_label)
    fig.tight_layout()
    return save_figure(fig, out_png, dpi=110)
