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


def plot_learning_curve(metrics_csv: str | os.PathLike, out_png: str | os.PathLike, pretrain_steps: int) -> Path:
    """Losses and evaluation against gradient steps, the pretraining phase shaded."""
    series = read_metrics(metrics_csv)
    panels = [
        ("Dynamics MSE", [k for k in series if "dynamics" in k]),
        ("RL losses", [k for k in series if k.startswith("losses/") and "dynamics" not in k]),
        ("Evaluation", [k for k in series if k.startswith("eval/") and k.endswith("_mean") or k == "eval/success_rate"]),
    ]
    panels = [(title, keys) for title, keys in panels if keys]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.6 * max(1, len(panels))), sharex=True, squeeze=False)
    for ax, (title, keys) in zip(axes[:, 0], panels, strict=False):
        for key in keys:
            steps, values = series[key]
            ax.plot(steps, values, marker="." if len(steps) < 30 else None, label=key)
        if pretrain_steps > 0:
            ax.axvspan(0, pretrain_steps, color="tab:orange", alpha=0.15, label="pretraining")
            ax.axvline(pretrain_steps, color="tab:orange", lw=1)
        ax.set_title(title)
        ax.legend(fontsize=7, loc="best")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("gradient step")
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
