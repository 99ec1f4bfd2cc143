"""fdq-train as a user drives it: evaluation by name during training (a sim task included), checkpoints
kept at chosen steps, fdq-export from any of them, and plots of only what the run trained."""

import json

import numpy as np
import pytest
import torch
import yaml

from fdq_core import evaluators
from fdq_core.checkpoints import read_checkpoint
from fdq_core.cli import export_main, train_main
from fdq_core.data import write_hdf5
from fdq_core.export import _read_members, load_policy
from fdq_core.metrics import read_metrics
from fdq_core.plots import learning_curve_panels
from fdq_core.training import TrainConfig, Trainer
from helpers import linear_system_dataset

TOY = ["--batch-size", "32", "--log-interval", "5", "--set", "hidden_sizes=[32, 32]", "--no-progress"]


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


# --- fdq-export and --keep-checkpoints ------------------------------------------------------------


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """30 steps (6 pretraining), checkpoints kept at 10 and 20; the policy the evaluator saw at
    every evaluation (steps 10, 20, 30) on fixed observations."""
    root = tmp_path_factory.mktemp("toy")
    dataset = linear_system_dataset(300)
    obs = np.random.default_rng(5).normal(size=(16, dataset.obs_dim)).astype(np.float32)
    seen: dict[int, np.ndarray] = {}

    def evaluator(policy_fn):
        seen[trainer.step] = policy_fn(obs)
        return {"eval/return_mean": float(trainer.step)}

    config = TrainConfig(total_steps=30, pretrain_rate=0.2, batch_size=32, log_interval=5, eval_interval=10,
                         keep_checkpoints=[10, 20], progress=False, algo_params={"hidden_sizes": [32, 32]})
    trainer = Trainer(config, dataset, root / "run", evaluator=evaluator, metadata={"dataset": "toy.hdf5"},
                      action_bounds=(-0.5, 0.5))
    assert trainer.run().finished
    return root / "run", obs, seen


def test_export_from_the_final_checkpoint_is_the_runs_own_policy(toy_run, tmp_path):
    run, obs, _ = toy_run
    assert export_main([str(run), "--out", str(tmp_path / "again.pt2")]) == 0
    # Every archive member (program, weights, metadata with its content hash) equal; only the
    # archive's top folder, which torch names after the file, differs.
    assert _read_members(tmp_path / "again.pt2", "again") == _read_members(run / "policy.pt2", "run")
    ours, meta = load_policy(tmp_path / "again.pt2")
    theirs, run_meta = load_policy(run / "policy.pt2")
    x = torch.as_tensor(obs)
    assert torch.equal(ours(x), theirs(x))
    assert meta == run_meta and meta["step"] == 30 and meta["dataset"] == "toy.hdf5" and meta["action_high"] == 0.5


def test_checkpoints_are_kept_at_the_chosen_steps_and_export_the_policy_of_that_step(toy_run, tmp_path):
    run, obs, seen = toy_run
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["step_10.pt", "step_20.pt"]
    for step in (10, 20):
        out = tmp_path / f"step{step}.pt2"
        assert export_main([str(run), "--step", str(step), "--out", str(out)]) == 0
        module, meta = load_policy(out)
        assert meta["step"] == step
        with torch.no_grad():
            np.testing.assert_array_equal(module(torch.as_tensor(obs)).numpy(), seen[step])
    assert not np.array_equal(seen[10], seen[20])  # the steps' policies differ: the test can tell them apart
    relative = tmp_path / "rel.pt2"
    assert export_main([str(run), "--checkpoint", "checkpoints/step_10.pt", "--out", str(relative)]) == 0
    assert _read_members(relative, "rel") == _read_members(tmp_path / "step10.pt2", "10")


