"""Online off-policy training (fdq_core/online.py, `fdq-train-online`): it learns, its pretraining
variants do what App. A says, a resumed run equals an uninterrupted one, and bad input is one line."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from fdq_core.checkpoints import read_checkpoint
from fdq_core.data.hdf5 import read_hdf5, write_hdf5
from fdq_core.envs import gym_tasks, pendulum
from fdq_core.inference import LoadedPolicy
from fdq_core.online import OnlineConfig, OnlineError, OnlineTrainer

TINY = {"hidden_sizes": [32, 32]}


def tiny(**overrides) -> OnlineConfig:
    """Pendulum (200-step episodes), small nets and batches: a few seconds per run."""
    base = dict(algo="td3", env="pendulum", total_steps=900, start_steps=250, batch_size=32, log_interval=75,
                eval_interval=300, eval_episodes=1, checkpoint_interval=200, progress=False, algo_params=dict(TINY))
    return OnlineConfig(**{**base, **overrides})


def rows(path):
    """metrics.csv rows without the one timing metric."""
    with open(path) as f:
        return [r for r in csv.DictReader(f) if r["metric"] != "charts/steps_per_s"]


def actor_weights(run):
    return read_checkpoint(run / "checkpoint.pt")["algo"]["actor"]


@pytest.mark.parametrize(("algo", "pretrain", "start_steps", "stop_at", "intrinsic"), [
    ("td3", "none", 250, 650, "none"),  # stopped in the RL phase: resumes from the checkpoint at 600
    ("sac", "random", 450, 500, "none"),  # Algorithm 2, stopped after the switch: resumes inside the random phase (400)
    ("td3", "none", 250, 650, "rnd"),  # reward-free exploration: the explorer's networks and statistics resume too
    ("sac", "none", 250, 650, "icm"),
    ("td3", "none", 250, 650, "smm"),  # skill-conditioned: each episode's skill is drawn again on resume
    ("td3", "none", 250, 650, "diayn"),
    ("td3", "none", 250, 650, "proto"),  # its candidate queue and draws resume too
])
def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path, algo, pretrain, start_steps, stop_at, intrinsic):
    config = tiny(algo=algo, pretrain=pretrain, start_steps=start_steps, intrinsic=intrinsic)
    whole = OnlineTrainer(config, tmp_path / "whole").run()
    assert whole.finished and whole.step == 900

    holder: dict = {}

    def stop_at_step(progress):
        if progress["step"] >= stop_at:
            holder["trainer"].request_stop()

    holder["trainer"] = OnlineTrainer(config, tmp_path / "cut", on_progress=stop_at_step)
    cut = holder["trainer"].run()
    kept = read_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"]
    assert not cut.finished and cut.step == kept and kept < stop_at  # checkpoints are taken at episode ends
    assert kept % 200 == 0
    resumed = OnlineTrainer(config, tmp_path / "cut").run()
    assert resumed.finished and resumed.final_metrics == {**whole.final_metrics, "charts/steps_per_s":
                                                           resumed.final_metrics["charts/steps_per_s"]}
    assert rows(tmp_path / "cut" / "metrics.csv") == rows(tmp_path / "whole" / "metrics.csv")
    for key, value in actor_weights(tmp_path / "whole").items():
        assert torch.equal(value, actor_weights(tmp_path / "cut")[key]), key
    a, b = read_hdf5(tmp_path / "whole" / "replay.hdf5"), read_hdf5(tmp_path / "cut" / "replay.hdf5")
    assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)


def test_a_deepmind_control_run_resumes_with_its_simulator_states(tmp_path):
    """ExoRL's point-mass maze with DIAYN: the states kept for relabelling survive a stop and resume."""
    from fdq_core.data.hdf5 import read_column

    config = tiny(env="point_mass_maze_reach_top_right", intrinsic="diayn", total_steps=2300, start_steps=1000,
                  checkpoint_interval=1000, eval_interval=0, log_interval=100)
    OnlineTrainer(config, tmp_path / "whole").run()
    holder: dict = {}

    def stop_at_step(progress):
        if progress["step"] >= 1500:
            holder["trainer"].request_stop()

    holder["trainer"] = OnlineTrainer(config, tmp_path / "cut", on_progress=stop_at_step)
    assert not holder["trainer"].run().finished
    assert OnlineTrainer(config, tmp_path / "cut").run().finished
    whole, cut = (read_column(tmp_path / run / "replay.hdf5", "next_physics") for run in ("whole", "cut"))
    assert whole.shape == (2300, 4) and np.array_equal(whole, cut)
    replay = read_hdf5(tmp_path / "cut" / "replay.hdf5")
    # the point mass's state is its observation: each row's stored state is that of its s'
    np.testing.assert_allclose(whole, replay.next_observations, atol=1e-6)


