"""In-process rollouts of the sim arm without ROS topics or rclpy: the trainer's periodic evaluation.

Same observation assembly (through the same messages the sim arm node publishes, read by the task
spec's extractor) and the same seeding as the evaluation over topics (fdq_ros.tools.evaluate),
without discovery or start-up cost per call; per step the simulator dominates either way.

`make_sim_evaluator(task, episodes, seed)` (alias `make_trainer_evaluator`) ->
`Callable[[policy_fn], dict[str, float]]`; `evaluate_policy_fn(...)` for one batch of episodes.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from fdq_core.evaluators import EvaluatorError, EvaluatorSpec
from fdq_ros.sim.arm import OBJECT_PREFIX, TASK_STATE, RobosuiteArm, episode_seed, state_messages
from fdq_ros.sim.perturbations import Perturbation
from fdq_ros.spec import codec as cv
from fdq_ros.spec.codec import extract_signal
from fdq_ros.spec.observation import ObservationReader
from fdq_ros.spec.task_spec import TaskSpec, TaskSpecError, load_task_spec, task_spec_names

PolicyFn = Callable[[np.ndarray], np.ndarray]
PERTURBATION_STREAM = 0x9E7  # second seed word of a perturbation's per-episode random stream


# --------------------------------------------------------------------------------------------
# Episode bookkeeping (shared by the topic-based and the in-process evaluation)
# --------------------------------------------------------------------------------------------


class EpisodeTally:
    """Accumulates one record per episode from per-step task-state values."""

    def __init__(self, run_seed: int) -> None:
        self.run_seed = int(run_seed)
        self.current: dict[int, dict[str, Any]] = {}
        self.finished: list[dict[str, Any]] = []
        self.steps = 0

    def add(self, episode: int, step: int, reward: float, sparse: float, shaped: float, success: bool,
            terminated: bool, truncated: bool) -> dict[str, Any] | None:
        """One task-state sample; returns the episode record when it ends."""

        rec = self.current.get(episode)
        if rec is None:
            rec = self.current[episode] = {
                "episode": int(episode), "seed": episode_seed(self.run_seed, episode), "run_seed": self.run_seed,
                "success": False, "return": 0.0, "sparse_return": 0.0, "shaped_return": 0.0, "length": 0,
                "terminated": False, "truncated": False}
        if step > 0:  # the reset state carries no reward
            rec["return"] += float(reward)
            rec["sparse_return"] += float(sparse)
            rec["shaped_return"] += float(shaped)
            rec["length"] = int(step)
            self.steps += 1
        rec["success"] = bool(rec["success"] or success)
        if terminated or truncated:
            rec["terminated"], rec["truncated"] = bool(terminated), bool(truncated)
            self.finished.append(self.current.pop(episode))
            return rec
        return None


def aggregate(per_episode: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Success rate with its 95% Wilson interval, and mean/std/min/max of returns and lengths over episodes."""
    from fdq_core.metrics import wilson_interval

    out: dict[str, float] = {"episodes": len(per_episode)}
    if not per_episode:
        return out
    out["success_rate"] = float(np.mean([e["success"] for e in per_episode]))
    out["successes"] = int(sum(e["success"] for e in per_episode))
    successes = int(sum(e["success"] for e in per_episode))
    out["success_ci95_low"], out["success_ci95_high"] = wilson_interval(successes, len(per_episode))
    for key in ("return", "sparse_return", "shaped_return", "length"):
        v = np.asarray([e[key] for e in per_episode], dtype=np.float64)
        out[f"{key}_mean"], out[f"{key}_std"] = float(v.mean()), float(v.std())
        out[f"{key}_min"], out[f"{key}_max"] = float(v.min()), float(v.max())
    return out


def _signal_keys(spec: TaskSpec) -> tuple[Any, Any, Any, Any, Any, Any]:
    sig = spec.signals
    return (spec.reward.signal, sig.get("shaped_reward"), sig.get("step"), sig.get("terminated"),
            sig.get("truncated"), spec.success)