def test_export_errors_are_one_line_and_write_nothing(toy_run, tmp_path, capsys):
    run, _, _ = toy_run
    out = tmp_path / "p.pt2"
    assert export_main([str(run), "--step", "15", "--out", str(out)]) == 2
    assert "no checkpoint at step 15 (kept: [10, 20])" in one_line_error(capsys)
    assert export_main([str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "not found" in one_line_error(capsys)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert export_main([str(run), "--checkpoint", str(tmp_path / "junk.pt"), "--out", str(out)]) == 2
    assert "not a readable training checkpoint" in one_line_error(capsys)
    old = read_checkpoint(run / "checkpoint.pt")
    del old["export"]  # a checkpoint of an earlier version
    torch.save(old, tmp_path / "old.pt")
    assert export_main([str(run), "--checkpoint", str(tmp_path / "old.pt"), "--out", str(out)]) == 2
    assert "before checkpoints recorded their export settings" in one_line_error(capsys)
    assert not out.exists()


def test_keep_checkpoints_may_change_on_resume_and_are_steps(tmp_path):
    base = dict(total_steps=10, pretrain_rate=0.0, batch_size=32, log_interval=5, progress=False,
                algo_params={"hidden_sizes": [16]})
    trainer = Trainer(TrainConfig(**base, keep_checkpoints=[5]), linear_system_dataset(200), tmp_path,
                      on_progress=lambda row: trainer.request_stop())  # stopped at step 5, as by Ctrl-C
    assert trainer.run().step == 5
    resumed = Trainer(TrainConfig(**base, keep_checkpoints=[5, 8]), linear_system_dataset(200), tmp_path)
    assert resumed.run().step == 10
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step_5.pt", "step_8.pt"]
    with pytest.raises(ValueError, match="keep_checkpoints are steps"):
        TrainConfig(keep_checkpoints=[0])


def test_a_run_directory_another_process_trains_in_is_refused_and_left_alone(tmp_path, capsys):
    """Two processes resuming one checkpoint would overwrite each other's metrics and checkpoints."""
    from fdq_core.atomic import hold_run_dir

    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(100))
    args = ["--dataset", str(data), "--out", str(tmp_path / "o"), "--steps", "10", *TOY]
    with hold_run_dir(tmp_path / "o"):  # as the other process would (an flock on its own open file)
        assert train_main(args) == 2
        assert "another process is training" in one_line_error(capsys)
        assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [".lock"]
    assert train_main(args) == 0  # the claim ends with the process that held it
    assert not (tmp_path / "o" / ".lock").exists()


# --- evaluation by name -----------------------------------------------------------------------------


def test_unknown_evaluator_lists_the_available_ones(tmp_path, capsys):
    with pytest.raises(evaluators.EvaluatorError) as info:
        evaluators.find_evaluator("lfit")
    assert str(info.value) == ("--eval 'lfit': no such evaluator; use one of ['none', 'dataset', 'can', 'cheetah_run', "
                               "'door', 'halfcheetah', 'hammer', 'hopper', 'lift', 'pen', 'pendulum', "
                               "'point_mass_maze_reach_bottom_right', 'point_mass_maze_reach_top_right', "
                               "'quadruped_walk', 'relocate', 'walker2d', 'walker_run', 'walker_stand', 'walker_walk']")
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(100))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "o"), "--eval", "lfit", *TOY]) == 2
    assert "no such evaluator" in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_a_provider_that_is_not_installed_offers_no_names(monkeypatch):
    monkeypatch.setattr(evaluators, "PROVIDERS", ("fdq_core.envs.pendulum", "fdq_not_installed.sim"))
    assert sorted(evaluators.available_evaluators()) == ["pendulum"]


@pytest.mark.parametrize("flags,message", [
    (["--eval", "lift"], "--eval lift: the task spec has 19 observations and 7 command axes, the dataset 5 and 2"),
    (["--eval", "pendulum", "--eval-seed", "0"], "--eval-seed 0 equals the training --seed"),
])
def test_an_evaluation_that_cannot_work_stops_before_training(tmp_path, capsys, flags, message):
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(100))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "o"), *flags, *TOY]) == 2
    assert message in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_train_with_eval_lift_logs_a_success_curve_and_reports_best_and_final(tmp_path, capsys):
    """The Lift sim in-process, 1 episode of 5 control steps per evaluation (a toy budget: the point is
    the curve's plumbing, not the policy)."""
    data = write_hdf5(tmp_path / "lift.hdf5", linear_system_dataset(200, obs_dim=19, act_dim=7))
    out = tmp_path / "run"
    assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "12", "--pretrain-rate", "0",
                       "--eval", "lift", "--eval-interval", "6", "--eval-episodes", "1", "--eval-horizon", "5",
                       *TOY]) == 0
    steps, success = read_metrics(out / "metrics.csv")["eval/success_rate"]
    assert list(steps) == [6, 12] and set(success) <= {0.0, 1.0}
    assert list(read_metrics(out / "metrics.csv")["eval/length_mean"][1]) == [5.0, 5.0]  # the horizon given
    summary = json.loads((out / "summary.json").read_text())
    assert summary["eval_metric"] == "eval/success_rate"  # a sim task's "best" is its success rate
    assert summary["best_eval"] == max(success) and summary["best_eval_step"] in (6, 12)
    assert summary["final_eval"] == success[-1]
    assert (out / "policy_best.pt2").exists()
    assert "Success rate" in dict(learning_curve_panels(read_metrics(out / "metrics.csv"), 0))