def test_the_replay_file_is_the_buffer_in_collection_order(tmp_path):
    OnlineTrainer(tiny(total_steps=500), tmp_path).run()
    replay = read_hdf5(tmp_path / "replay.hdf5")
    assert len(replay) == 500
    # Pendulum's 200-step time limit: timeouts at 199 and 399, and the open last episode ends in one
    assert list(np.nonzero(replay.timeouts)[0]) == [199, 399, 499] and not replay.terminals.any()
    # consecutive rows of an episode chain: s'_t = s_{t+1}
    assert np.array_equal(replay.next_observations[:199], replay.observations[1:200])
    assert np.all(np.abs(replay.actions[:250]) <= 1.0)
    assert json.loads((tmp_path / "summary.json").read_text())["episodes"] == 2


def test_vanilla_collects_its_random_steps_without_updates_and_algorithm_2_pretrains_on_them(tmp_path):
    """The variants take the same environment steps; only the random phase's dynamics steps differ."""
    vanilla = OnlineTrainer(tiny(total_steps=400), tmp_path / "v")
    vanilla.run()
    random = OnlineTrainer(tiny(total_steps=400, pretrain="random"), tmp_path / "r")
    random.run()
    assert vanilla.pretrain_done == 0 and random.pretrain_done == 250 - 32 + 1  # once the buffer holds a batch
    names = {r["metric"] for r in rows(tmp_path / "r" / "metrics.csv") if int(r["step"]) <= 250}
    assert "pretrain/dynamics_loss" in names
    assert not any(r["metric"].startswith(("pretrain/", "losses/")) for r in rows(tmp_path / "v" / "metrics.csv")
                   if int(r["step"]) <= 250)
    a, b = read_hdf5(tmp_path / "v" / "replay.hdf5"), read_hdf5(tmp_path / "r" / "replay.hdf5")
    assert np.array_equal(a.actions[:250], b.actions[:250])  # the same random actions, the same states


def test_algorithm_3_pretrains_on_the_dataset_before_the_first_step(tmp_path):
    data = write_hdf5(tmp_path / "p.hdf5", pendulum.collect_dataset(episodes_per_level=2, seed=3))
    config = tiny(total_steps=300, pretrain="dataset", pretrain_dataset=str(data), pretrain_steps=200)
    untrained = OnlineTrainer(config, tmp_path / "unused")
    batch = untrained.pretrain_data.sample(512)
    before = untrained.algo.dynamics_mse(batch)
    trainer = OnlineTrainer(config, tmp_path / "run")
    trainer._pretrain_on_dataset(trainer_logger := _NullLogger())
    assert trainer.pretrain_done == 200 and trainer.algo.dynamics_mse(batch) < 0.5 * before
    assert trainer_logger.rows[0][0] == 0 and "pretrain/dynamics_loss" in trainer_logger.rows[0][1]
    result = OnlineTrainer(config, tmp_path / "whole").run()
    assert result.finished
    summary = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert summary["pretrain"] == "dataset" and summary["pretrain_steps"] == 200


class _NullLogger:
    def __init__(self):
        self.rows = []

    def log(self, step, metrics):
        self.rows.append((step, metrics))


def test_the_joint_loss_trains_the_dynamics_head_throughout(tmp_path):
    OnlineTrainer(tiny(total_steps=400, algo_params={**TINY, "joint_loss_weight": 1.0}), tmp_path).run()
    assert any(r["metric"] == "losses/dynamics_loss" and int(r["step"]) > 250 for r in rows(tmp_path / "metrics.csv"))


@pytest.mark.parametrize(("overrides", "message"), [
    ({"algo": "td3_bc"}, "not an online algorithm"),
    ({"pretrain": "dataset"}, "needs pretrain_dataset"),
    ({"pretrain_dataset": "x.hdf5"}, "only read with pretrain 'dataset'"),
    ({"start_steps": 900}, "start_steps must be in"),
    ({"eval_seed": 0}, "evaluate on other episodes than training's"),
    ({"eval_seed": 1_000_003}, "evaluate on other episodes than training's"),
    ({"env": "ant"}, "unknown task"),
    ({"intrinsic": "apt"}, "intrinsic must be none or one of"),
    ({"intrinsic": "smm", "pretrain": "dataset", "pretrain_dataset": "x.hdf5"}, "conditions the agent on a skill"),
])
def test_settings_that_cannot_run_are_refused(overrides, message):
    with pytest.raises((OnlineError, gym_tasks.TaskError), match=message):
        tiny(**overrides)


