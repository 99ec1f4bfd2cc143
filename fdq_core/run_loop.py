"""The run skeleton both trainers share: the offline one (fdq_core/training.py, `Trainer`) and the
online one (fdq_core/online.py, `OnlineTrainer`).

`RunLoop.run` is a template, the same for both: hold the run directory, resume from its checkpoint
(or return a finished run as it ended), train (`_train`, the trainer's own loop), then on a finished
budget the final evaluation, the policy export and the trainer's other final files, the last
checkpoint and summary.json. The shared pieces the loops call: a metric row per log interval
(`_log_interval`), evaluation with the best policy kept as policy_best.pt2 (`_evaluate`), checkpoints
(`save_checkpoint` / `load_checkpoint`) and a thread-safe `request_stop`. A trainer subclasses it and
fills in only what is its own:

- `config_dict()`, `_checkpoint_state()`, `_check_format`, `_budget_differences`, `_data_differences`
  and `_restore`: what a checkpoint holds beyond the shared entries, and which saved runs it resumes;
- `_train(logger, resumed)`: its loop (gradient steps on a dataset, or environment steps);
- `_run_evaluation()`, `export(path)` and `policy_fn()`: how its policy is evaluated and written;
- `_interval_metrics(row, steps_per_s)`: what a metric row adds to the interval's loss means;
- `_write_final_files`, `_summary` and `_plot_learning_curve`: what a finished run leaves besides
  policy.pt2.
"""

from __future__ import annotations

import json
import os
import random
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import yaml

from fdq_core.algos import AlgoConfig, OfflineAlgorithm
from fdq_core.algos.base import Metrics
from fdq_core.atomic import atomic_write_text, hold_run_dir
from fdq_core.checkpoints import read_checkpoint, write_checkpoint
from fdq_core.metrics import MetricsLogger, MetricSums, add_metrics, host_sums, interval_means


@dataclass
class TrainResult:
    out_dir: Path
    step: int
    finished: bool
    final_metrics: dict[str, float]
    best_eval: float | None
    policy_path: Path | None
    already_finished: bool = False  # the run had finished before this call: nothing was trained or written


def finished_run(out_dir: Path, step: int, total_steps: int) -> TrainResult | None:
    """A run resumed after it finished, as it ended (from its summary.json), so that it is not exported,
    refitted or logged anew; None if it has not finished. Why: a sweep stopped after a run finished but
    before it stored its result runs that run again."""
    summary = out_dir / "summary.json"
    if step < total_steps or not summary.exists():
        return None
    done = json.loads(summary.read_text())
    return TrainResult(out_dir, step, True, dict(done["final_metrics"]), done["best_eval"], out_dir / "policy.pt2",
                       already_finished=True)


def with_added_defaults(saved: dict[str, Any], config_class: type) -> dict[str, Any]:
    """A checkpoint's algorithm settings, with the settings added to `config_class` since it was written
    at their defaults (so that a new setting, e.g. TD3's online exploration noise, does not stop older
    runs from resuming: they ran with what the default does)."""
    added = {f.name: getattr(config_class(), f.name) for f in fields(config_class) if f.name not in saved}
    return {**saved, **added}


