"""The policy node's dynamics monitor: score each transition it served, keep a running mean, set a level.

Why: the Q-network's trunk carries a next-state head, so after each step the node can compare what the
training data predicts for (s, a) with the s' the robot then reports. The per-step score comes from
the monitor file (fdq_core.monitor, normalised so its held-out quantiles are in its calibration);
this module only turns that stream into a level: the mean over the last `window` scores against two
calibrated quantiles (WARN, ERROR), and a latch after `stop_after` consecutive ERROR steps. No rclpy
here: the node publishes what `observe` returns.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

MONITOR_FILE = "monitor.pt2"  # the monitor's file name beside policy.pt2
LEVELS = ("OK", "WARN", "ERROR")  # index = DiagnosticStatus level byte and the score topic's z


class DynamicsMonitor(Protocol):
    """What the node needs of a monitor (fdq_core.monitor.LoadedMonitor, or a test's stub)."""

    calibration: dict[str, Any]

    def score(self, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> float: ...


def resolve_monitor_path(value: str, policy_path: str | Path) -> Path | None:
    """The `monitor` parameter as a file: "" off, "auto" monitor.pt2 beside the policy if it exists."""
    if not value:
        return None
    if value == "auto":
        beside = Path(policy_path).parent / MONITOR_FILE
        return beside if beside.is_file() else None
    path = Path(value)
    if not path.is_file():
        raise FileNotFoundError(f"monitor file {path} does not exist -> set `monitor` to the monitor.pt2 "
                                "exported with the policy, \"auto\" for the one beside it, or \"\" for none")
    return path


def load_monitor(path: Path, obs_dim: int, act_dim: int, feature_names: list[str] | None = None) -> DynamicsMonitor:
    """The monitor file at `path`, checked against the policy it is to watch: a monitor of another
    observation or action (16-D beside a 19-D policy) is refused at start, not at the first transition
    it scores. Imports the loader only when a file is named (the node runs without it otherwise)."""
    from fdq_core.monitor import LoadedMonitor

    monitor = LoadedMonitor(path)
    problems = []
    if (monitor.obs_dim, monitor.act_dim) != (obs_dim, act_dim):
        problems.append(f"it scores {monitor.obs_dim}-D observations and {monitor.act_dim}-D commands, the policy "
                        f"serves {obs_dim}-D and {act_dim}-D")
    names = monitor.metadata.get("feature_names")
    if not problems and feature_names is not None and names is not None and list(names) != list(feature_names):
        problems.append("its feature names differ from the policy's")
    if problems:
        raise ValueError(f"monitor {path} does not fit the policy: {'; '.join(problems)} -> use the monitor.pt2 of "
                         "the same run as the policy")
    return monitor


def calibrated_threshold(calibration: dict[str, Any], quantile: float) -> float:
    """The score at `quantile` of the held-out transitions; the key may be written "0.99" or "0.990"."""
    quantiles = calibration.get("quantiles") or {}
    for key, value in quantiles.items():
        if math.isclose(float(key), quantile, rel_tol=0, abs_tol=1e-9):
            return float(value)
    raise ValueError(f"the monitor's calibration has no {quantile:g} quantile -> set monitor_warn_quantile "
                     f"and monitor_error_quantile to some of {sorted(float(k) for k in quantiles)}")


@dataclass
class MonitorStep:
    """One scored transition: what the score topic carries and whether the node must stop now."""

    score: float
    mean: float
    level: int
    tripped: bool  # this step latched the stop (stop_after consecutive ERROR steps)


class TransitionMonitor:
    """(obs, action) remembered at each command; the next observation closes the transition and scores it."""

    def __init__(self, monitor: DynamicsMonitor, window: int, warn_quantile: float, error_quantile: float,
                 stop_after: int = 0, source: str = "", warn_score: float = 0.0, error_score: float = 0.0) -> None:
        """`warn_score` / `error_score` > 0: that threshold as given (e.g. one measured on nominal
        deployment episodes, fdq-monitor-study) instead of the calibration's quantile."""
        if window < 1 or stop_after < 0 or not 0 < warn_quantile < error_quantile < 1:
            raise ValueError("monitor_window must be >= 1, monitor_stop_after >= 0 and "
                             "0 < monitor_warn_quantile < monitor_error_quantile < 1")
        if not (warn_score >= 0 and error_score >= 0):  # also refuses NaN
            raise ValueError("monitor_warn_score and monitor_error_score must be >= 0 (0: the calibration quantile)")
        self.monitor = monitor
        self.source = source
        self.warn = warn_score if warn_score > 0 else calibrated_threshold(monitor.calibration, warn_quantile)
        self.error = error_score if error_score > 0 else calibrated_threshold(monitor.calibration, error_quantile)
        self.threshold_sources = ("given" if warn_score > 0 else f"{warn_quantile:g} quantile",
                                  "given" if error_score > 0 else f"{error_quantile:g} quantile")
        if not self.warn <= self.error and not (warn_score or error_score):
            raise ValueError(f"the monitor's calibration is not increasing ({warn_quantile:g} quantile "
                             f"{self.warn:g} > {error_quantile:g} quantile {self.error:g})")
        if not self.warn <= self.error:
            raise ValueError(f"the WARN threshold {self.warn:g} ({self.threshold_sources[0]}) is above the ERROR "
                             f"threshold {self.error:g} ({self.threshold_sources[1]}): set monitor_warn_score "
                             "and monitor_error_score so that WARN <= ERROR")
        self.quantiles = (warn_quantile, error_quantile)
        self.window = window
        self.stop_after = stop_after
        self._scores: deque[float] = deque(maxlen=window)
        self._pending: tuple[np.ndarray, np.ndarray] | None = None
        self.last = MonitorStep(float("nan"), float("nan"), 0, False)
        self.consecutive_errors = 0
        self.stopped = False
        self.counts = {"scored": 0, "warn_steps": 0, "error_steps": 0, "nonfinite_scores": 0}

    def sent(self, obs: np.ndarray, action: np.ndarray) -> None:
        """The node acted on obs with action (copied: the node reuses its buffers)."""
        self._pending = (np.array(obs, dtype=np.float32), np.array(action, dtype=np.float32))

    def interrupt(self) -> None:
        """No command went out, or observations went stale: the next observation does not follow one step."""
        self._pending = None

    def observe(self, next_obs: np.ndarray) -> MonitorStep | None:
        """Score the pending transition against next_obs; None when there is none to score."""
        if self._pending is None:
            return None
        obs, action = self._pending
        self._pending = None
        score = float(self.monitor.score(obs, action, np.asarray(next_obs, dtype=np.float32)))
        if not math.isfinite(score):  # counted, kept out of the mean: one bad step must not poison the window
            self.counts["nonfinite_scores"] += 1
            return None
        self._scores.append(score)
        mean = sum(self._scores) / len(self._scores)
        level = 2 if mean > self.error else 1 if mean > self.warn else 0
        self.counts["scored"] += 1
        if level:
            self.counts["warn_steps" if level == 1 else "error_steps"] += 1
        self.consecutive_errors = self.consecutive_errors + 1 if level == 2 else 0
        tripped = (not self.stopped and self.stop_after > 0 and self.consecutive_errors >= self.stop_after)
        self.stopped = self.stopped or tripped
        self.last = MonitorStep(score, mean, level, tripped)
        return self.last

    def diagnostics(self) -> dict[str, Any]:
        """Key-values of the node's "fdq dynamics monitor" status."""
        return {"level": LEVELS[self.last.level], "score": self.last.score, "running_mean": self.last.mean,
                "window": self.window, "warn_threshold": self.warn, "error_threshold": self.error,
                "warn_quantile": self.quantiles[0], "error_quantile": self.quantiles[1],
                "warn_from": self.threshold_sources[0], "error_from": self.threshold_sources[1],
                "consecutive_error_steps": self.consecutive_errors, "stop_after": self.stop_after,
                "stopped": self.stopped, "monitor": self.source,
                "score_definition": str(self.monitor.calibration.get("score", "")), **self.counts}
