"""Does the dynamics monitor notice a changed world? Nominal and perturbed episodes of one trained
policy in the sim, scored per step by the monitor and by two simple baselines, per perturbation:
AUROC, detection rate and delay at a fixed false-alarm rate, and the success rate under it.

    fdq-monitor-study --run runs/lift_bcq --dataset data/lift.hdf5 --task lift --episodes 30 \
        --out runs/monitor

Every condition runs the same seeded episodes (evaluation seed, never a training seed), so a
perturbed episode starts where its nominal twin did. Per step, each detector scores what a deployed
node sees (the observation it acted on, the command it sent, the next observation):

- dynamics monitor: the run's monitor.pt2 (fdq_core.monitor; docs/monitor.md);
- twin-critic gap: |Q1 - Q2|, the disagreement of the run's twin critics at (s, a) (std over an
  ensemble of more);
- Mahalanobis: squared distance of s to the training observations (mean, covariance), per dimension.

Per episode, each detector's statistic is the largest running mean over `window` steps (the policy
node's statistic) over the whole episode, and over its first `early_steps` only (episodes that fail
run longer than those that succeed, and a longer episode has more chances for a high window: the
early statistic and the AUROC of episode length itself say how much of a result is that). A
threshold at the (1 - false_alarm_rate) quantile of the nominal episodes' statistics gives the
detection rate and the delay (steps from the episode's start to the first crossing). Conditions are
cached under `out`/scores, so a rerun only runs what is missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.atomic import atomic_path, atomic_write_text
from fdq_core.config_cli import add_config_arguments, config_from_args
from fdq_core.errors import FdqError, run_tool
from fdq_core.metrics import wilson_interval
from fdq_core.shutdown import interrupt_on_signals

SCORES_DIR = "scores"
DETECTORS = ("dynamics monitor", "twin-critic gap", "Mahalanobis")  # the gap: |Q1 - Q2|


@dataclass
class MonitorStudyConfig:
    """One detection study (`fdq-monitor-study`); the fields are its flags."""

    run: str = ""  # training run directory: checkpoint.pt, policy.pt2 and monitor.pt2
    dataset: str = ""  # the dataset the run trained on (the Mahalanobis baseline's mean and covariance)
    task: str = "lift"  # task spec the sim runs (name or YAML path)
    # comma-separated perturbations, `name` (its default size) or `name=value`
    # (fdq_ros.sim.perturbations: mass, friction, gain, command_noise, sensor_offset); nominal always runs
    perturbations: str = "mass,friction,gain,command_noise,sensor_offset"
    episodes: int = 30  # episodes per condition, the same seeded episodes in each
    eval_seed: int = 1000  # evaluation seed (never a training seed)
    horizon: int = 0  # steps before an episode is cut (0: the task spec's horizon)
    window: int = 10  # steps in the running mean (the policy node's monitor_window)
    early_steps: int = 50  # the early statistic looks at the first this many steps of an episode
    false_alarm_rate: float = 0.05  # share of nominal episodes allowed above a detector's threshold
    bootstrap: int = 1000  # resamples of the AUROC's 95% interval
    out: str = "runs/monitor"  # where the table, plot and score cache go (results/monitor holds the shipped study)


class MonitorStudyError(FdqError, ValueError):
    """A study that cannot run as asked (missing files, bad settings)."""


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def running_mean(scores: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last `window` scores at each step (fewer at the start), as the node keeps it."""
    c = np.concatenate([[0.0], np.cumsum(np.asarray(scores, dtype=np.float64))])
    t = np.arange(1, len(scores) + 1)
    lo = np.maximum(0, t - window)
    return (c[t] - c[lo]) / (t - lo)


def auroc(positive: Sequence[float] | np.ndarray, negative: Sequence[float] | np.ndarray) -> float:
    """P(a perturbed episode's statistic > a nominal one's), ties counted half (Mann-Whitney U)."""
    from scipy.stats import mannwhitneyu

    pos, neg = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    return float(mannwhitneyu(pos, neg, alternative="two-sided").statistic / (len(pos) * len(neg)))


