"""The study's report (`fdq-study report`): finished runs aggregated per cell (mean, spread, paired
differences of pretrained minus vanilla), the Markdown tables, the trunk-rank table and the paper's
figures (by rate, by algorithm, curves)."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fdq_core.algos import algorithm_class
from fdq_core.atomic import atomic_write_text
from fdq_core.cli import rank_table
from fdq_core.plots import save_figure
from fdq_core.sweep import Cell, cell_dir, load_results
from fdq_experiments.study_scores import (
    LEGACY_SCORE,
    SCORES,
    best_score,
    curve_scores,
    final_score,
    row_key,
    run_key,
    score_of,
    shown,
    task_of,
)


def aggregate(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and std over seeds per (task, condition, algo, pretrain_rate, fraction)."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        groups[run_key(r)].append(r)
    rows = []
    for (task, condition, algo, rate, fraction), rs in sorted(groups.items()):
        best = np.array([best_score(r) for r in rs], dtype=float)
        final = np.array([final_score(r) for r in rs], dtype=float)
        rows.append({
            "task": task, "condition": condition, "algo": algo, "pretrain_rate": rate, "fraction": fraction, "score": score_of(rs[0]),
            "seeds": len(rs), "best_mean": float(best.mean()), "best_std": float(best.std()),
            "final_mean": float(final.mean()), "final_std": float(final.std()),
            "transitions": rs[0]["transitions"], "total_steps": rs[0]["total_steps"],
            "eval_episodes": rs[0]["eval_episodes"],
        })
    return rows


def paired_interval(diffs: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """A paired t-interval over seeds for the mean of `diffs` (each seed's pretrained minus vanilla),
    its verdict (better: the interval above 0; worse: below; else not resolved) and, where not
    resolved, the seeds at which an interval of the same spread around the same mean would exclude 0
    (None: no difference to resolve, or more than 100)."""
    from scipy import stats

    d = np.asarray(diffs, dtype=float)
    n, mean = len(d), float(d.mean())
    if n < 2:
        return {"ci_low": None, "ci_high": None, "verdict": "not resolved", "seeds_to_resolve": None}
    sd = float(d.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / np.sqrt(n)
    verdict = "better" if mean - half > 0 else "worse" if mean + half < 0 else "not resolved"
    needed = None
    if verdict == "not resolved" and mean != 0:
        needed = next((m for m in range(n + 1, 101)
                       if float(stats.t.ppf(0.5 + level / 2, m - 1)) * sd / np.sqrt(m) < abs(mean)), None)
    return {"ci_low": mean - half, "ci_high": mean + half, "verdict": verdict, "seeds_to_resolve": needed}


def _paired_rows(groups: dict[tuple, list[float]], scores: dict[tuple, str]) -> list[dict[str, Any]]:
    return [{"task": t, "condition": c, "algo": a, "pretrain_rate": r, "fraction": f, "score": scores[(t, c)],
             "seeds": len(d), "diff_mean": float(np.mean(d)), "diff_std": float(np.std(d)), "diffs": d,
             "pretrained_better": sum(x > 0 for x in d), "vanilla_better": sum(x < 0 for x in d), **paired_interval(d)}
            for (t, c, a, r, f), d in sorted(groups.items())]


def paired_differences(results: Sequence[dict[str, Any]], against_full: bool = False) -> list[dict[str, Any]]:
    """Pretrained minus vanilla final score, paired by seed (the same seed draws the same dataset
    fraction and evaluation episodes), per (task, condition, algo, pretraining rate, fraction).
    `against_full`: each pretrained fraction below the largest against vanilla on the largest fraction
    of the same seed, the paper's data-efficiency claim ("10% with pretraining beats vanilla on 100%")."""
    final = {(*run_key(r), r["cell"]["seed"]): final_score(r) for r in results}
    scores = {(task_of(r), r["cell"]["condition"]): score_of(r) for r in results}
    largest: dict[tuple, float] = {}
    for task, condition, algo, _, fraction, _ in final:
        largest[(task, condition, algo)] = max(fraction, largest.get((task, condition, algo), 0.0))
    groups: dict[tuple, list[float]] = defaultdict(list)
    for (task, condition, algo, rate, fraction, seed), value in sorted(final.items()):
        full = largest[(task, condition, algo)]
        if against_full and fraction >= full:
            continue
        vanilla = final.get((task, condition, algo, 0.0, full if against_full else fraction, seed))
        if rate > 0 and vanilla is not None:
            groups[(task, condition, algo, rate, fraction)].append(value - vanilla)
    if against_full:
        return [{**row, "vanilla_fraction": largest[(row["task"], row["condition"], row["algo"])]}
                for row in _paired_rows(groups, scores)]
    return _paired_rows(groups, scores)


def _markdown(columns: Sequence[str], rows: Sequence[dict[str, Any]], cells: Any) -> str:
    """A table keyed like the study's cells: task, condition, algorithm, pretraining, fraction, then `columns`."""
    head = ["task", "condition", "algorithm", "pretraining", "fraction", *columns]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        key = [task_of(r) or "-", r["condition"], r["algo"], f"{r['pretrain_rate']:g}", f"{100 * r['fraction']:g}%"]
        lines.append("| " + " | ".join([*key, *cells(r)]) + " |")
    return "\n".join(lines)


def _label_of(rows: Sequence[dict[str, Any]]) -> str:
    labels = sorted({SCORES[r.get("score", LEGACY_SCORE)][1] for r in rows})
    return " / ".join(labels) or SCORES[LEGACY_SCORE][1]


def _file_prefix(rows: Sequence[dict[str, Any]]) -> str:
    """The figures' names: success_* for success rates (the sim tasks), score_* otherwise."""
    return "success" if all(score_of(r) == LEGACY_SCORE for r in rows) else "score"


def markdown_paired_table(rows: Sequence[dict[str, Any]]) -> str:
    def cells(r: dict[str, Any]) -> list[str]:
        k = SCORES[r.get("score", LEGACY_SCORE)][0]
        low, high = r.get("ci_low"), r.get("ci_high")
        interval = "-" if low is None or high is None else f"[{k * low:+.1f}, {k * high:+.1f}]"
        needed = r.get("seeds_to_resolve")
        verdict = r.get("verdict", "-") + (f" ({needed} seeds would)" if needed else "")
        return [str(r["seeds"]), f"{k * r['diff_mean']:+.1f} ± {k * r['diff_std']:.1f}",
                ", ".join(f"{k * x:+.0f}" for x in r["diffs"]), f"{r['pretrained_better']} / {r['vanilla_better']}",
                interval, verdict]

    return _markdown(["seeds", f"pretrained - vanilla ({_label_of(rows)} points)", "per seed", "better / worse",
                      "95% interval (paired t over seeds)", "verdict"], rows, cells)


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    def cells(r: dict[str, Any]) -> list[str]:
        k = SCORES[r.get("score", LEGACY_SCORE)][0]
        return [str(r["transitions"]), str(r["seeds"]), f"{k * r['best_mean']:.1f} ± {k * r['best_std']:.1f}",
                f"{k * r['final_mean']:.1f} ± {k * r['final_std']:.1f}"]

    label = _label_of(rows)
    return _markdown(["transitions", "seeds", f"best {label}", f"final {label}"], rows, cells)


def _label(ax: Any, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # a panel with nothing drawn (a cell not run) has no legend
        ax.legend(fontsize=7)


def _panel_name(task: str, condition: str) -> str:
    return f"{task}, {condition}" if task else condition


def plot_report(results: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    panels = sorted({(task_of(r), r["condition"]) for r in rows})  # a row of panels per task and condition
    algos = sorted({r["algo"] for r in rows})
    fig, axes = plt.subplots(len(panels), len(algos), figsize=(4 * len(algos), 3.2 * len(panels)),
                             squeeze=False)
    for i, (task, condition) in enumerate(panels):
        for j, algo in enumerate(algos):
            ax = axes[i, j]
            for rate in sorted({r["pretrain_rate"] for r in rows}):
                sel = [r for r in rows if (task_of(r), r["condition"]) == (task, condition) and r["algo"] == algo
                       and r["pretrain_rate"] == rate]
                if not sel:
                    continue
                x = [100 * r["fraction"] for r in sel]
                name = "vanilla" if rate == 0 else f"pretrained ({rate:g})"
                final = ax.errorbar(x, [shown(score_of(r), r["final_mean"]) for r in sel],
                                    yerr=[shown(score_of(r), r["final_std"]) for r in sel],
                                    marker="o", capsize=3, label=f"{name}, final")
                ax.plot(x, [shown(score_of(r), r["best_mean"]) for r in sel], marker="x", ls="--",
                        color=final.lines[0].get_color(), alpha=0.7, label=f"{name}, best")
            ax.set_xscale("log")
            _label(ax, f"{algo} ({_panel_name(task, condition)})", "dataset fraction (%)", f"{_label_of(rows)} (final ± std; best mean)")
    fig.tight_layout()
    prefix = _file_prefix(rows)
    paths.append(save_figure(fig, out / f"{prefix}_vs_fraction.png", dpi=110))

    fig, axes = plt.subplots(len(panels), len(algos), figsize=(4 * len(algos), 3.2 * len(panels)),
                             squeeze=False)
    for i, (task, condition) in enumerate(panels):
        for j, algo in enumerate(algos):
            ax = axes[i, j]
            mine = [r for r in results if (task_of(r), r["cell"]["condition"]) == (task, condition)
                    and r["cell"]["algo"] == algo]
            largest = max((r["cell"]["fraction"] for r in mine), default=1.0)  # the full dataset when it ran
            sel = [r for r in mine if r["cell"]["fraction"] == largest]
            by_rate: dict[float, list] = defaultdict(list)
            for r in sel:
                by_rate[r["cell"]["pretrain_rate"]].append(r)
            for rate, rs in sorted(by_rate.items()):
                steps = rs[0]["curve"]["step"]
                curves = np.array([curve_scores(r) for r in rs if len(r["curve"]["step"]) == len(steps)])
                if not len(steps) or not len(curves):
                    continue
                k = SCORES[score_of(rs[0])][0]
                mean = k * curves.mean(0)
                line = ax.plot(steps, mean, marker=".", label="vanilla" if rate == 0 else f"pretrained ({rate:g})")[0]
                ax.fill_between(steps, mean - k * curves.std(0), mean + k * curves.std(0), alpha=0.15,
                                color=line.get_color())
                if rate > 0:
                    ax.axvspan(0, rs[0]["pretrain_steps"], color="tab:orange", alpha=0.1)
            _label(ax, f"{algo}, {100 * largest:g}% data ({_panel_name(task, condition)})", "gradient step",
                   _label_of(rows))
    fig.tight_layout()
    paths.append(save_figure(fig, out / "learning_curves.png", dpi=110))
    paths.append(plot_by_algorithm(rows, out / f"{prefix}_by_algorithm.png"))
    rate_figure = plot_by_rate(results, rows, out / f"{prefix}_vs_rate.png")
    if rate_figure is not None:
        paths.append(rate_figure)
    return paths


def rate_groups(results: Sequence[dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    """The runs of each (task, condition, algorithm, fraction) that ran at three or more pretraining
    rates (vanilla counted as rate 0): the cells that ask the paper's Fig. 4 question."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        c = r["cell"]
        groups[(task_of(r), c["condition"], c["algo"], c["fraction"])].append(r)
    return {k: rs for k, rs in sorted(groups.items()) if len({r["cell"]["pretrain_rate"] for r in rs}) >= 3}


def plot_by_rate(results: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]], path: Path) -> Path | None:
    """The paper's Fig. 4 shape: final success against the share of the budget spent pretraining, one
    line per cell of `rate_groups` (its `aggregate` rows: mean over seeds, error bar one std, the best of
    training dashed; each seed a dot). None where no cell ran at three rates: two rates are Fig. 5's bars."""
    groups = rate_groups(results)
    by_key = {row_key(r): r for r in rows}
    if not groups:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = sorted({r["cell"]["pretrain_rate"] for rs in groups.values() for r in rs})
    fig, ax = plt.subplots(figsize=(4.8, 3.6))
    for k, ((task, condition, algo, fraction), rs) in enumerate(groups.items()):
        color, score = f"C{k}", score_of(rs[0])
        xs, cell_rows = [], []
        for i, rate in enumerate(rates):
            row = by_key.get((task, condition, algo, rate, fraction))
            if row is None:
                continue
            seeds_final = [shown(score, final_score(r)) for r in rs if r["cell"]["pretrain_rate"] == rate]
            ax.plot([i] * len(seeds_final), seeds_final, ".", color=color, alpha=0.5)
            xs.append(i)
            cell_rows.append(row)
        final = [shown(score, r["final_mean"]) for r in cell_rows]
        spread = [shown(score, r["final_std"]) for r in cell_rows]
        best = [shown(score, r["best_mean"]) for r in cell_rows]
        seeds = len({r["cell"]["seed"] for r in rs})
        ax.errorbar(xs, final, yerr=spread, marker="o", capsize=3, color=color,
                    label=f"{algo}, {100 * fraction:g}% data ({_panel_name(task, condition)}), {seeds} seeds, final")
        ax.plot(xs, best, marker="x", ls="--", color=color, alpha=0.7, label=f"{algo}, best of training")
    ax.set_xticks(range(len(rates)), [f"{100 * r:g}%" for r in rates])
    _label(ax, "pretraining rate", "share of the budget on forward dynamics (0%: vanilla)",
           f"{_label_of([r for rs in groups.values() for r in rs])} (final ± std)")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def plot_by_algorithm(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """The paper's Fig. 5 shape: per task one panel, per algorithm a bar for vanilla and one per
    pretraining rate (final success on the largest dataset fraction that ran, from `aggregate`'s rows:
    mean over seeds, error bar one std), the best-of-training mean as a dot over each bar. Where a
    task's runs are on several datasets (reward conditions), each algorithm's bars name theirs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({task_of(r) for r in rows})
    groups = {t: sorted({(r["algo"], r["condition"]) for r in rows if task_of(r) == t}) for t in tasks}
    rates = sorted({r["pretrain_rate"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(1.2 + 1.3 * sum(len(g) for g in groups.values()), 3.6),
                             squeeze=False, gridspec_kw={"width_ratios": [max(1, len(groups[t])) for t in tasks]})
    width = 0.8 / len(rates)
    colors = {rate: f"C{k}" for k, rate in enumerate(rates)}  # one colour per rate in every panel
    for ax, task in zip(axes[0], tasks, strict=True):
        conditions = {c for _, c in groups[task]}
        for k, rate in enumerate(rates):
            xs, final, spread, best = [], [], [], []
            for j, (algo, condition) in enumerate(groups[task]):
                mine = [r for r in rows if (task_of(r), r["condition"], r["algo"]) == (task, condition, algo)]
                largest = max((r["fraction"] for r in mine), default=1.0)
                row = next((r for r in mine if r["fraction"] == largest and r["pretrain_rate"] == rate), None)
                if row is None:
                    continue
                score = score_of(row)
                xs.append(j + (k - (len(rates) - 1) / 2) * width)
                final.append(shown(score, row["final_mean"]))
                spread.append(shown(score, row["final_std"]))
                best.append(shown(score, row["best_mean"]))
            if not xs:
                continue
            label = "w/o pretraining" if rate == 0 else f"w/ pretraining ({rate:g})"
            ax.bar(xs, final, width, yerr=spread, capsize=3, label=label, color=colors[rate])
            ax.plot(xs, best, "o", color=colors[rate], markeredgecolor="black", markersize=4)
        names = [algo if len(conditions) == 1 else f"{algo}\n({condition})" for algo, condition in groups[task]]
        ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
        ax.set_title(task or "task not recorded" if len(conditions) > 1 else f"{task or 'task not recorded'} "
                     f"({next(iter(conditions))})")
        score = score_of(next(r for r in rows if task_of(r) == task))
        ax.set_ylabel(f"final {SCORES[score][1]}; dot: best")
        if score == "eval/success_rate":
            ax.set_ylim(0, 100)
        ax.grid(alpha=0.3, axis="y")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def rank_rows(root: str | Path, results: Sequence[dict[str, Any]], samples: int = 512) -> list[dict[str, Any]]:
    """Trunk-feature rank of every finished run's final critic on its own dataset (the paper's Table 1),
    mean and std over seeds per cell."""

    by_dataset: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in results:  # the baselines without a Q-network (bc) have no trained trunk to rank
        if r.get("dataset") and Path(r["dataset"]).exists() and algorithm_class(r["cell"]["algo"]).uses_q_network:
            by_dataset[r["dataset"]].append(r)
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for dataset, rs in by_dataset.items():
        runs = [str(cell_dir(root, Cell(**r["cell"])) / "train") for r in rs]
        for r, run_rank in zip(rs, rank_table(dataset, runs, samples=samples), strict=True):
            groups[run_key(r)].append(run_rank)
    rows = []
    for (task, condition, algo, rate, fraction), ranks in sorted(groups.items()):
        rank, srank = (np.array([x[k] for x in ranks], dtype=float) for k in ("rank", "srank"))
        rows.append({"task": task, "condition": condition, "algo": algo, "pretrain_rate": rate, "fraction": fraction,
                     "seeds": len(ranks), "rank_mean": float(rank.mean()), "rank_std": float(rank.std()),
                     "srank_mean": float(srank.mean()), "srank_std": float(srank.std()),
                     "max_rank": ranks[0]["max_rank"], "samples": ranks[0]["samples"]})
    return rows


def markdown_rank_table(rows: Sequence[dict[str, Any]]) -> str:
    return _markdown(
        ["seeds", "rank", "srank", "max"], rows,
        lambda r: [str(r["seeds"]), f"{r['rank_mean']:.1f} ± {r['rank_std']:.1f}",
                   f"{r['srank_mean']:.1f} ± {r['srank_std']:.1f}", str(r["max_rank"])])


def included_runs(path: str | Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The runs and rank rows of an earlier report's results.json, as results of this report: a study
    extended later (more algorithms, seeds) is reported whole without keeping the earlier runs'
    directories. Each run takes its cell's transitions, budget and episodes from the report's rows.
    A report written before rows named their task (one task per report) gives its rows its runs' task."""
    try:
        data = json.loads(Path(path).read_text())
        tasks = {task_of(run) for run in data["runs"]}
        for r in [*data["rows"], *data.get("rank_rows", [])]:
            if "task" not in r and len(tasks) == 1:
                r["task"] = next(iter(tasks))
        rows = {row_key(r): r for r in data["rows"]}
        results = []
        for run in data["runs"]:
            row = rows[run_key(run)]
            results.append({**run, "transitions": row["transitions"], "total_steps": row["total_steps"],
                            "eval_episodes": row["eval_episodes"],
                            "pretrain_steps": int(round(row["total_steps"] * run["cell"]["pretrain_rate"]))})
        return results, list(data.get("rank_rows", []))
    except (OSError, ValueError, KeyError, TypeError) as exc:  # ValueError: bad JSON, not text
        raise FileNotFoundError(f"--include {path}: not a study report's results.json ({type(exc).__name__}: "
                                f"{exc}) -> give the results.json an earlier `fdq-study report` wrote") from None


def report(root: str | Path, out: str | Path, include: Sequence[str | Path] = ()) -> dict[str, Any]:
    results = load_results(root)
    earlier_ranks: list[dict[str, Any]] = []
    def run_id(r: dict[str, Any]) -> str:
        return json.dumps([task_of(r), r["cell"]], sort_keys=True)

    mine = {run_id(r) for r in results}
    for path in include:  # a run finished under `root` replaces the same cell of an earlier report
        runs, ranks = included_runs(path)
        results += [r for r in runs if run_id(r) not in mine]
        mine |= {run_id(r) for r in runs}
        earlier_ranks += ranks
    if not results:
        raise FileNotFoundError(f"no finished runs (result.json) under {root}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = aggregate(results)
    ranks = rank_rows(root, results)
    ranked = {row_key(r) for r in ranks}
    for r in earlier_ranks:  # the earlier report's ranks where this one has no run directory to rank
        if row_key(r) not in ranked:
            ranks.append(r)
            ranked.add(row_key(r))
    ranks.sort(key=row_key)
    paired = paired_differences(results)
    efficiency = paired_differences(results, against_full=True)
    table = markdown_table(rows)
    text = table + "\n"
    if include:
        text += f"\nIncludes the runs of {', '.join(str(p) for p in include)}.\n"
    label = SCORES[score_of(results[0])][1]
    if paired:
        text += f"\nFinal {label}, pretrained minus vanilla, paired by seed:\n\n" + markdown_paired_table(paired) + "\n"
    if efficiency:
        text += (f"\nData efficiency: final {label} pretrained on each smaller fraction minus vanilla on the largest "
                 "(the fraction column: the pretrained run's), paired by seed:\n\n" + markdown_paired_table(efficiency) + "\n")
    if ranks:
        # the rows of a report written before they recorded it: rank_rows' default of 512
        samples = " / ".join(f"{n:,}" for n in sorted({int(r.get("samples", 512)) for r in ranks}))
        text += f"\nTrunk-feature rank of the final critic ({samples} dataset transitions):\n\n" \
            + markdown_rank_table(ranks) + "\n"
    atomic_write_text(out / "results.md", text)
    runs = [{"cell": r["cell"], "score": score_of(r), "best_score": best_score(r),
             "curve": {"step": r["curve"]["step"], "score": curve_scores(r)},
             **{k: r.get(k) for k in ("task", "final", "wall_s")}} for r in results]
    atomic_write_text(out / "results.json",
                      json.dumps({"rows": rows, "paired": paired, "efficiency": efficiency, "rank_rows": ranks,
                                  "runs": runs}, indent=2))
    plots = plot_report(results, rows, out)
    return {"rows": rows, "paired": paired, "efficiency": efficiency, "rank_rows": ranks, "table": text, "plots": [str(p) for p in plots]}


