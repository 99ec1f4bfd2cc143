"""How a study run is scored: which metric a task's evaluations report (success rate, D4RL's normalised
score, return), a run's final and best values of it and its curve, and how a value is shown. Both the
runs (fdq_experiments.study) and the report (fdq_experiments.study_report) read scores this one way."""

from __future__ import annotations

from typing import Any

EVAL_KEYS = ("eval/success_rate", "eval/return_mean", "eval/normalized_score")
# How each score is shown: (factor, label). Results written before scores were named are success rates.
SCORES = {"eval/success_rate": (100.0, "success %"), "eval/normalized_score": (1.0, "normalised score"),
          "eval/return_mean": (1.0, "return")}
LEGACY_SCORE = "eval/success_rate"


def score_metric(task: str) -> str:
    """The score a study of `task` reports: a sim task's success rate, a locomotion task's normalised
    score (its return where no reference returns are known)."""
    from fdq_core.envs.dmc import EVALUATORS
    from fdq_core.envs.gym_tasks import TASKS

    if task in TASKS:
        return "eval/normalized_score" if TASKS[task].normalized_score(0.0) is not None else "eval/return_mean"
    return "eval/return_mean" if task in EVALUATORS else "eval/success_rate"



def task_of(result: dict[str, Any]) -> str:
    """The task a run (or a report row) was scored on; "" where an early result did not record it."""
    return result.get("task") or ""


def row_key(row: dict[str, Any]) -> tuple:
    """A report row's cell: the task first, so that two tasks' studies reported together stay apart."""
    return (task_of(row), row["condition"], row["algo"], row["pretrain_rate"], row["fraction"])


def run_key(result: dict[str, Any]) -> tuple:
    """The report row a run belongs to (its cell less the seed, with its task)."""
    c = result["cell"]
    return (task_of(result), c["condition"], c["algo"], c["pretrain_rate"], c["fraction"])


def score_of(result: dict[str, Any]) -> str:
    return result.get("score", LEGACY_SCORE)


def final_score(result: dict[str, Any]) -> float:
    return result["final"][score_of(result)]


def best_score(result: dict[str, Any]) -> float:
    return result["best_score"] if "best_score" in result else result["best_success_rate"]


def curve_scores(result: dict[str, Any]) -> list[float]:
    curve = result["curve"]
    return curve["score"] if "score" in curve else curve["success_rate"]


def shown(score: str, value: float) -> float:
    """A score as the tables and figures show it (a rate in percent)."""
    return SCORES[score][0] * value


