"""Where point-mass maze datasets go (the paper's Fig. 7, left): each dataset's positions over the
maze's four rooms, walls and goals, one panel per dataset, with the share of transitions in each room
and near each goal printed beside. A reduced dataset covers a narrow part of the maze; this shows how
narrow, which is what the maze's offline table has to be read against.

    python -m fdq_experiments.maze_coverage diayn=DATA/.../replay.hdf5 proto=... --out results/exorl/maze_coverage.png
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fdq_core.atomic import atomic_path
from fdq_core.data.formats import read_dataset
from fdq_core.envs.point_mass_maze import TARGET_SIZE, TARGETS
from fdq_core.errors import FdqError, run_tool

ARENA = 0.3  # half-width of the arena (m)
WALL = 0.18  # half-length of each arm of the plus-shaped wall
NEAR = 3 * TARGET_SIZE  # "near a goal": within this distance of its centre (where its reward is above ~0)


def coverage(positions: np.ndarray) -> dict[str, float]:
    """Shares of the positions (rows of x, y) per room and within NEAR of each goal."""
    x, y = positions[:, 0], positions[:, 1]
    rooms = {"top_left": (x < 0) & (y >= 0), "top_right": (x >= 0) & (y >= 0),
             "bottom_left": (x < 0) & (y < 0), "bottom_right": (x >= 0) & (y < 0)}
    shares = {f"room_{k}": float(v.mean()) for k, v in rooms.items()}
    for task, (gx, gy) in TARGETS.items():
        shares[f"near_{task}"] = float((np.hypot(x - gx, y - gy) < NEAR).mean())
    return shares


def plot(datasets: dict[str, np.ndarray], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(datasets), figsize=(4 * len(datasets), 4), squeeze=False)
    for ax, (name, positions) in zip(axes[0], datasets.items(), strict=True):
        ax.scatter(positions[:, 0], positions[:, 1], s=0.2, alpha=0.2)
        ax.plot([-WALL, WALL], [0, 0], "k-", lw=3)
        ax.plot([0, 0], [-WALL, WALL], "k-", lw=3)
        for task, (gx, gy) in TARGETS.items():
            ax.add_patch(plt.Circle((gx, gy), NEAR, color="red" if "right" in task else "grey", fill=False))
        ax.set(xlim=(-ARENA, ARENA), ylim=(-ARENA, ARENA), aspect="equal", title=f"{name} ({len(positions):,} steps)")
    fig.tight_layout()
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="maze_coverage", description=__doc__.split("\n\n")[0])
    p.add_argument("datasets", nargs="+", metavar="NAME=PATH", help="a point-mass maze dataset (repeat)")
    p.add_argument("--out", required=True, help="the figure (.png); its numbers go beside it as .json")
    args = p.parse_args(argv)

    def body() -> int:
        positions = {}
        for item in args.datasets:
            name, sep, path = item.partition("=")
            if not sep:
                raise FdqError(f"{item!r}: give NAME=PATH")
            dataset = read_dataset(path)[0]
            if dataset.obs_dim != 4:
                raise FdqError(f"{path}: {dataset.obs_dim} observations; a point-mass maze dataset has 4 "
                               "(position, velocity)")
            positions[name] = dataset.next_observations[:, :2]
        out = Path(args.out)
        plot(positions, out)
        shares = {name: coverage(xy) for name, xy in positions.items()}
        with atomic_path(out.with_suffix(".json")) as tmp:
            tmp.write_text(json.dumps(shares, indent=2) + "\n")
        print(json.dumps(shares, indent=2))
        return 0

    return run_tool("maze_coverage", body)


if __name__ == "__main__":
    sys.exit(main())