def test_eval_workers_spread_the_episodes_and_give_the_same_numbers(tmp_path):
    """--eval-workers 2: the episodes run in two worker processes on the exported policy, and every
    evaluation's numbers equal those of the same run evaluated in this process."""
    data = write_hdf5(tmp_path / "lift.hdf5", linear_system_dataset(200, obs_dim=19, act_dim=7))
    series = {}
    for workers in ("1", "2"):
        out = tmp_path / f"run{workers}"
        assert train_main(["--dataset", str(data), "--out", str(out), "--steps", "12", "--pretrain-rate", "0",
                           "--eval", "lift", "--eval-interval", "6", "--eval-episodes", "3", "--eval-horizon", "15",
                           "--eval-workers", workers, *TOY]) == 0
        metrics = read_metrics(out / "metrics.csv")
        series[workers] = {k: v[1].tolist() for k, v in metrics.items() if k.startswith("eval/")}
    assert series["1"]["eval/length_mean"] == [15.0, 15.0]
    assert series["2"] == series["1"]


@pytest.mark.parametrize("flags,message", [
    (["--eval", "pendulum", "--eval-workers", "2"], "--eval-workers 2: pendulum evaluates in this process"),
    (["--eval", "pendulum", "--eval-workers", "0"], "--eval-workers 0: use 1 (this process) or more"),
])
def test_eval_workers_that_cannot_apply_are_refused_before_training(tmp_path, capsys, flags, message):
    from fdq_core.envs.pendulum import FEATURE_NAMES

    data = write_hdf5(tmp_path / "p.hdf5", linear_system_dataset(100, obs_dim=len(FEATURE_NAMES), act_dim=1))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "o"), *flags, *TOY]) == 2
    assert message in one_line_error(capsys)
    assert not (tmp_path / "o").exists()


# --- plots show only what was trained ---------------------------------------------------------------


@pytest.mark.parametrize("rate,joint,plotted", [(0.0, 0.0, False), (0.25, 0.0, True), (0.0, 0.5, True)])
def test_the_dynamics_panel_only_for_a_run_that_trained_the_dynamics_head(tmp_path, rate, joint, plotted):
    params = {"hidden_sizes": [16], **({"joint_loss_weight": joint} if joint else {})}
    trainer = Trainer(TrainConfig(total_steps=20, pretrain_rate=rate, batch_size=32, log_interval=5, progress=False,
                                  algo_params=params), linear_system_dataset(300), tmp_path)
    trainer.run()
    series = read_metrics(tmp_path / "metrics.csv")
    assert "pretrain/heldout_dynamics_mse" in series  # measured either way; plotted only when trained
    assert trainer.dynamics_trained is plotted
    for given in (trainer.dynamics_trained, None):  # the run's own answer, and the one read from its metrics
        assert ("Dynamics MSE" in dict(learning_curve_panels(series, trainer.config.pretrain_steps, given))) is plotted
    assert (tmp_path / "learning_curve.png").stat().st_size > 0


def test_a_plain_function_cannot_be_spread_over_workers():
    from fdq_ros.sim.rollout import make_sim_evaluator

    evaluate = make_sim_evaluator("lift", episodes=2, horizon=3, workers=2)
    with pytest.raises(TypeError, match="needs a policy file"):
        evaluate(lambda obs: np.zeros(7))


def test_set_reads_numbers_as_numbers_however_they_are_written(tmp_path):
    """PyYAML (YAML 1.1) reads 1e-3 without a dot as a string; --set means the number."""
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(300))
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "run"), "--steps", "10", *TOY,
                       "--set", "critic_lr=1e-3", "--set", "actor_lr=2E-4", "--set", "dynamics_target=delta"]) == 0
    recorded = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["algo"]
    assert recorded["critic_lr"] == 0.001 and recorded["actor_lr"] == 0.0002 and recorded["dynamics_target"] == "delta"


def test_rerunning_a_finished_run_says_so_and_rank_explains_its_columns(tmp_path, capsys):
    from fdq_core.cli import rank_main

    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    argv = ["--dataset", str(data), "--out", str(tmp_path / "run"), "--steps", "20", "--batch-size", "32",
            "--no-progress", "--no-monitor", "--set", "hidden_sizes=[16, 16]"]
    assert train_main(argv) == 0
    capsys.readouterr()
    assert train_main(argv) == 0
    assert "finished at step 20 already: nothing trained or written" in capsys.readouterr().err
    assert rank_main(["--dataset", str(data), "--run", str(tmp_path / "run"), "--samples", "100"]) == 0
    out = capsys.readouterr().out
    assert "srank: effective rank" in out and "over 100 dataset transitions" in out


def test_help_shows_the_default_a_tool_sets(capsys):
    """fdq-train's --eval-metric said (default: eval/return_mean) while runs use the evaluator's metric."""
    with pytest.raises(SystemExit):
        train_main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "eval/success_rate for a sim task)" in text and "(default: eval/return_mean)" not in text
    assert "--steps TOTAL_STEPS" in text or "--total-steps TOTAL_STEPS" in text


