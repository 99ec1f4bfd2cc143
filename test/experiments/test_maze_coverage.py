"""The maze coverage figure (fdq_experiments/maze_coverage.py): room and goal shares as the maze's
geometry says, the figure and its numbers written, and a dataset of another task refused in one line."""

from __future__ import annotations

import json

import numpy as np

from fdq_core.data.dataset import TransitionDataset
from fdq_core.data.hdf5 import write_hdf5
from fdq_experiments.maze_coverage import coverage, main


def _dataset(positions: np.ndarray, width: int = 4) -> TransitionDataset:
    n = len(positions)
    obs = np.zeros((n, width), np.float32)
    obs[:, :2] = positions
    return TransitionDataset(obs, np.zeros((n, 2)), np.zeros(n), obs, np.zeros(n, bool), np.ones(n, bool))


def test_shares_follow_the_rooms_and_goals():
    xy = np.array([[-0.2, 0.2], [0.15, 0.15], [0.16, -0.14], [0.2, -0.25]])
    shares = coverage(xy)
    assert (shares["room_top_left"], shares["room_top_right"], shares["room_bottom_right"]) == (0.25, 0.25, 0.5)
    assert shares["near_reach_top_right"] == 0.25 and shares["near_reach_bottom_right"] == 0.25
    assert shares["near_reach_bottom_left"] == 0.0


def test_the_figure_and_its_numbers_are_written_and_another_task_is_refused(tmp_path, capsys):
    maze = write_hdf5(tmp_path / "maze.hdf5", _dataset(np.random.default_rng(0).uniform(-0.29, 0.29, (500, 2))))
    assert main([f"explore={maze}", "--out", str(tmp_path / "fig" / "cov.png")]) == 0
    assert (tmp_path / "fig" / "cov.png").stat().st_size > 1000
    shares = json.loads((tmp_path / "fig" / "cov.json").read_text())["explore"]
    assert abs(sum(v for k, v in shares.items() if k.startswith("room_")) - 1.0) < 1e-9
    capsys.readouterr()
    other = write_hdf5(tmp_path / "walker.hdf5", _dataset(np.zeros((10, 2)), width=24))
    assert main([f"walker={other}", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "24 observations" in err and err.count("\n") == 1 and not (tmp_path / "x.png").exists()