def changed_settings(saved: dict[str, Any], current: dict[str, Any], ignored: Iterable[str]) -> list[str]:
    """The settings of `current` a checkpoint's `saved` ones differ in, sorted, apart from `ignored`."""
    ignored = set(ignored)
    return sorted(k for k in current if k not in ignored and saved.get(k) != current[k])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class RunLoop:
    """One run in `out_dir`: the skeleton of `run`, resume, logging, evaluation and checkpoints (see
    the module docstring for what a trainer fills in)."""

    # What the subclass sets before it calls RunLoop.__init__.
    config: Any  # its config dataclass: total_steps, eval_interval, device, ...
    algo_config: AlgoConfig
    algo: OfflineAlgorithm  # built by the subclass after RunLoop.__init__ (which seeds first)

    config_section: ClassVar[str]  # the config_dict() key of the run's own settings
    resumable_differences: ClassVar[tuple[str, ...]]  # settings a resumed run may differ in
    resume_error: ClassVar[type[Exception]]  # what a checkpoint of another run raises
    checkpoint_on_stop: ClassVar[bool]  # whether a stopped run writes a checkpoint where it stopped
    postfix_metric: ClassVar[str]  # the progress bar shows the metrics whose name holds this
    postfix_format: ClassVar[str]  # ... in this format

    def __init__(self, out_dir: str | os.PathLike, on_progress: Callable[[dict[str, Any]], None] | None,
                 num_threads: int, seed: int) -> None:
        self.out_dir = Path(out_dir)  # created by run(): a run refused before leaves no empty folder
        self.on_progress = on_progress
        self._stop = threading.Event()
        if num_threads > 0:
            torch.set_num_threads(num_threads)
        seed_everything(seed)
        self.step = 0
        self.best_eval: float | None = None
        self.best_eval_step: int | None = None
        # The open log interval's running sums and step count: checkpointed, so a resumed run's
        # metric rows equal an uninterrupted run's (timings aside).
        self._log_sums: MetricSums = {}
        self._log_count = 0
        self._start_clock()

    def request_stop(self) -> None:
        self._stop.set()

    # --- the run -----------------------------------------------------------------------------------
    def run(self) -> TrainResult:
        with hold_run_dir(self.out_dir):
            return self._run()

    def _run(self) -> TrainResult:
        resumed = self.checkpoint_path.exists()
        if resumed:
            self.load_checkpoint()
            done = finished_run(self.out_dir, self.step, self.config.total_steps)
            if done is not None:
                return done
        logger = MetricsLogger(self.out_dir, resume_step=self.step if resumed else None)
        self._dump_config()
        policy_path = None
        try:
            final = self._train(logger, resumed)
            finished = self.step >= self.config.total_steps
            if finished:
                final, policy_path = self._finish(logger, final)
            if finished or self.checkpoint_on_stop:
                self.save_checkpoint()
        finally:
            self._close(logger)
        result = TrainResult(self.out_dir, self.step, finished, final, self.best_eval, policy_path)
        if finished:
            self._write_summary(result)
        return result

    def _train(self, logger: MetricsLogger, resumed: bool) -> dict[str, float]:
        """Train until the budget is spent or a stop is requested; the last metric row."""
        raise NotImplementedError

    def _finish(self, logger: MetricsLogger, final: dict[str, float]) -> tuple[dict[str, float], Path]:
        """A finished budget: the final evaluation (unless the last step evaluated), policy.pt2 and the
        trainer's other final files; the final metrics and the policy's path."""
        self._before_final_evaluation()
        interval = self.config.eval_interval
        evaluated = interval and self.step % interval == 0
        metrics = self._evaluate() if self._evaluates_at_end and not evaluated else {}
        if metrics:
            logger.log(self.step, metrics)
            final = {**final, **metrics}
        policy_path = self.export(self.out_dir / "policy.pt2")
        self._write_final_files(logger)
        return final, policy_path

    def _before_final_evaluation(self) -> None:
        pass

    @property
    def _evaluates_at_end(self) -> bool:
        return True

    def _write_final_files(self, logger: MetricsLogger) -> None:
        pass

    def _close(self, logger: MetricsLogger) -> None:
        logger.close()

    # --- the log interval --------------------------------------------------------------------------
    def _start_clock(self) -> None:
        self._interval_start, self._timed = time.perf_counter(), 0  # steps_per_s: the steps this process timed

    def _stepped(self, bar: Any) -> None:
        self.step += 1
        self._timed += 1
        bar.update(1)

    def _accumulate(self, metrics: Metrics) -> None:
        add_metrics(self._log_sums, metrics)
        self._log_count += 1

    def _log_interval(self, logger: MetricsLogger, bar: Any, evaluate_now: bool) -> dict[str, float]:
        """The open interval's metric row (evaluated too, if `evaluate_now`), logged and shown; the next
        interval starts."""
        elapsed = time.perf_counter() - self._interval_start
        row = interval_means(self._log_sums, self._log_count)
        self._interval_metrics(row, self._timed / max(elapsed, 1e-9))
        if evaluate_now:
            row.update(self._evaluate())
        logger.log(self.step, row)
        if self.on_progress is not None:
            self.on_progress({"step": self.step, **self._progress_fields(), **row})
        bar.set_postfix({k.split("/")[-1]: format(v, self.postfix_format) for k, v in row.items()
                         if self.postfix_metric in k})
        self._new_interval()
        return row

    def _interval_metrics(self, row: dict[str, float], steps_per_s: float) -> None:
        """Add to `row` (the interval's means) what else the trainer logs, charts/steps_per_s among them."""
        raise NotImplementedError

    def _progress_fields(self) -> dict[str, Any]:
        return {}

    def _new_interval(self) -> None:
        self._log_sums, self._log_count = {}, 0
        self._start_clock()

    # --- evaluation and the policy ------------------------------------------------------------------
    @property
    def eval_metric(self) -> str:
        return "eval/return_mean"

    def _evaluate(self) -> dict[str, float]:
        """Evaluate the current policy; a new best score exports it as policy_best.pt2."""
        metrics = self._run_evaluation()
        if not metrics:
            return metrics
        self._evaluated(metrics)
        score = metrics.get(self.eval_metric)
        if score is not None and (self.best_eval is None or score > self.best_eval):
            self.best_eval, self.best_eval_step = float(score), self.step
            self.export(self.out_dir / "policy_best.pt2")
        return metrics

    def _run_evaluation(self) -> dict[str, float]:
        """The evaluation's metrics; {} when the run has no evaluation."""
        raise NotImplementedError

    def _evaluated(self, metrics: dict[str, float]) -> None:
        pass

    def export(self, path: Path) -> Path:
        raise NotImplementedError

    def policy_fn(self) -> Callable[[np.ndarray], np.ndarray]:
        raise NotImplementedError

    # --- config and checkpoints ---------------------------------------------------------------------
    def config_dict(self) -> dict[str, Any]:
        raise NotImplementedError

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def _dump_config(self) -> None:
        text = yaml.safe_dump(self.config_dict(), sort_keys=False)
        atomic_write_text(self.out_dir / "config.yaml", text)

    def _best_state(self) -> dict[str, Any]:
        """The checkpoint entries of the best evaluation so far."""
        return {"best_eval": self.best_eval, "best_eval_step": self.best_eval_step}

    def _interval_state(self) -> dict[str, Any]:
        """The checkpoint entries of the open log interval."""
        return {"log_sums": host_sums(self._log_sums), "log_count": self._log_count}

    def _checkpoint_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def save_checkpoint(self) -> Path:
        state = self._checkpoint_state()
        write_checkpoint(state, self.checkpoint_path)
        self._checkpoint_written(state)
        self._dump_config()
        return self.checkpoint_path

    def _checkpoint_written(self, state: dict[str, Any]) -> None:
        pass

    def load_checkpoint(self, path: str | os.PathLike | None = None) -> None:
        """Resume from `path` (default: checkpoint.pt); refused (`resume_error`) for another run's."""
        path = self.checkpoint_path if path is None else Path(path)
        state = read_checkpoint(path, self.config.device)
        self._check_format(path, state)
        saved, current = state["config"], self.config_dict()
        section = self.config_section
        # a setting added since the checkpoint was written counts at its default (what the run did)
        diffs = changed_settings(with_added_defaults(saved[section], type(self.config)), current[section],
                                 self.resumable_differences)
        diffs += self._budget_differences(saved)
        if with_added_defaults(saved["algo"], type(self.algo_config)) != current["algo"]:
            diffs.append("algo settings")
        diffs += self._data_differences(path, saved, current)
        if diffs:
            raise self.resume_error(f"{path} belongs to a run with different {', '.join(diffs)}; resume with the "
                                    "same settings, or use a new output directory")
        self.algo.load_state_dict(state["algo"])
        torch.set_rng_state(state["torch_rng"])
        self.step = int(state["step"])
        self.best_eval, self.best_eval_step = state["best_eval"], state.get("best_eval_step")
        # Checkpoints written before these keys: the interval restarts (rows then differ in that interval only).
        self._log_sums = {str(k): float(v) for k, v in state.get("log_sums", {}).items()}
        self._log_count = int(state.get("log_count", 0))
        self._restore(state)

    def _check_format(self, path: Path, state: dict[str, Any]) -> None:
        """Refuse a file that is not this trainer's checkpoint."""
        raise NotImplementedError

    def _budget_differences(self, saved: dict[str, Any]) -> list[str]:
        return []

    def _data_differences(self, path: Path, saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
        """What else than settings the saved run differs in (its data, its environment)."""
        raise NotImplementedError

    def _restore(self, state: dict[str, Any]) -> None:
        """Restore the trainer's own state (after the algorithm, torch's RNG, the step, the best
        evaluation and the open log interval)."""
        raise NotImplementedError

    # --- a finished run -----------------------------------------------------------------------------
    def _write_summary(self, result: TrainResult) -> None:
        text = json.dumps(self._summary(result), indent=2)
        atomic_write_text(self.out_dir / "summary.json", text)
        self._plot_learning_curve()

    def _summary(self, result: TrainResult) -> dict[str, Any]:
        raise NotImplementedError

    def _plot_learning_curve(self) -> None:
        raise NotImplementedError
