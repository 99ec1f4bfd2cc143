"""Rollout videos (`fdq-train --video N`, fdq_ros/sim/video.py): playable MP4s of the final policy on
the evaluation's first episodes, rendered offscreen (EGL, surfaceless: no display needed); a machine or
an evaluator that cannot film says so in one line before any training."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fdq_core.cli import train_main
from fdq_core.data import write_hdf5
from helpers import linear_system_dataset

TOY = ["--batch-size", "32", "--log-interval", "6", "--checkpoint-interval", "6", "--no-progress"]


def _frames(path) -> list[np.ndarray]:
    import cv2

    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def test_fdq_train_films_the_final_policy_on_the_evaluation_episodes(tmp_path, capsys):
    data = write_hdf5(tmp_path / "lift.hdf5", linear_system_dataset(200, obs_dim=19, act_dim=7))
    out = tmp_path / "run"
    assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "6", "--pretrain-rate", "0",
                       "--eval", "lift", "--eval-interval", "6", "--eval-episodes", "1", "--eval-horizon", "8",
                       "--video", "1", *TOY]) == 0
    video = out / "videos" / "episode_000.mp4"  # the evaluation's first episode (episode 0 of seed 1000)
    assert f"video {video}" in capsys.readouterr().err
    frames = _frames(video)
    assert len(frames) == 9  # one per observation: the first state and after each of the 8 steps
    assert frames[0].shape == (256, 256, 3) and frames[0].std() > 10  # a scene, not a blank image
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved
    assert json.loads((out / "summary.json").read_text())["final_eval"] in (0.0, 1.0)


def test_an_evaluator_that_cannot_film_is_one_line_before_training(tmp_path, capsys):
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(200, obs_dim=3, act_dim=1))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "o"), "--steps", "6", "--eval", "pendulum",
                       "--video", "1", *TOY]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "fdq-train: error: --video: --eval pendulum cannot film; a sim task can (lift, can)"
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("gl", ["nonsense"])
def test_a_machine_that_cannot_render_says_why_in_one_line(tmp_path, capsys, monkeypatch, gl):
    monkeypatch.setenv("MUJOCO_GL", gl)  # what a user's environment may hold: the filming process keeps it
    data = write_hdf5(tmp_path / "lift.hdf5", linear_system_dataset(200, obs_dim=19, act_dim=7))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "o"), "--steps", "6", "--eval", "lift",
                       "--video", "1", *TOY]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fdq-train: error: --video: this machine cannot render offscreen") and "\n" not in err, err
    assert "MUJOCO_GL" in err and "fdq-video" not in err, err  # the cause, under the one tool name
    assert not (tmp_path / "o").exists()


def test_fdq_evaluate_films_the_first_episodes_it_scored(policy_path, tmp_path, capfd):
    from fdq_ros.tools.evaluate import main

    out = tmp_path / "eval"
    assert main(["--policy", str(policy_path), "--task", "lift", "--episodes", "2", "--first-episode", "3",
                 "--horizon", "6", "--video", "1", "--out", str(out), "--quiet"]) == 0
    assert "1 video(s) in" in capfd.readouterr().out
    info = json.loads((out / "eval_info.json").read_text())
    assert info["videos"] == ["videos/episode_003.mp4"]  # the first evaluated episode, by its index
    frames = _frames(out / "videos" / "episode_003.mp4")
    assert len(frames) == 7 and frames[0].std() > 10  # the first state and after each of the 6 steps
    assert sorted(p.name for p in (out / "videos").iterdir()) == ["episode_003.mp4"]  # no temporary left


def test_fdq_evaluate_refuses_a_video_it_cannot_film_before_evaluating(policy_path, tmp_path, capfd,
                                                                       monkeypatch):
    from fdq_ros.tools.evaluate import main

    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    out = tmp_path / "eval"
    assert main(["--policy", str(policy_path), "--task", "lift", "--episodes", "1", "--horizon", "4",
                 "--video", "1", "--out", str(out), "--quiet"]) == 2
    err = capfd.readouterr().err.strip()
    assert err.startswith("evaluate: error: --video: this machine cannot render offscreen") and "\n" not in err, err
    assert not out.exists()
    assert main(["--policy", str(policy_path), "--task", "lift", "--episodes", "1", "--video", "2",
                 "--out", str(out), "--quiet"]) == 2
    assert "video must be between 0 and episodes (1), got 2" in capfd.readouterr().err