def auroc_interval(positive: Sequence[float] | np.ndarray, negative: Sequence[float] | np.ndarray, resamples: int,
                   seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the AUROC, episodes resampled within each group."""
    rng = np.random.default_rng(seed)
    pos, neg = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    values = [auroc(rng.choice(pos, len(pos)), rng.choice(neg, len(neg))) for _ in range(resamples)]
    lo, hi = np.percentile(values, [2.5, 97.5])
    return float(lo), float(hi)


def episode_statistics(per_step: list[np.ndarray], window: int, early_steps: int) -> dict[str, np.ndarray]:
    """Per episode: the largest running mean over the episode and over its first `early_steps` steps."""
    means = [running_mean(s, window) for s in per_step]
    return {"whole": np.array([m.max() for m in means]),
            "early": np.array([m[:early_steps].max() for m in means])}


def first_crossing(per_step: np.ndarray, window: int, threshold: float) -> int | None:
    """Steps from the episode's start until the running mean first exceeds `threshold` (None: never)."""
    above = np.nonzero(running_mean(per_step, window) > threshold)[0]
    return int(above[0]) + 1 if len(above) else None


# --------------------------------------------------------------------------------------------
# Rollouts and per-step scores
# --------------------------------------------------------------------------------------------


class Detectors:
    """The three per-step scores of a run's transitions."""

    def __init__(self, run: Path, dataset: str, obs_dim: int) -> None:
        import torch

        from fdq_core.data.formats import read_dataset
        from fdq_core.monitor import LoadedMonitor
        from fdq_core.training import load_run

        self.torch = torch
        self.monitor = LoadedMonitor(run / "monitor.pt2")
        self.algo, self.normalizer, _ = load_run(run)
        data, _note = read_dataset(dataset)
        if data.obs_dim != obs_dim:
            raise MonitorStudyError(f"--dataset {dataset} has {data.obs_dim} observations, the run's policy "
                                    f"{obs_dim}: give the dataset the run trained on")
        obs = data.observations.astype(np.float64)
        self.mean = obs.mean(0)
        cov = np.cov(obs, rowvar=False)
        cov += np.eye(obs_dim) * 1e-6 * np.trace(cov) / obs_dim  # constant features: a ridge keeps it invertible
        self.precision = np.linalg.inv(cov)

    def score(self, obs: np.ndarray, actions: np.ndarray) -> dict[str, np.ndarray]:
        """obs (T + 1, d): the episode's observations; actions (T, a): the commands sent."""
        torch = self.torch
        s, s_next = obs[:-1], obs[1:]
        with torch.inference_mode():
            q = self.algo.critic(torch.as_tensor(self.normalizer(s)), torch.as_tensor(actions, dtype=torch.float32))
        q = q.reshape(q.shape[0], -1).double().numpy()
        disagreement = np.abs(q[0] - q[1]) if q.shape[0] == 2 else q.std(0)
        centred = s.astype(np.float64) - self.mean
        mahalanobis = np.einsum("ti,ij,tj->t", centred, self.precision, centred) / s.shape[1]
        return {"dynamics monitor": self.monitor.scores(s, actions, s_next), "twin-critic gap": disagreement,
                "Mahalanobis": mahalanobis}


def run_condition(policy_fn: Callable[[np.ndarray], np.ndarray], spec: Any, perturbation: Any,
                  config: MonitorStudyConfig) -> list[dict[str, Any]]:
    """`episodes` seeded episodes under `perturbation` on a fresh simulator (a model change must not
    carry into another condition): per episode its observations, commands and outcome."""
    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.sim.rollout import evaluate_policy_fn

    record: dict[int, dict[str, list]] = {}

    def on_step(episode: int, obs: np.ndarray, action: np.ndarray | None) -> None:
        rec = record.setdefault(episode, {"obs": [], "actions": []})
        rec["obs"].append(np.array(obs, np.float32))
        if action is not None:
            rec["actions"].append(np.array(action, np.float32))

    arm = RobosuiteArm(spec, horizon=config.horizon or None, seed=config.eval_seed)
    try:
        out = evaluate_policy_fn(policy_fn, spec, config.episodes, config.eval_seed, arm=arm,
                                 perturbation=perturbation, on_step=on_step)
    finally:
        arm.close()
    episodes = []
    for e in out["per_episode"]:
        rec = record[e["episode"]]
        episodes.append({"episode": e["episode"], "success": bool(e["success"]), "length": int(e["length"]),
                         "obs": np.stack(rec["obs"]), "actions": np.stack(rec["actions"])})
    return episodes


def _cache_key(config: MonitorStudyConfig, perturbation: Any) -> dict[str, Any]:
    return {"run": str(Path(config.run).resolve()), "task": config.task, "episodes": config.episodes,
            "eval_seed": config.eval_seed, "horizon": config.horizon, "perturbation": perturbation.describe()}


def condition_scores(config: MonitorStudyConfig, perturbation: Any, detectors: Detectors, policy_fn: Callable,
                     spec: Any) -> dict[str, Any]:
    """The condition's per-step scores and outcomes, from the cache when it was run with these settings."""
    path = Path(config.out) / SCORES_DIR / f"{perturbation.name}.npz"
    key = _cache_key(config, perturbation)
    if path.is_file():
        with np.load(path) as f:
            if json.loads(str(f["key"])) == key:
                return _unpack(f)
    episodes = run_condition(policy_fn, spec, perturbation, config)
    per_step = [detectors.score(e["obs"], e["actions"]) for e in episodes]
    arrays = {"key": np.array(json.dumps(key)), "success": np.array([e["success"] for e in episodes]),
              "length": np.array([e["length"] for e in episodes]),
              "steps": np.array([len(e["actions"]) for e in episodes])}
    for i, name in enumerate(DETECTORS):
        arrays[f"detector{i}"] = np.concatenate([p[name] for p in per_step]).astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".tmp.npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    with np.load(path) as f:
        return _unpack(f)


def _unpack(f: Any) -> dict[str, Any]:
    bounds = np.concatenate([[0], np.cumsum(f["steps"])])
    return {"success": f["success"].astype(bool), "length": f["length"].astype(int),
            "scores": {name: [f[f"detector{i}"][a:b].astype(np.float64) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
                       for i, name in enumerate(DETECTORS)}}


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------


def analyse(conditions: dict[str, dict[str, Any]], labels: dict[str, str], calibration: dict[str, Any],
            config: MonitorStudyConfig) -> dict[str, Any]:
    nominal = conditions["nominal"]
    outcome = []
    for name, c in conditions.items():
        k, n = int(c["success"].sum()), len(c["success"])
        lo, hi = wilson_interval(k, n)
        outcome.append({"condition": labels[name], "successes": k, "episodes": n, "wilson95": [lo, hi],
                        "length_mean": float(c["length"].mean())})
    from fdq_ros.nodes.monitoring import calibrated_threshold

    warn, error = calibrated_threshold(calibration, 0.99), calibrated_threshold(calibration, 0.999)
    node = []
    for name, c in conditions.items():
        stat = episode_statistics(c["scores"]["dynamics monitor"], config.window, config.early_steps)["whole"]
        node.append({"condition": labels[name], "warn_episodes": float(np.mean(stat > warn)),
                     "error_episodes": float(np.mean(stat > error))})
    detection = []
    for name, c in conditions.items():
        if name == "nominal":
            continue
        row: dict[str, Any] = {"condition": labels[name],
                               "length_auroc": auroc(c["length"], nominal["length"])}
        for det in DETECTORS:
            stats_p = episode_statistics(c["scores"][det], config.window, config.early_steps)
            stats_n = episode_statistics(nominal["scores"][det], config.window, config.early_steps)
            threshold = float(np.quantile(stats_n["whole"], 1.0 - config.false_alarm_rate))
            crossings = [first_crossing(s, config.window, threshold) for s in c["scores"][det]]
            detected = np.array([x is not None for x in crossings])
            failed = ~c["success"]
            row[det] = {
                "auroc": auroc(stats_p["whole"], stats_n["whole"]),
                "auroc95": auroc_interval(stats_p["whole"], stats_n["whole"], config.bootstrap),
                "auroc_early": auroc(stats_p["early"], stats_n["early"]),
                "threshold": threshold,
                "nominal_false_alarms": float(np.mean(stats_n["whole"] > threshold)),
                "detected": float(detected.mean()),
                "detected_failed": float(detected[failed].mean()) if failed.any() else None,
                "detected_succeeded": float(detected[~failed].mean()) if (~failed).any() else None,
                "delay_median": float(np.median([x for x in crossings if x is not None])) if detected.any() else None,
            }
        detection.append(row)
    return {"outcome": outcome, "node_levels": node, "detection": detection,
            "thresholds": {"warn_q0.99": warn, "error_q0.999": error}}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def markdown(report: dict[str, Any], config: MonitorStudyConfig) -> str:
    lines = ["| condition | success | 95% Wilson | mean length |", "|---|---|---|---|"]
    for r in report["outcome"]:
        lines.append(f"| {r['condition']} | {r['successes']}/{r['episodes']} | "
                     f"[{100 * r['wilson95'][0]:.0f}, {100 * r['wilson95'][1]:.0f}]% | {r['length_mean']:.0f} |")
    lines += ["", f"Per perturbation and detector: AUROC of the per-episode statistic (largest {config.window}-step "
              f"running mean) against the nominal episodes, whole episode [95% bootstrap] and first "
              f"{config.early_steps} steps; at a threshold with {100 * config.false_alarm_rate:g}% false alarms on "
              "nominal episodes: share of perturbed episodes detected (all / failed / succeeded) and the median "
              "delay in steps (threshold: that score, in the detector's units; for the monitor it is what "
              "the policy node's monitor_error_score takes). `length` is the AUROC of episode length alone.", "",
              "| perturbation | detector | AUROC | [95%] | AUROC early | threshold | detected | failed | succeeded "
              "| delay |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row in report["detection"]:
        for det in DETECTORS:
            d = row[det]
            delay = "-" if d["delay_median"] is None else f"{d['delay_median']:.0f}"
            lines.append(f"| {row['condition']} | {det} | {d['auroc']:.2f} | [{d['auroc95'][0]:.2f}, "
                         f"{d['auroc95'][1]:.2f}] | {d['auroc_early']:.2f} | {d['threshold']:.3g} | "
                         f"{_pct(d['detected'])} | "
                         f"{_pct(d['detected_failed'])} | {_pct(d['detected_succeeded'])} | {delay} |")
        lines.append(f"| {row['condition']} | length | {row['length_auroc']:.2f} | | | | | | | |")
    t = report["thresholds"]
    lines += ["", f"The policy node's calibrated levels (running mean of {config.window} monitor scores against the "
              f"held-out 0.99 quantile {t['warn_q0.99']:.4g}, WARN, and 0.999 quantile {t['error_q0.999']:.4g}, "
              "ERROR): share of episodes that reach each.", "",
              "| condition | WARN reached | ERROR reached |", "|---|---|---|"]
    for r in report["node_levels"]:
        lines.append(f"| {r['condition']} | {_pct(r['warn_episodes'])} | {_pct(r['error_episodes'])} |")
    return "\n".join(lines) + "\n"


def plot(conditions: dict[str, dict[str, Any]], labels: dict[str, str], thresholds: dict[str, float],
         config: MonitorStudyConfig, out: Path) -> Path:
    """Per perturbation: the monitor's running mean over one episode, nominal and perturbed (episode 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fdq_core.plots import save_figure

    names = [n for n in conditions if n != "nominal"]
    fig, axes = plt.subplots(1, len(names), figsize=(3.4 * len(names), 3.0), sharey=True, squeeze=False)
    nominal = running_mean(conditions["nominal"]["scores"]["dynamics monitor"][0], config.window)
    for ax, name in zip(axes[0], names, strict=True):
        perturbed = running_mean(conditions[name]["scores"]["dynamics monitor"][0], config.window)
        ax.plot(nominal, label="nominal", color="tab:blue")
        ax.plot(perturbed, label=labels[name], color="tab:red")
        ax.axhline(thresholds["warn_q0.99"], color="orange", ls="--", lw=0.8, label="WARN (q0.99)")
        ax.axhline(thresholds["error_q0.999"], color="black", ls="--", lw=0.8, label="ERROR (q0.999)")
        if "nominal_far" in thresholds:
            ax.axhline(thresholds["nominal_far"], color="tab:green", ls=":", lw=1.0,
                       label=f"{100 * config.false_alarm_rate:g}% of nominal episodes")
        ax.set_yscale("log")
        ax.set_title(labels[name], fontsize=9)
        ax.set_xlabel("step")
        ax.legend(fontsize=6)
    axes[0][0].set_ylabel(f"monitor score, {config.window}-step mean")
    fig.tight_layout()
    return save_figure(fig, out)


def study(config: MonitorStudyConfig) -> dict[str, Any]:
    from fdq_core.inference import LoadedPolicy
    from fdq_ros.sim.perturbations import Perturbation, parse_perturbations
    from fdq_ros.spec.task_spec import load_task_spec

    run = Path(config.run)
    for name in ("checkpoint.pt", "policy.pt2", "monitor.pt2"):
        if not (run / name).is_file():
            raise MonitorStudyError(f"--run {run}: no {name} there -> give a training run's output directory "
                                    "(trained with the monitor on; fdq_core.training.write_run_monitor adds one)")
    if not Path(config.dataset).is_file():
        raise MonitorStudyError(f"--dataset {config.dataset!r}: no such file -> give the dataset the run trained on")
    if config.episodes < 2 or config.window < 1 or config.early_steps < 1 or not 0 < config.false_alarm_rate < 1:
        raise MonitorStudyError("--episodes >= 2, --window >= 1, --early-steps >= 1 and 0 < --false-alarm-rate < 1")
    spec = load_task_spec(config.task)
    perturbations = [Perturbation(), *parse_perturbations(config.perturbations.split(","), spec)]
    policy = LoadedPolicy(run / "policy.pt2", num_threads=1)
    if (policy.obs_dim, policy.act_dim) != (spec.obs_dim, spec.act_dim):
        raise MonitorStudyError(f"--run {run}: the policy takes {policy.obs_dim} observations and gives "
                                f"{policy.act_dim} commands, task {spec.name} {spec.obs_dim} and {spec.act_dim}")

    def act(obs: np.ndarray) -> np.ndarray:
        policy.obs[:] = obs
        return policy.infer().copy()

    detectors = Detectors(run, config.dataset, spec.obs_dim)
    conditions, labels = {}, {}
    for p in perturbations:
        print(f"fdq-monitor-study: {p.describe()}", flush=True)
        conditions[p.name], labels[p.name] = condition_scores(config, p, detectors, act, spec), p.describe()
    report = analyse(conditions, labels, detectors.monitor.calibration, config)
    report["config"] = asdict(config)
    report["policy"] = {"run": str(run), "monitor_calibrated_on": detectors.monitor.calibration.get("calibrated_on")}
    out = Path(config.out)
    atomic_write_text(out / "detection.json", json.dumps(report, indent=1) + "\n")
    atomic_write_text(out / "detection.md", markdown(report, config))
    lines = dict(report["thresholds"])
    if report["detection"]:  # the same nominal episodes set it for every perturbation
        lines["nominal_far"] = report["detection"][0]["dynamics monitor"]["threshold"]
    plot(conditions, labels, lines, config, out / "score_over_time.png")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fdq-monitor-study", description=__doc__.split("\n\n")[0])
    add_config_arguments(parser, MonitorStudyConfig)
    args = parser.parse_args(argv)

    def body() -> int:
        config = config_from_args(MonitorStudyConfig, args)
        with interrupt_on_signals():
            study(config)
        print((Path(config.out) / "detection.md").read_text())
        return 0

    # every file is written atomically: finished conditions stay cached
    return run_tool("fdq-monitor-study", body, "finished conditions kept in the score cache")


if __name__ == "__main__":
    sys.exit(main())