def task_values(spec: TaskSpec, msg: Any) -> tuple[int, int, float, float, float, bool, bool, bool]:
    """(episode, step, reward, sparse, shaped, success, terminated, truncated) of one task-state message."""

    reward_sig, shaped_sig, step_sig, term_sig, trunc_sig, success_sig = _signal_keys(spec)
    success = success_sig.is_set(extract_signal(msg, success_sig))
    sparse = 1.0 if success else 0.0
    reward = extract_signal(msg, reward_sig) if reward_sig is not None else sparse
    shaped = extract_signal(msg, shaped_sig) if shaped_sig is not None else reward
    step = int(extract_signal(msg, step_sig)) if step_sig is not None else 1
    term = extract_signal(msg, term_sig) > 0.5 if term_sig is not None else False
    trunc = extract_signal(msg, trunc_sig) > 0.5 if trunc_sig is not None else False
    if spec.episode is None:
        raise ValueError(f"task spec {spec.source} has no episode signal: the sim's task state carries one")
    return int(extract_signal(msg, spec.episode)), step, reward, sparse, shaped, success, term, trunc


# --------------------------------------------------------------------------------------------
# In-process evaluation without topics (for the trainer's periodic evaluation)
# --------------------------------------------------------------------------------------------


StepHook = Callable[[int, np.ndarray, "np.ndarray | None"], None]


def evaluate_policy_fn(policy_fn: PolicyFn, task: str | TaskSpec, episodes: int = 5, seed: int = 0,
                       horizon: int = 0, first_episode: int = 0, arm: Any = None,
                       perturbation: Perturbation | None = None, on_step: StepHook | None = None) -> dict[str, Any]:
    """Run `episodes` episodes in-process (no ROS topics) with the sim arm's seeding and observation
    assembly; returns {"per_episode": [...], "aggregated": {...}} like evaluate_policy.

    `perturbation` (fdq_ros.sim.perturbations) changes the world unbeknown to the policy; `on_step(episode,
    obs, action)` sees every observation the policy received and the command it sent (None after the
    episode's last observation), so a caller can score the transitions a deployed node would see."""

    spec = task if isinstance(task, TaskSpec) else load_task_spec(task)
    own_arm = arm is None
    if own_arm:
        arm = RobosuiteArm(spec, horizon=horizon or None, seed=seed)
    extractor = ObservationReader(spec)
    topics = (*spec.observation_topics, TASK_STATE)
    tally = EpisodeTally(seed)
    dt_ns = int(round(1e9 / arm.control_rate_hz))
    tick = 0
    t0 = time.perf_counter()
    try:
        for k in range(first_episode, first_episode + episodes):
            state, step = arm.reset(seed, k), 0
            if perturbation is not None:  # its own stream, so the arm's seeding stays the nominal one
                perturbation.after_reset(arm, np.random.default_rng([episode_seed(seed, k), PERTURBATION_STREAM]))
            terminated = truncated = False
            while True:
                tick += 1
                msgs = state_messages(state, tick * dt_ns, k, step, terminated, truncated, topics)
                ended = tally.add(*task_values(spec, msgs[TASK_STATE])) is not None
                if ended and on_step is None:
                    break
                obs = extractor.assemble(msgs).astype(np.float32)
                if perturbation is not None:
                    obs = perturbation.observe(obs)
                if ended:
                    if on_step is not None:
                        on_step(k, obs, None)
                    break
                action, _problem = cv.validate_command(np.asarray(policy_fn(obs), dtype=np.float64).reshape(-1), spec)
                if action is None:
                    action = spec.command.safe_command
                if on_step is not None:
                    on_step(k, obs, action)
                executed = action if perturbation is None else perturbation.execute(action)
                state, step = arm.step(executed), step + 1
                terminated = state.success and spec.success_ends_episode
                truncated = (not terminated) and step >= arm.horizon
    finally:
        if own_arm:
            arm.close()
    agg = aggregate(tally.finished)
    agg["wall_s"] = time.perf_counter() - t0
    return {"per_episode": tally.finished, "aggregated": agg}