def test_a_checkpoint_of_other_settings_is_refused(tmp_path):
    stop = {}
    trainer = OnlineTrainer(tiny(), tmp_path, on_progress=lambda p: p["step"] >= 450 and stop["t"].request_stop())
    stop["t"] = trainer
    trainer.run()
    with pytest.raises(OnlineError, match="different batch_size"):
        OnlineTrainer(tiny(batch_size=64), tmp_path).run()


def test_a_finished_run_given_more_steps_goes_on_from_its_end(tmp_path):
    """The expert runs' case: a run that ended too weak is extended, not redone. Its buffer (full at the
    old budget) keeps every transition in order, the episode open at the old end is cut there as a
    timeout, and the metrics go on; a shorter budget is refused."""
    OnlineTrainer(tiny(total_steps=500), tmp_path / "short").run()
    before = read_hdf5(tmp_path / "short" / "replay.hdf5")
    short_rows = rows(tmp_path / "short" / "metrics.csv")
    extended = OnlineTrainer(tiny(total_steps=700), tmp_path / "short").run()
    assert extended.finished and extended.step == 700
    after = read_hdf5(tmp_path / "short" / "replay.hdf5")
    assert len(after) == 700 and np.array_equal(after.observations[:500], before.observations)
    assert list(np.nonzero(after.timeouts)[0]) == [199, 399, 499, 699]
    assert rows(tmp_path / "short" / "metrics.csv")[: len(short_rows)] == short_rows
    assert max(int(r["step"]) for r in rows(tmp_path / "short" / "metrics.csv")) == 700
    assert json.loads((tmp_path / "short" / "summary.json").read_text())["total_steps"] == 700
    with pytest.raises(OnlineError, match="extended, not shortened"):
        OnlineTrainer(tiny(total_steps=600), tmp_path / "short").run()


def test_an_online_run_directory_another_process_trains_in_is_refused(tmp_path):
    from fdq_core.atomic import RunDirBusyError, hold_run_dir

    with hold_run_dir(tmp_path), pytest.raises(RunDirBusyError, match="another process is training"):
        OnlineTrainer(tiny(), tmp_path).run()
    assert not (tmp_path / "checkpoint.pt").exists()


