"""Rollout videos: MP4s of a policy's evaluation episodes in the sim, as robomimic writes them.

    python -m fdq_ros.sim.video --policy runs/x/policy.pt2 --task lift --episodes 2 --seed 1000 --out runs/x/videos

Used by `fdq-train --video N` (after training) and `fdq-evaluate --video N`: the first N of the
evaluation's seeded episodes, run again in-process with the same policy, seeding and observation
assembly (fdq_ros.sim.rollout), so a video shows an episode the evaluation scored. Filming runs in a
process of its own: MuJoCo picks its OpenGL backend when it is first imported, and offscreen rendering
on a machine without a display needs EGL's surfaceless platform (set here before that import), which
the training or evaluating process must not be switched to. Where nothing can render, one line says why.
Frames go to MP4 (MPEG-4 part 2) through OpenCV's writer, which needs no ffmpeg install.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from fdq_core.errors import FdqError, run_tool

# Offscreen OpenGL without a display: EGL, surfaceless (Mesa's software rasteriser where there is no GPU)
OFFSCREEN_ENV = {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "EGL_PLATFORM": "surfaceless"}
FPS = 20.0  # the control rate of the sim tasks: one frame per control step
SIZE = 256  # pixels (square)
CAMERA = "frontview"
PROG = "fdq-video"


class VideoError(FdqError, RuntimeError):
    """Videos cannot be written here (no offscreen rendering, no MP4 writer); the message says why."""


def film(policy: str | Path, task: str, out: str | Path, episodes: int, seed: int, horizon: int = 0,
         timeout_s: float = 3600.0, first_episode: int = 0) -> list[Path]:
    """Write `episodes` MP4s (episode_<k>.mp4, k from first_episode) into `out`, in a child process;
    raises VideoError (one line) where that process cannot render or write them."""
    cmd = [sys.executable, "-m", "fdq_ros.sim.video", "--policy", str(policy), "--task", task,
           "--episodes", str(episodes), "--seed", str(seed), "--horizon", str(horizon), "--out", str(out),
           "--first-episode", str(first_episode)]
    proc = subprocess.run(cmd, env={**OFFSCREEN_ENV, **os.environ}, capture_output=True, text=True,
                          timeout=timeout_s)
    if proc.returncode != 0:
        raise _child_error(proc, "filming")
    return [Path(line) for line in proc.stdout.splitlines() if line.endswith(".mp4")]


def check_in_child(timeout_s: float = 120.0) -> None:
    """Raise VideoError (one line) unless a filming process can render here: before a long run."""
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.sim.video", "--check"], env={**OFFSCREEN_ENV, **os.environ},
                          capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise _child_error(proc, "the render check")


def _child_error(proc: subprocess.CompletedProcess, what: str) -> VideoError:
    """The filming process's one-line error, without its own `fdq-video: error: ` (the caller adds its name)."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    if not lines:
        return VideoError(f"{what} exited with status {proc.returncode}")
    return VideoError(lines[-1].removeprefix(f"{PROG}: error: "))


def check_offscreen() -> None:
    """Raise VideoError unless a tiny scene renders offscreen here (run in the filming process)."""
    try:
        import mujoco  # type: ignore[import-untyped]  # picks its OpenGL backend (MUJOCO_GL) here

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        renderer = mujoco.Renderer(model, 16, 16)
    except Exception as exc:  # noqa: BLE001 - any backend failure means: cannot render here
        raise VideoError(f"--video: this machine cannot render offscreen (MuJoCo {os.environ.get('MUJOCO_GL')}: "
                         f"{type(exc).__name__}: {exc}) -> install Mesa's EGL (libegl1, libgl1-mesa-dri) or "
                         "drop --video") from None
    renderer.close()


def _film_here(policy: str, task: str, out: Path, episodes: int, seed: int, horizon: int,
               first_episode: int = 0) -> list[Path]:
    import cv2
    import numpy as np

    from fdq_core.inference import LoadedPolicy
    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.sim.rollout import evaluate_policy_fn
    from fdq_ros.spec.task_spec import load_task_spec

    check_offscreen()
    spec = load_task_spec(task)
    arm = RobosuiteArm(spec, horizon=horizon or None, seed=seed, render=True)
    loaded = LoadedPolicy(policy)
    out.mkdir(parents=True, exist_ok=True)
    frames: dict[int, list[Any]] = {}

    def on_step(k: int, obs: Any, action: Any) -> None:  # every observation the policy saw, in order
        frames.setdefault(k, []).append(arm.frame(SIZE, SIZE, CAMERA))

    try:
        evaluate_policy_fn(lambda o: loaded(np.asarray(o, dtype=np.float32)), spec, episodes=episodes, seed=seed,
                           horizon=horizon, first_episode=first_episode, arm=arm, on_step=on_step)
    finally:
        arm.close()
    written = []
    for k, images in sorted(frames.items()):
        path = out / f"episode_{k:03d}.mp4"
        tmp = path.with_suffix(".tmp.mp4")
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), FPS, (SIZE, SIZE))
        if not writer.isOpened():
            raise VideoError(f"--video: OpenCV cannot write MP4 to {tmp} -> check the folder, or drop --video")
        for image in images:
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        writer.release()
        tmp.replace(path)  # whole files only
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only check that this machine renders offscreen")
    parser.add_argument("--policy", help="an exported policy (.pt2)")
    parser.add_argument("--task", help="a task spec with a sim (lift, can)")
    parser.add_argument("--episodes", type=int, default=2, help="episodes to film (the first of the seed's)")
    parser.add_argument("--seed", type=int, default=1000, help="evaluation seed (as the evaluation's)")
    parser.add_argument("--horizon", type=int, default=0, help="control steps per episode (0: the spec's)")
    parser.add_argument("--first-episode", type=int, default=0, help="index of the first episode filmed")
    parser.add_argument("--out", help="folder for episode_<k>.mp4")
    args = parser.parse_args(argv)
    if not args.check and not (args.policy and args.task and args.out):
        parser.error("--policy, --task and --out are required (or --check)")
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes}: film at least one")

    def body() -> int:
        if args.check:
            check_offscreen()
            return 0
        for path in _film_here(args.policy, args.task, Path(args.out), args.episodes, args.seed, args.horizon,
                               args.first_episode):
            print(path)
        return 0

    return run_tool(PROG, body, expected=(VideoError, ValueError, OSError))


if __name__ == "__main__":
    for key, value in OFFSCREEN_ENV.items():
        os.environ.setdefault(key, value)
    sys.exit(main())
