"""fdq-study end to end at a toy budget: runs train and are scored in the Lift simulator, results are
stored per run, a rerun skips them, and the report has the success table, the rank table and plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fdq_core.data import TransitionDataset
from fdq_core.data.hdf5 import write_hdf5
from fdq_experiments.study import main
from helpers import lift_sized_dataset


def test_study_runs_resumes_and_reports(tmp_path: Path, spec, capsys) -> None:
    data = lift_sized_dataset(tmp_path / "lift.hdf5", spec)
    out = tmp_path / "study"
    # bc (no Q-network) runs at rate 0 only, beside both of td3_bc's rates.
    argv = ["run", "--dataset", f"sparse={data}", "--task", "lift", "--algos", "td3_bc,bc", "--rates", "0,0.5",
            "--fractions", "0.5", "--seeds", "0", "--steps", "20", "--eval-episodes", "1",
            "--eval-interval", "10", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    results = sorted(out.rglob("result.json"))
    assert sorted((json.loads(p.read_text())["cell"]["algo"], json.loads(p.read_text())["cell"]["pretrain_rate"])
                  for p in results) == [("bc", 0.0), ("td3_bc", 0.0), ("td3_bc", 0.5)]
    stamps = [p.stat().st_mtime_ns for p in results]
    for p in results:
        r = json.loads(p.read_text())
        # evaluations start once RL does: a pretrained run is not scored during pretraining
        assert r["curve"]["step"] == ([20] if r["cell"]["pretrain_rate"] else [10, 20])
        assert r["score"] == "eval/success_rate"
        assert 0.0 <= r["best_score"] <= 1.0
        assert r["best_score"] >= r["final"]["eval/success_rate"]
        assert r["transitions"] == 300  # half of 600: at least one batch (256)
        assert r["pretrain_steps"] == (10 if r["cell"]["pretrain_rate"] == 0.5 else 0)

    capsys.readouterr()
    assert main(argv) == 0  # everything finished: nothing reruns
    assert "0 runs to do" in capsys.readouterr().out
    assert [p.stat().st_mtime_ns for p in results] == stamps

    report = json.loads((out / "report" / "results.json").read_text())
    assert {(r["algo"], r["pretrain_rate"], r["fraction"]) for r in report["rows"]} == {
        ("td3_bc", 0, 0.5), ("td3_bc", 0.5, 0.5), ("bc", 0, 0.5)}
    # the baseline has no trained trunk to rank, and no pretrained run to pair with
    assert [r["algo"] for r in report["rank_rows"]] == ["td3_bc", "td3_bc"]
    assert all(0 < r["rank_mean"] <= r["max_rank"] for r in report["rank_rows"])
    assert len(report["runs"]) == 3
    assert [(r["algo"], r["pretrain_rate"], r["seeds"]) for r in report["paired"]] == [("td3_bc", 0.5, 1)]
    text = (out / "report" / "results.md").read_text()
    assert "| lift | sparse | td3_bc | 0.5 | 50% | 300 | 1 |" in text and "| lift | sparse | bc | 0 | 50% | 300 | 1 |" in text
    assert "rank" in text
    for name in ("success_vs_fraction.png", "learning_curves.png", "success_by_algorithm.png"):
        assert (out / "report" / name).stat().st_size > 1000


def test_screened_best_is_picked_on_other_episodes_and_scored_on_the_finals(tmp_path: Path, spec) -> None:
    """--screen-episodes: cheap evaluations pick the best policy on episodes the final never sees; the
    best is then scored on the final's episodes, so best and final are comparable."""
    from fdq_core.inference import LoadedPolicy
    from fdq_core.metrics import read_metrics
    from fdq_ros.sim.rollout import make_sim_evaluator

    data = lift_sized_dataset(tmp_path / "lift.hdf5", spec)
    out = tmp_path / "study"
    assert main(["run", "--dataset", f"sparse={data}", "--task", "lift", "--algos", "td3_bc", "--rates", "0",
                 "--fractions", "0.5", "--seeds", "0", "--steps", "30", "--eval-episodes", "1", "--screen-episodes",
                 "1", "--eval-interval", "10", "--workers", "1", "--out", str(out)]) == 0
    (result_path,) = out.rglob("result.json")
    r = json.loads(result_path.read_text())
    series = read_metrics(result_path.parent / "train" / "metrics.csv")
    assert series["screen/success_rate"][0].tolist() == [10, 20, 30] == r["curve"]["step"]
    assert series["eval/success_rate"][0].tolist() == [30]  # the full set once, at the end
    assert r["screen_episodes"] == 1 and r["best_step"] in (10, 20, 30)
    full = make_sim_evaluator("lift", episodes=1, seed=1000)
    if r["best_step"] == 30:
        assert r["best_score"] == r["final"]["eval/success_rate"]
    else:
        best = LoadedPolicy(result_path.parent / "train" / "policy_best.pt2", backend="torch")
        assert r["best_score"] == full(best)["eval/success_rate"]
    # the screening episode is the one after the final's
    screen = make_sim_evaluator("lift", episodes=1, seed=1000, first_episode=1)
    final_policy = LoadedPolicy(result_path.parent / "train" / "policy.pt2", backend="torch")
    assert screen(final_policy)["eval/return_mean"] == series["screen/return_mean"][1][-1]