# --------------------------------------------------------------------------------------------
# The same episodes spread over worker processes
# --------------------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}  # in an episode worker: its arm and policy, kept between episodes


def _episode_worker_init(parent_pid: int) -> None:
    import signal

    import torch

    from fdq_core.sweep import exit_with_parent

    torch.set_num_threads(1)  # the workers share the cores
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    exit_with_parent(parent_pid)


def _one_episode(policy_path: str, stamp: int, spec: TaskSpec, seed: int, horizon: int, k: int) -> dict[str, Any]:
    """Episode k in this worker, with an arm built once per (spec, horizon, seed)."""
    from fdq_core.inference import LoadedPolicy

    key = (spec.fingerprint(), horizon, seed)
    if _WORKER.get("arm_key") != key:
        if "arm" in _WORKER:
            _WORKER["arm"].close()
        _WORKER["arm"], _WORKER["arm_key"] = RobosuiteArm(spec, horizon=horizon or None, seed=seed), key
    if _WORKER.get("policy_key") != (policy_path, stamp):
        # torch: bit-identical to the exported module (numpy's fast path rounds differently), which
        # computes what the trainer's policy in memory does: the numbers of one process
        _WORKER["policy"], _WORKER["policy_key"] = LoadedPolicy(policy_path, backend="torch"), (policy_path, stamp)
    return evaluate_policy_fn(_WORKER["policy"], spec, 1, seed, first_episode=k, arm=_WORKER["arm"])["per_episode"][0]


class EpisodePool:
    """Worker processes that run seeded episodes of an exported policy, one episode per task.

    An episode's outcome depends on its seed alone (the arm is reseeded per episode), so the records
    are those of the sequential path in one process, whatever worker ran which episode. A policy
    reaches the workers as a file: `LoadedPolicy`-like (`.path`), or anything with `export(path)` (the
    trainer's policy), exported once per evaluation.
    """

    def __init__(self, workers: int) -> None:
        import os
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context

        self.workers = int(workers)
        self.pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                        initializer=_episode_worker_init, initargs=(os.getpid(),))

    def run(self, policy_fn: Any, spec: TaskSpec, episodes: int, seed: int, horizon: int = 0,
            first_episode: int = 0) -> dict[str, Any]:
        """{"per_episode": [...], "aggregated": {...}} as evaluate_policy_fn returns them."""
        import tempfile
        from pathlib import Path

        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="fdq-eval-") as tmp:
            if getattr(policy_fn, "path", None):
                path = str(policy_fn.path)
            elif callable(getattr(policy_fn, "export", None)):
                path = str(policy_fn.export(Path(tmp) / "policy.pt2"))
            else:
                raise TypeError("evaluation over worker processes needs a policy file: a LoadedPolicy, or a policy "
                                "with export(path) (the trainer's); use one worker for a plain function")
            stamp = time.monotonic_ns()  # a new export at the same path is loaded again
            futures = [self.pool.submit(_one_episode, path, stamp, spec, seed, horizon, k)
                       for k in range(first_episode, first_episode + episodes)]
            try:
                per_episode = [f.result() for f in futures]
            except BaseException:
                self.close()
                raise
        agg = aggregate(per_episode)
        agg["wall_s"] = time.perf_counter() - t0
        return {"per_episode": per_episode, "aggregated": agg}

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


EVAL_KEYS = ("success_rate", "return_mean", "return_std", "sparse_return_mean", "shaped_return_mean",
             "shaped_return_std", "length_mean")