def cli(*args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.getcwd(), *sys.path])}
    code = "import sys; from fdq_core.cli import train_online_main; sys.exit(train_online_main())"
    return subprocess.Popen([sys.executable, "-c", code, *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_cli_a_dataset_of_another_task_is_one_line_and_nothing_is_written(tmp_path):
    lift_sized = write_hdf5(tmp_path / "d.hdf5", pendulum.collect_dataset(episodes_per_level=1)
                            .subset(np.arange(100)))
    lift_sized_path = tmp_path / "wrong.hdf5"
    data = read_hdf5(lift_sized)
    data.observations = np.hstack([data.observations, data.observations])
    data.next_observations = np.hstack([data.next_observations, data.next_observations])
    data.feature_names = []
    write_hdf5(lift_sized_path, type(data)(data.observations, data.actions, data.rewards, data.next_observations,
                                           data.terminals, data.timeouts))
    for extra, message in ((["--pretrain-dataset", str(lift_sized_path)], "has 6 observations and 1 actions"),
                           (["--pretrain-dataset", str(tmp_path / "missing.hdf5")], "not found")):
        proc = cli("--env", "pendulum", "--pretrain", "dataset", *extra, "--out", str(tmp_path / "run"))
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and message in err, err
        assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_a_signal_keeps_the_last_checkpoint_and_a_rerun_finishes(tmp_path, sig):
    out = tmp_path / "run"
    args = ["--env", "pendulum", "--algo", "td3", "--steps", "100000", "--start-steps", "200", "--batch-size", "32",
            "--checkpoint-interval", "200", "--eval-interval", "0", "--eval-episodes", "1", "--no-progress",
            "--set", "hidden_sizes=[32,32]", "--out", str(out)]
    proc = cli(*args)
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.pt").exists():
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "slow"
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    step = read_checkpoint(out / "checkpoint.pt")["step"]
    assert proc.returncode == 128 + sig and "Traceback" not in err, err
    assert err.strip().endswith(f"fdq-train-online: interrupted ({sig.name}); checkpoint at step {step} kept: run "
                                "the same command again to resume"), err
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")], "a temp file was left behind"
    args[args.index("100000")] = str(step + 300)
    proc = cli(*args)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "different total_steps" in err  # another budget is another run


def test_evaluation_is_seeded_and_scores_are_normalised_where_references_exist():
    rng_free = lambda obs: np.zeros(1)  # noqa: E731
    a = gym_tasks.evaluate("pendulum", rng_free, episodes=2, seed=5)
    b = gym_tasks.evaluate("pendulum", rng_free, episodes=2, seed=5)
    assert a == b and a["eval/episode_length"] == 200 and "eval/normalized_score" not in a
    task = gym_tasks.GymTask("t", "Pendulum-v1", random_return=-100.0, expert_return=300.0)
    assert task.normalized_score(-100.0) == 0.0 and task.normalized_score(300.0) == 100.0


def test_a_locomotion_evaluator_refuses_a_policy_of_other_sizes():
    from fdq_core.evaluators import EvaluatorError, find_evaluator

    spec = find_evaluator("hopper")
    with pytest.raises(EvaluatorError, match="Hopper-v5 has 11 observations and 3 actions"):
        spec.make(episodes=1, seed=1000, horizon=0, obs_dim=17, act_dim=6)
    evaluate = spec.make(episodes=1, seed=1000, horizon=0, obs_dim=11, act_dim=3)
    assert evaluate(lambda obs: np.zeros(3))["eval/episode_length"] > 0


@pytest.fixture(scope="module")
def learned_run(tmp_path_factory):
    """Online SAC on Pendulum, 5,000 steps (1,000 random), evaluated every 500 steps."""
    out = tmp_path_factory.mktemp("sac_pendulum")
    config = OnlineConfig(algo="sac", env="pendulum", total_steps=5000, start_steps=1000, eval_interval=500,
                          eval_episodes=5, log_interval=500, progress=False,
                          algo_params={"hidden_sizes": [64, 64], "init_temperature": 0.1,
                                       "critic_lr": 1e-3, "actor_lr": 1e-3})
    return out, OnlineTrainer(config, out).run()


@pytest.mark.slow
def test_online_sac_learns_pendulum_at_a_toy_budget(learned_run):
    """The untrained policy scores about -1,200 to -1,500 at the end of the random phase; SAC must end
    above -400 (it ended near -145 for seeds 0-2 when this was written)."""
    out, result = learned_run
    curve = [float(r["value"]) for r in rows(out / "metrics.csv") if r["metric"] == "eval/return_mean"]
    assert len(curve) == 10 and curve[1] < -900, curve  # step 1000: the end of the random phase
    assert result.final_metrics["eval/return_mean"] > -400, curve


@pytest.mark.slow
def test_the_d4rl_recipe_makes_its_five_datasets_from_a_run(learned_run, tmp_path):
    from fdq_experiments.d4rl_recipe import KINDS, RecipeConfig, make_datasets

    out, _ = learned_run
    record = make_datasets(out, tmp_path, RecipeConfig(size=2000, seed=0, reference_episodes=3))
    sets = record["datasets"]
    assert sorted(sets) == sorted(KINDS)
    for kind in ("random", "medium", "expert"):
        assert sets[kind]["transitions"] == len(read_hdf5(tmp_path / f"pendulum-{kind}.hdf5")) == 2000
    assert sets["medium-expert"]["transitions"] == 4000
    medium_replay = read_hdf5(tmp_path / "pendulum-medium-replay.hdf5")
    replay = read_hdf5(out / "replay.hdf5")
    assert len(medium_replay) == record["medium_step"] < 5000  # the buffer until the medium evaluation
    assert np.array_equal(medium_replay.observations, replay.observations[: record["medium_step"]])
    assert sets["random"]["return_mean"] < sets["medium"]["return_mean"] < sets["expert"]["return_mean"], sets
    assert json.loads((tmp_path / "recipe.json").read_text())["medium_step"] == record["medium_step"]
    refs = record["references"]  # the expert's deterministic return over the evaluation episodes: its last eval
    assert refs["episodes"] == 3 and refs["random_return"] < refs["expert_return"]
    policy = LoadedPolicy(out / "policy.pt2", backend="torch")
    assert refs["expert_return"] == gym_tasks.evaluate("pendulum", policy, episodes=3, seed=1000)["eval/return_mean"]


def test_the_online_study_runs_every_variant_resumes_and_reports(tmp_path, capsys):
    from fdq_experiments.online_study import main as study

    data = write_hdf5(tmp_path / "p.hdf5", pendulum.collect_dataset(episodes_per_level=1, seed=4))
    out = tmp_path / "online"
    argv = ["run", "--envs", "pendulum", "--algos", "td3", "--variants", "vanilla,random,dataset,joint",
            "--seeds", "0,1", "--steps", "500", "--start-steps", "300", "--pretrain-steps", "50",
            "--pretrain-datasets", f"pendulum={data}", "--eval-interval", "250", "--eval-episodes", "1",
            "--workers", "1", "--out", str(out)]
    assert study(argv) == 0
    results = {(json.loads(p.read_text())["cell"]["variant"], json.loads(p.read_text())["cell"]["seed"]):
               json.loads(p.read_text()) for p in out.rglob("result.json")}
    assert sorted(results) == sorted((v, s) for v in ("vanilla", "random", "dataset", "joint") for s in (0, 1))
    assert {v: r["pretrain_steps"] for (v, _), r in results.items()} == {
        "vanilla": 0, "random": 300 - 256 + 1, "dataset": 50, "joint": 0}  # Alg. 2: once the buffer holds a batch
    for r in results.values():
        assert r["curve"]["step"] == [250, 500] and r["final_return"] == r["curve"]["return"][-1]
        assert r["best_return"] == max(r["curve"]["return"])
    capsys.readouterr()
    assert study(argv) == 0 and "0 runs to do" in capsys.readouterr().out
    rows = json.loads((out / "report" / "results.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["vanilla", "random", "dataset", "joint"]
    random_row = rows[1]
    assert random_row["diffs"] == [results[("random", s)]["final_return"] - results[("vanilla", s)]["final_return"]
                                   for s in (0, 1)]
    assert (out / "report" / "learning_curves.png").stat().st_size > 1000
    for bad, message in ((["--variants", "alg2"], "unknown ['alg2']"),
                         (["--variants", "dataset", "--pretrain-datasets", ""], "needs --pretrain-datasets")):
        capsys.readouterr()
        assert study(["run", "--envs", "pendulum", *bad, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err, err
        assert not (tmp_path / "bad").exists()


def test_the_online_report_shows_the_normalised_score_where_the_task_has_references():
    from fdq_experiments.online_study import aggregate, markdown_table

    def run(task: str, variant: str, seed: int, final: float, normalized: float | None) -> dict:
        return {"cell": {"condition": task, "algo": "sac", "variant": variant, "seed": seed}, "final_return": final,
                "best_return": final, "final_normalized": normalized, "total_steps": 100, "eval_episodes": 1,
                "wall_s": 1.0}

    rows = aggregate([run("hopper", "vanilla", 0, 100.0, 3.0), run("hopper", "vanilla", 1, 300.0, 9.0),
                      run("pendulum", "vanilla", 0, -900.0, None)])
    assert [(r["task"], r["final_normalized_mean"], r["final_normalized_std"]) for r in rows] == [
        ("hopper", 6.0, 3.0), ("pendulum", None, None)]
    table = markdown_table(rows)
    assert "| hopper | sac | vanilla | 100 | 2 | 200 ± 100 | 6.0 ± 3.0 |" in table
    assert "| pendulum | sac | vanilla | 100 | 1 | -900 ± 0 | - |" in table


def test_the_online_studys_default_variants_need_no_dataset(tmp_path):
    """`fdq-online-study run --envs hopper --out runs/online` (the README's row) exited 2 asking for
    --pretrain-datasets: by default Alg. 3 joins only where every env has its dataset."""
    from fdq_experiments.online_study import study_variants

    assert study_variants("", ["hopper"], {}) == ["vanilla", "random"]
    assert study_variants("", ["hopper", "halfcheetah"], {"hopper": "h.hdf5"}) == ["vanilla", "random"]
    assert study_variants("", ["hopper"], {"hopper": "h.hdf5"}) == ["vanilla", "random", "dataset"]
    assert study_variants("vanilla,joint", ["hopper"], {}) == ["vanilla", "joint"]