def test_study_refuses_a_missing_dataset(tmp_path: Path, capsys) -> None:
    rc = main(["run", "--dataset", f"sparse={tmp_path / 'none.hdf5'}", "--out", str(tmp_path / "s")])
    assert rc == 2 and "none.hdf5" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_a_locomotion_study_refuses_evaluation_workers(tmp_path: Path, capsys) -> None:
    """A gymnasium task evaluates in each run's process: --eval-workers would be ignored, so it is refused."""
    data = tmp_path / "hopper.hdf5"
    data.write_bytes(b"")
    rc = main(["run", "--dataset", f"medium={data}", "--task", "hopper", "--eval-workers", "2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--eval-workers 2" in err and "hopper" in err
    assert not (tmp_path / "s").exists()


def test_report_includes_an_earlier_reports_runs(tmp_path: Path, spec, capsys) -> None:
    """A study extended later (a baseline added) is reported whole from the earlier report's
    results.json: its cells, pairs and ranks kept, the new runs beside them, a rerun cell replaced."""
    data = lift_sized_dataset(tmp_path / "lift.hdf5", spec)
    common = ["--dataset", f"sparse={data}", "--task", "lift", "--fractions", "0.5", "--seeds", "0",
              "--steps", "20", "--eval-episodes", "1", "--eval-interval", "20", "--workers", "1"]
    assert main(["run", *common, "--algos", "td3_bc", "--rates", "0,0.5", "--out", str(tmp_path / "a")]) == 0
    earlier = tmp_path / "a" / "report" / "results.json"
    assert main(["run", *common, "--algos", "bc,td3_bc", "--rates", "0", "--out", str(tmp_path / "b")]) == 0
    assert main(["report", "--root", str(tmp_path / "b"), "--include", str(earlier), "--out", str(tmp_path / "r")]) == 0
    merged = json.loads((tmp_path / "r" / "results.json").read_text())
    assert sorted((r["algo"], r["pretrain_rate"]) for r in merged["rows"]) == [("bc", 0), ("td3_bc", 0), ("td3_bc", 0.5)]
    assert len(merged["runs"]) == 3  # td3_bc at rate 0 ran in both: the new root's run only
    new_vanilla = json.loads(next(p for p in (tmp_path / "b").rglob("result.json")
                                  if json.loads(p.read_text())["cell"]["algo"] == "td3_bc").read_text())
    vanilla = [r for r in merged["runs"] if r["cell"]["algo"] == "td3_bc" and r["cell"]["pretrain_rate"] == 0]
    assert vanilla[0]["final"] == new_vanilla["final"]
    assert [(r["algo"], r["pretrain_rate"]) for r in merged["paired"]] == [("td3_bc", 0.5)]
    assert [(r["algo"], r["pretrain_rate"]) for r in merged["rank_rows"]] == [("td3_bc", 0), ("td3_bc", 0.5)]
    assert "Includes the runs of" in (tmp_path / "r" / "results.md").read_text()
    capsys.readouterr()
    assert main(["report", "--root", str(tmp_path / "b"), "--include", str(data), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a study report's results.json" in err


def test_a_locomotion_study_is_scored_by_the_tasks_return(tmp_path: Path, capsys) -> None:
    """A gymnasium task is evaluated in this process and scored by its return (its normalised score
    once the task has reference returns), and the report says which score it shows."""
    from fdq_core.envs import gym_tasks

    rng = np.random.default_rng(0)
    n = 600
    data = write_hdf5(tmp_path / "hopper.hdf5", TransitionDataset(
        rng.normal(size=(n, 11)), rng.uniform(-1, 1, (n, 3)), rng.normal(size=n), rng.normal(size=(n, 11)),
        np.zeros(n, bool), np.arange(n) % 100 == 99))
    out = tmp_path / "study"
    assert main(["run", "--dataset", f"medium={data}", "--task", "hopper", "--algos", "td3_bc", "--rates", "0",
                 "--fractions", "1", "--seeds", "0", "--steps", "20", "--eval-episodes", "2", "--eval-interval", "20",
                 "--workers", "1", "--out", str(out)]) == 0
    (result_path,) = out.rglob("result.json")
    r = json.loads(result_path.read_text())
    expected = "eval/normalized_score" if gym_tasks.TASKS["hopper"].random_return is not None else "eval/return_mean"
    assert r["task"] == "hopper" and r["score"] == expected and r["best_score"] == r["final"][expected]
    from fdq_core.inference import LoadedPolicy

    policy = LoadedPolicy(result_path.parent / "train" / "policy.pt2", backend="torch")
    assert gym_tasks.evaluate("hopper", policy, episodes=2, seed=1000)[expected] == r["final"][expected]
    label = "normalised score" if expected == "eval/normalized_score" else "return"
    assert f"| best {label} | final {label} |" in (out / "report" / "results.md").read_text()
    for name in ("score_vs_fraction.png", "score_by_algorithm.png"):  # not success_*: no success rate here
        assert (out / "report" / name).stat().st_size > 1000


def test_a_report_reads_results_written_before_scores_were_named(tmp_path: Path) -> None:
    """result.json files of earlier versions (best_success_rate, curve success_rate) still report."""
    from fdq_experiments.study_report import report

    run = tmp_path / "root" / "sparse" / "iql" / "pre0" / "frac1" / "seed0"
    run.mkdir(parents=True)
    (run / "result.json").write_text(json.dumps({
        "cell": {"algo": "iql", "pretrain_rate": 0.0, "fraction": 1.0, "seed": 0, "condition": "sparse"},
        "task": "lift", "final": {"eval/success_rate": 0.4}, "best_success_rate": 0.5, "transitions": 10,
        "total_steps": 20, "pretrain_steps": 0, "eval_episodes": 5, "curve": {"step": [20], "success_rate": [0.4]}}))
    rep = report(tmp_path / "root", tmp_path / "out")
    assert rep["rows"][0]["best_mean"] == 0.5 and rep["rows"][0]["final_mean"] == 0.4
    assert "| lift | sparse | iql | 0 | 100% | 10 | 1 | 50.0 ± 0.0 | 40.0 ± 0.0 |" in rep["table"]
    saved = json.loads((tmp_path / "out" / "results.json").read_text())["runs"][0]
    assert saved["best_score"] == 0.5 and saved["curve"]["score"] == [0.4] and saved["score"] == "eval/success_rate"


def _stored_run(root: Path, task: str, rate: float, seed: int, final: float) -> None:
    """A finished run's result.json, as `fdq-study run` stores it (no training: the report reads only these)."""
    cell = {"algo": "td3_bc", "pretrain_rate": rate, "fraction": 1.0, "seed": seed, "condition": "sparse"}
    run = root / f"{task}{rate}{seed}"
    run.mkdir(parents=True)
    (run / "result.json").write_text(json.dumps({
        "cell": cell, "task": task, "score": "eval/success_rate", "final": {"eval/success_rate": final},
        "best_score": final, "transitions": 10, "total_steps": 20, "pretrain_steps": int(20 * rate),
        "eval_episodes": 5, "curve": {"step": [20], "score": [final]}}))


def test_two_tasks_studies_reported_together_stay_apart(tmp_path: Path) -> None:
    """Lift's and Can's studies share condition and cell names; merged with --include (Fig. 5's two
    panels) every row, pair and figure panel is still one task's, also from a report written before
    rows named their task."""
    from fdq_experiments.study_report import report

    for seed, (v, p) in enumerate([(0.2, 0.6), (0.4, 0.6)]):
        _stored_run(tmp_path / "lift", "lift", 0.0, seed, v)
        _stored_run(tmp_path / "lift", "lift", 0.1, seed, p)
    _stored_run(tmp_path / "can", "can", 0.0, 0, 0.0)
    _stored_run(tmp_path / "can", "can", 0.1, 0, 0.1)
    report(tmp_path / "lift", tmp_path / "lift_report")
    earlier = tmp_path / "lift_report" / "results.json"
    data = json.loads(earlier.read_text())
    for row in [*data["rows"], *data["paired"]]:  # as an earlier version wrote it
        del row["task"]
    earlier.write_text(json.dumps(data))

    rep = report(tmp_path / "can", tmp_path / "both", include=[earlier])
    assert [(r["task"], r["pretrain_rate"], r["seeds"], round(r["final_mean"], 6)) for r in rep["rows"]] == [
        ("can", 0.0, 1, 0.0), ("can", 0.1, 1, 0.1), ("lift", 0.0, 2, 0.3), ("lift", 0.1, 2, 0.6)]
    assert [(r["task"], r["diffs"]) for r in rep["paired"]] == [("can", [0.1]), ("lift", pytest.approx([0.4, 0.2]))]
    assert "| can | sparse | td3_bc | 0.1 | 100% | 10 | 1 |" in rep["table"]
    assert "| lift | sparse | td3_bc | 0.1 | 100% | 10 | 2 |" in rep["table"]
    assert (tmp_path / "both" / "success_by_algorithm.png").stat().st_size > 1000  # Fig. 5: a panel per task


def test_a_cell_run_at_three_rates_gets_the_rate_figure(tmp_path: Path) -> None:
    """The paper's Fig. 4 question (one cell, several pretraining rates): its figure is written when a
    cell ran at three or more rates, and not for the vanilla-vs-pretrained pairs of Fig. 5."""
    from fdq_experiments.study_report import rate_groups, report

    for seed in (0, 1):
        for rate, final in ((0.0, 0.2), (0.03, 0.4), (0.1, 0.6)):
            _stored_run(tmp_path / "rates", "lift", rate, seed, final)
    _stored_run(tmp_path / "pair", "lift", 0.0, 0, 0.2)
    _stored_run(tmp_path / "pair", "lift", 0.1, 0, 0.6)
    rep = report(tmp_path / "rates", tmp_path / "rates_report")
    assert str(tmp_path / "rates_report" / "success_vs_rate.png") in rep["plots"]
    assert (tmp_path / "rates_report" / "success_vs_rate.png").stat().st_size > 1000
    assert [(r["pretrain_rate"], r["diffs"]) for r in rep["paired"]] == [
        (0.03, pytest.approx([0.2, 0.2])), (0.1, pytest.approx([0.4, 0.4]))]
    assert report(tmp_path / "pair", tmp_path / "pair_report")["plots"] == [
        str(tmp_path / "pair_report" / n) for n in ("success_vs_fraction.png", "learning_curves.png",
                                                      "success_by_algorithm.png")]
    assert not (tmp_path / "pair_report" / "success_vs_rate.png").exists()
    results = [json.loads(p.read_text()) for p in sorted((tmp_path / "rates").glob("*/result.json"))]
    assert [(k, len(rs)) for k, rs in rate_groups(results).items()] == [(("lift", "sparse", "td3_bc", 1.0), 6)]


def test_a_toy_study_sets_its_batch_and_horizon_and_a_short_fraction_is_one_line(tmp_path: Path, spec, capsys) -> None:
    """A fraction that leaves less than one batch was a 21-line traceback (exit 1); a toy study had no
    batch-size or horizon flag (full 400-step episodes), and its rank table said 512 transitions of 100."""
    data = lift_sized_dataset(tmp_path / "lift.hdf5", spec, n=100)
    out = tmp_path / "study"
    base = ["run", "--dataset", f"sparse={data}", "--task", "lift", "--algos", "td3_bc", "--rates", "0",
            "--seeds", "0", "--steps", "10", "--eval-episodes", "1", "--eval-interval", "10", "--workers", "1",
            "--out", str(out)]
    assert main([*base, "--fractions", "0.5"]) == 2  # 50 transitions, batch 256
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "dataset_fraction 0.5 leaves 50 of the dataset's 100 transitions" in err
    assert not out.exists()
    assert main([*base, "--fractions", "1", "--batch-size", "32", "--eval-horizon", "5"]) == 0
    (result,) = [json.loads(p.read_text()) for p in out.rglob("result.json")]
    assert result["transitions"] == 100
    assert "(100 dataset transitions)" in (out / "report" / "results.md").read_text()
    from fdq_core.metrics import read_metrics  # evaluated on 5-step episodes

    (metrics,) = list(out.rglob("metrics.csv"))
    assert read_metrics(metrics)["eval/length_mean"][1][-1] <= 5


def test_an_exorl_study_relabels_takes_fractions_from_the_front_and_scores_the_return(tmp_path: Path) -> None:
    """ExoRL's protocol through fdq-study: an episode folder relabelled for walker walk, the fractions
    taken from the front after the first episode (--dataset-skip), each run evaluated on the DeepMind Control task and scored by its return."""
    from helpers import write_walker_episodes

    write_walker_episodes(tmp_path / "rnd" / "buffer", episodes=3, steps=30)
    out = tmp_path / "study"
    assert main(["run", "--dataset", f"rnd={tmp_path / 'rnd'}", "--task", "walker_walk", "--reward-task", "walker_walk",
                 "--fraction-order", "front", "--dataset-skip", "30", "--algos", "td3_bc", "--rates", "0",
                 "--fractions", "0.5,1",
                 "--seeds", "0", "--steps", "10", "--batch-size", "16", "--eval-episodes", "1", "--eval-interval", "10",
                 "--workers", "1", "--out", str(out)]) == 0
    results = {json.loads(p.read_text())["cell"]["fraction"]: p for p in out.rglob("result.json")}
    assert sorted(results) == [0.5, 1.0]
    half = json.loads((results[0.5].parent / "train" / "summary.json").read_text())
    assert half["transitions"] == 30 and half["fraction_order"] == "front" and half["dataset_skip"] == 30
    r = json.loads(results[1.0].read_text())
    assert r["task"] == "walker_walk" and r["score"] == "eval/return_mean" and 0 <= r["final"]["eval/return_mean"] <= 1000


def test_set_gives_every_run_an_algorithm_setting_and_an_unknown_one_is_refused(tmp_path: Path, capsys) -> None:
    """--set overrides an algorithm setting in every run of the study (ExoRL's CQL: alpha 0.01, 3 samples),
    recorded in each result; a setting the algorithm lacks is one line, exit 2, before any run."""
    from fdq_core.safe_yaml import load_yaml
    from helpers import write_walker_episodes

    write_walker_episodes(tmp_path / "rnd" / "buffer", episodes=2, steps=20)
    out = tmp_path / "study"
    base = ["run", "--dataset", f"rnd={tmp_path / 'rnd'}", "--task", "walker_walk", "--algos", "cql", "--rates", "0",
            "--fractions", "1", "--seeds", "0", "--steps", "4", "--batch-size", "8", "--eval-episodes", "1",
            "--eval-interval", "4", "--workers", "1", "--out", str(out)]
    assert main([*base, "--set", "cql_alpha=0.01", "--set", "n_actoin_samples=3"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "n_actoin_samples" in err and not out.exists()
    assert main([*base, "--set", "cql_alpha=0.01", "--set", "n_action_samples=3"]) == 0
    (result,) = [json.loads(p.read_text()) for p in out.rglob("result.json")]
    assert result["protocol"]["algo_params"] == {"cql_alpha": 0.01, "n_action_samples": 3}
    algo = load_yaml(next(out.rglob("config.yaml")).read_text(), "config.yaml")["algo"]
    assert algo["cql_alpha"] == 0.01 and algo["n_action_samples"] == 3


def test_a_rerun_with_other_settings_or_another_file_is_refused_not_mixed_in(tmp_path: Path, capsys) -> None:
    """A rerun skips finished runs: one with another --steps, --set or dataset into the same --out
    would have reported the old runs as its own. It is refused in one line, and nothing is run."""
    from helpers import write_walker_episodes

    for name in ("rnd", "icm"):
        write_walker_episodes(tmp_path / name / "buffer", episodes=2, steps=20)
    out = tmp_path / "study"
    base = ["run", "--task", "walker_walk", "--algos", "td3_bc", "--rates", "0", "--fractions", "1",
            "--seeds", "0", "--batch-size", "8", "--eval-episodes", "1", "--workers", "1", "--out", str(out)]
    assert main([*base, "--dataset", f"rnd={tmp_path / 'rnd'}", "--steps", "4", "--eval-interval", "4"]) == 0
    (result,) = list(out.rglob("result.json"))
    stamp = result.stat().st_mtime_ns
    capsys.readouterr()
    for changed, word in ((["--steps", "8", "--eval-interval", "4"], "--steps 4"),
                          (["--steps", "4", "--eval-interval", "4", "--set", "policy_noise=0.1"], "--set {}"),
                          (["--steps", "4", "--eval-interval", "4", "--dataset-skip", "1"], "--dataset-skip 0")):
        assert main([*base, "--dataset", f"rnd={tmp_path / 'rnd'}", *changed]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and word in err, err
    assert main([*base, "--dataset", f"rnd={tmp_path / 'icm'}", "--steps", "4", "--eval-interval", "4"]) == 2
    assert "--dataset rnd=" in capsys.readouterr().err
    assert main([*base, "--dataset", f"rnd={tmp_path / 'rnd'}", "--steps", "4", "--eval-interval", "4"]) == 0
    assert result.stat().st_mtime_ns == stamp and len(list(out.rglob("result.json"))) == 1


def _result(rate: float, fraction: float, seed: int, final: float) -> dict:
    cell = {"algo": "td3", "pretrain_rate": rate, "fraction": fraction, "seed": seed, "condition": "rnd"}
    return {"cell": cell, "task": "walker_walk", "score": "eval/return_mean", "final": {"eval/return_mean": final},
            "best_score": final, "transitions": 10, "total_steps": 20, "eval_episodes": 5,
            "curve": {"step": [20], "score": [final]}}


def test_paired_differences_get_a_t_interval_a_verdict_and_the_seeds_that_would_resolve_them() -> None:
    """Each pair's 95% paired t-interval over seeds decides its verdict; an unresolved one says how many
    seeds an interval of the same spread would need; the data-efficiency rows pair each pretrained
    smaller fraction with vanilla on the largest (the paper's "10% beats vanilla on 100%")."""
    from scipy import stats

    from fdq_experiments.study_report import paired_differences, paired_interval

    half = stats.t.ppf(0.975, 2) * 0.05 / np.sqrt(3)
    sure = paired_interval([0.2, 0.3, 0.25])
    assert sure["verdict"] == "better" and sure["seeds_to_resolve"] is None
    assert (sure["ci_low"], sure["ci_high"]) == pytest.approx((0.25 - half, 0.25 + half))
    assert paired_interval([-0.2, -0.3, -0.25])["verdict"] == "worse"
    unsure = paired_interval([0.3, -0.1, 0.1])  # mean 0.1, sd 0.2: t(m-1) / sqrt(m) < 0.5 first at m = 18
    assert unsure["verdict"] == "not resolved" and unsure["seeds_to_resolve"] == 18
    assert paired_interval([0.1])["verdict"] == "not resolved" and paired_interval([0.1])["ci_low"] is None
    assert paired_interval([0.0, 0.0, 0.0])["seeds_to_resolve"] is None

    results = []
    for seed, (v10, v100, p10, p100) in enumerate([(10, 40, 55, 60), (20, 50, 70, 50), (30, 60, 85, 70)]):
        results += [_result(0.0, 0.1, seed, v10), _result(0.0, 1.0, seed, v100),
                    _result(0.1, 0.1, seed, p10), _result(0.1, 1.0, seed, p100)]
    same = paired_differences(results)
    assert [(r["fraction"], r["diffs"]) for r in same] == [(0.1, [45, 50, 55]), (1.0, [20, 0, 10])]
    (efficiency,) = paired_differences(results, against_full=True)
    assert efficiency["fraction"] == 0.1 and efficiency["vanilla_fraction"] == 1.0
    assert efficiency["diffs"] == [15, 20, 25] and efficiency["verdict"] == "better"