def make_sim_evaluator(task: str | TaskSpec, episodes: int = 5, seed: int = 0, horizon: int = 0,
                       first_episode: int = 0, workers: int = 1) -> Callable[[PolicyFn], dict[str, float]]:
    """A `fdq_core.training.Trainer` evaluator: policy_fn -> {"eval/success_rate", "eval/return_mean", ...}.

    Runs the simulator without ROS topics, in this process (the simulator is built once and reused)
    or, with `workers` > 1, over that many worker processes (EpisodePool: the policy goes to them as a
    file); the same episodes (seed, first_episode..first_episode+episodes-1) every call, so evaluations
    are comparable across steps, and the same numbers whatever `workers` is.
    """
    spec = task if isinstance(task, TaskSpec) else load_task_spec(task)
    if workers < 1:
        raise ValueError(f"evaluation workers must be >= 1, got {workers}")
    holder: dict[str, Any] = {}

    def evaluate(policy_fn: PolicyFn) -> dict[str, float]:
        if workers > 1:
            if "pool" not in holder:
                holder["pool"] = EpisodePool(workers)
            out = holder["pool"].run(policy_fn, spec, episodes, seed, horizon, first_episode)
        else:
            if "arm" not in holder:
                holder["arm"] = RobosuiteArm(spec, horizon=horizon or None, seed=seed)
            out = evaluate_policy_fn(policy_fn, spec, episodes, seed, arm=holder["arm"], first_episode=first_episode)
        return {f"eval/{k}": float(v) for k, v in out["aggregated"].items() if k in EVAL_KEYS}

    return evaluate


make_trainer_evaluator = make_sim_evaluator  # the name the trainer node uses


def has_sim(spec: TaskSpec) -> bool:
    """Whether the sim arm runs this spec's environment."""
    return spec.env.suite == "robosuite" and spec.env.name in OBJECT_PREFIX and spec.env.controller == "OSC_POSE"


def in_process(spec: TaskSpec) -> bool:
    """Whether this process's rollout can assemble the spec's observation: it reads the sim arm's own
    state topics (a cell profile's driver, tracker and tf topics exist only over ROS: fdq-evaluate)."""
    from fdq_ros.sim.arm import EEF_POSE, EEF_TO_OBJECT, JOINT_STATES, OBJECT_IN_EEF, OBJECT_POSE

    own = {JOINT_STATES, EEF_POSE, OBJECT_POSE, EEF_TO_OBJECT, OBJECT_IN_EEF}
    return set(spec.observation_topics) <= own and not spec.tf_layout and spec.episode is not None


def _cli_evaluator(task: str, *, episodes: int, seed: int, horizon: int, obs_dim: int,
                   act_dim: int, workers: int = 1) -> Callable[[PolicyFn], dict[str, float]]:
    """`fdq-train --eval TASK`; the sizes are checked here so a mismatch stops before training."""
    spec = load_task_spec(task)
    if (spec.obs_dim, spec.act_dim) != (obs_dim, act_dim):
        raise EvaluatorError(f"--eval {task}: the task spec has {spec.obs_dim} observations and {spec.act_dim} "
                             f"command axes, the dataset {obs_dim} and {act_dim}: evaluate on the dataset's own task")
    return make_sim_evaluator(spec, episodes=episodes, seed=seed, horizon=horizon, workers=workers)


def evaluators() -> dict[str, EvaluatorSpec]:
    """fdq-train's --eval names (fdq_core.evaluators): every task spec found by name whose
    environment the sim arm runs, evaluated in-process."""
    out: dict[str, EvaluatorSpec] = {}
    for name in task_spec_names():
        try:
            spec = load_task_spec(name)
        except TaskSpecError:  # an invalid spec is reported when it is used, not when listing
            continue
        if has_sim(spec) and in_process(spec):
            out[name] = EvaluatorSpec(functools.partial(_cli_evaluator, name), "eval/success_rate",
                                      f"{spec.env.name} in the sim arm, in-process",
                                      film=functools.partial(_film, name))
    return out


def _film(task: str, policy: Any = None, out: Any = None, episodes: int = 0, seed: int = 1000, horizon: int = 0,
          check: bool = False) -> list:
    """fdq-train's --video for a sim task (fdq_ros.sim.video, in a process of its own)."""
    from fdq_ros.sim import video

    if check:
        video.check_in_child()
        return []
    return video.film(policy, task, out, episodes, seed, horizon)