def test_a_config_file_describes_a_run_whole_and_flags_override_it(tmp_path, capsys):
    """robomimic's habit: one file is the run. A flat file of fdq-train's settings trains; flags override
    it; a run directory's own config.yaml trains another run with the same settings; mistakes are one line."""
    data = tmp_path / "d.hdf5"
    write_hdf5(data, linear_system_dataset(300))
    cfg = tmp_path / "run.yaml"
    cfg.write_text(yaml.safe_dump({"dataset": str(data), "algo": "iql", "total_steps": 20, "batch_size": 32,
                                   "pretrain_rate": 0.25, "progress": False, "monitor": False,
                                   "algo_params": {"hidden_sizes": [16, 16], "temperature": 5.0}}))
    assert train_main(["--config", str(cfg), "--out", str(tmp_path / "a")]) == 0
    saved = yaml.safe_load((tmp_path / "a" / "config.yaml").read_text())
    assert saved["train"]["algo"] == "iql" and saved["train"]["total_steps"] == 20
    assert saved["algo"]["hidden_sizes"] == [16, 16] and saved["algo"]["temperature"] == 5.0
    assert train_main(["--config", str(cfg), "--out", str(tmp_path / "b"), "--steps", "24",
                       "--set", "temperature=3"]) == 0
    saved_b = yaml.safe_load((tmp_path / "b" / "config.yaml").read_text())
    assert saved_b["train"]["total_steps"] == 24 and saved_b["algo"]["temperature"] == 3.0
    # the run's own config.yaml: the same settings again (dataset included), in a new directory
    assert train_main(["--config", str(tmp_path / "a" / "config.yaml"), "--out", str(tmp_path / "c")]) == 0
    saved_c = yaml.safe_load((tmp_path / "c" / "config.yaml").read_text())
    assert saved_c["algo"] == saved["algo"]  # every algorithm setting pinned, so its algo_params lists them all
    assert {k: v for k, v in saved_c["train"].items() if k != "algo_params"} == \
        {k: v for k, v in saved["train"].items() if k != "algo_params"}
    capsys.readouterr()
    (tmp_path / "bad.yaml").write_text("totl_steps: 5\n")
    assert train_main(["--config", str(tmp_path / "bad.yaml"), "--dataset", str(data), "--out", str(tmp_path / "d")]) == 2
    assert "unknown setting(s) totl_steps" in one_line_error(capsys)
    assert train_main(["--config", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "d")]) == 2
    assert "cannot read it" in one_line_error(capsys)
    assert not (tmp_path / "d").exists()


def test_list_settings_shows_every_setting_of_each_algorithm_with_its_default(capsys):
    """`fdq-train --algo A --list-settings`: every field of A's config (the --set names), its default as
    the algorithm uses it, and needs no dataset or output folder."""
    import dataclasses

    from fdq_core.algos import ALGORITHMS, algorithm_class
    from fdq_core.cli import train_main

    for algo in sorted(ALGORITHMS):
        assert train_main(["--algo", algo, "--list-settings"]) == 0
        out = capsys.readouterr().out
        cls = algorithm_class(algo).config_class
        rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1] for line in out.splitlines()[3:]}
        assert set(rows) == {f.name for f in dataclasses.fields(cls)}, algo
        defaults = cls()
        for f in dataclasses.fields(cls):
            value = getattr(defaults, f.name)
            shown = rows[f.name]
            assert shown == ("not set" if value is None else ("true" if value else "false") if isinstance(value, bool) else
                             "[" + ", ".join(map(str, value)) + "]" if isinstance(value, (list, tuple)) else
                             '""' if value == "" else str(value)), (algo, f.name, shown)


def test_a_bug_while_training_keeps_its_traceback(tmp_path, monkeypatch, capsys):
    """run_tool turns bad input into one line; a TypeError once training runs is a bug, not bad input: it
    propagates (a TypeError while the settings are being built is a setting of the wrong type: one line)."""
    data = write_hdf5(tmp_path / "d.hdf5", linear_system_dataset(200))

    def broken(self):
        raise TypeError("a bug in the training loop")

    monkeypatch.setattr(Trainer, "run", broken)
    with pytest.raises(TypeError, match="a bug in the training loop"):
        train_main(["--dataset", str(data), "--out", str(tmp_path / "run"), "--steps", "4", "--no-progress"])

    def bad_setting(self, *args, **kwargs):
        raise TypeError("hidden_sizes must be a list of ints")

    monkeypatch.setattr(Trainer, "__init__", bad_setting)
    assert train_main(["--dataset", str(data), "--out", str(tmp_path / "run2"), "--steps", "4", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "fdq-train: error: hidden_sizes must be a list of ints"
