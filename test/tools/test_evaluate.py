"""Closed-loop evaluation: sim arm + policy node over topics, one process and separate processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from bag_check import metadata, read_rosbags

from fdq_ros.nodes.runtime import child_env
from fdq_ros.sim.arm import episode_seed

REPO = Path(__file__).resolve().parents[2]
SEED = 5
HORIZON = 12


THREADS = {}


@pytest.fixture(scope="module")
def one_process(policy_path, tmp_path_factory):
    import torch

    from fdq_ros.tools.evaluate import EvalConfig, evaluate_policy

    torch.set_num_threads(2)
    THREADS["before"] = torch.get_num_threads()

    out = tmp_path_factory.mktemp("eval")
    info = evaluate_policy(EvalConfig(str(policy_path), "lift", episodes=1, seed=SEED, horizon=HORIZON, out=str(out)),
                           domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    THREADS["after"] = torch.get_num_threads()
    return info, out


def _episode_key(e):
    return (e["episode"], e["seed"], e["success"], e["length"], e["return"], e["shaped_return"])


def test_one_episode_closed_loop_in_one_process(one_process, spec):
    info, out = one_process
    assert info["mode"] == "one_process" and info["task"] == "lift"
    [ep] = info["per_episode"]
    assert ep["episode"] == 0 and ep["seed"] == episode_seed(SEED, 0) and ep["run_seed"] == SEED
    # A barely trained policy does not lift the cube in 12 steps: the horizon ends the episode.
    assert ep["length"] == HORIZON and ep["truncated"] and not ep["terminated"] and not ep["success"]
    assert ep["return"] == 0.0 and ep["shaped_return"] > 0.0  # shaped reward: reaching term
    # Every step went through the policy node's command topic into the sim.
    assert info["sim_counts"]["applied"] == HORIZON
    assert info["sim_counts"]["rejected"] == 0
    d = info["policy_diagnostics"]
    assert d["commands"] >= HORIZON and d["skipped_observations"] == 0 and d["dropped_nonfinite_actions"] == 0
    assert d["inference_backend"] == "numpy"
    # The in-process policy node ran with 1 torch thread; the caller's setting is restored.
    assert THREADS["after"] == THREADS["before"]


def test_eval_info_json_contents_and_plot(one_process):
    info, out = one_process
    on_disk = json.loads((out / "eval_info.json").read_text())
    assert on_disk["per_episode"] == info["per_episode"]
    agg = on_disk["aggregated"]
    assert agg["episodes"] == 1 and agg["success_rate"] == 0.0 and agg["successes"] == 0
    assert agg["length_mean"] == HORIZON and agg["return_mean"] == 0.0
    assert agg["shaped_return_mean"] == pytest.approx(info["per_episode"][0]["shaped_return"])
    assert agg["steps"] == HORIZON and agg["steps_per_s"] > 0
    for key in ("policy", "task_spec_fingerprint", "seed", "horizon", "mode", "created_utc"):
        assert key in on_disk, key
    assert (out / "eval.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temporary files left behind"


def test_separate_processes_with_a_bag_give_the_same_episode(one_process, policy_path, tmp_path):
    from fdq_ros.tools.evaluate import EvalConfig, evaluate_policy

    bag = tmp_path / "eval_bag"
    info = evaluate_policy(EvalConfig(str(policy_path), episodes=1, seed=SEED, horizon=HORIZON, out=str(tmp_path / "eval"),
                                      record_bag=str(bag), processes=True), domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    assert info["mode"] == "processes"
    assert info["exit_codes"] == {"sim_arm": 0, "policy": 0}  # both stopped cleanly on SIGINT
    # Deterministic lock-step: the same episode, step for step, whichever way the nodes are run.
    assert [_episode_key(e) for e in info["per_episode"]] == [_episode_key(e) for e in one_process[0]["per_episode"]]
    assert int(info["policy_diagnostics"]["commands"]) >= HORIZON
    msgs, counts = read_rosbags(bag)
    assert counts["/fdq/task_state"] == HORIZON + 1  # the reset state and one per step
    assert counts["/fdq/command"] >= HORIZON
    assert metadata(bag)["message_count"] == sum(counts.values())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".fdq_eval")], "work directory left behind"


def test_in_process_trainer_evaluator_matches_the_topic_evaluation(one_process, policy_path):
    from fdq_core.inference import LoadedPolicy
    from fdq_ros.sim.rollout import evaluate_policy_fn, make_sim_evaluator, make_trainer_evaluator

    assert make_trainer_evaluator is make_sim_evaluator

    policy = LoadedPolicy(policy_path)
    res = evaluate_policy_fn(policy, "lift", episodes=1, seed=SEED, horizon=HORIZON)
    assert [_episode_key(e) for e in res["per_episode"]] == [_episode_key(e) for e in one_process[0]["per_episode"]]
    evaluator = make_sim_evaluator("lift", episodes=2, seed=SEED, horizon=5)
    m1 = evaluator(policy)
    m2 = evaluator(policy)  # the simulator is reused and the episodes are the same every call
    assert m1 == m2
    assert set(m1) >= {"eval/success_rate", "eval/return_mean", "eval/shaped_return_mean", "eval/length_mean"}
    assert m1["eval/length_mean"] == 5.0 and all(isinstance(v, float) for v in m1.values())


def test_cli_refuses_a_mismatching_task_and_a_missing_policy(policy_path, tmp_path, capsys):
    from fdq_ros.tools.evaluate import main

    assert main(["--policy", str(policy_path), "--task", "can", "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "do not match" in err and "can.yaml" in err and str(policy_path) in err
    assert main(["--policy", str(tmp_path / "missing.pt2"), "--out", str(tmp_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "eval_info.json").exists()




def test_evaluate_console_script_with_params_file(policy_path, tmp_path):
    out = tmp_path / "eval"
    params = tmp_path / "evaluate.yaml"
    params.write_text(yaml.safe_dump({"evaluate": {"ros__parameters": {
        "policy": str(policy_path), "episodes": 1, "seed": SEED, "horizon": 3, "out": str(out)}}}))
    proc = subprocess.run([sys.executable, "-m", "fdq_ros.tools.evaluate", "--ros-args", "--params-file", str(params)],
                          env=child_env(), cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "success rate 0.0% (0/1, 95% Wilson interval [0, 79]%)" in proc.stdout
    info = json.loads((out / "eval_info.json").read_text())
    assert info["per_episode"][0]["length"] == 3 and info["seed"] == SEED


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.parametrize("sig,processes", [(signal.SIGINT, False), (signal.SIGTERM, True)])
def test_evaluate_stops_cleanly_on_sigint_and_sigterm_and_writes_nothing(policy_path, tmp_path, sig, processes):
    """One shutdown rule: either signal stops it, exit 128 + the signal, no output folder, no child left."""
    out = tmp_path / "eval"
    proc = subprocess.Popen([sys.executable, "-m", "fdq_ros.tools.evaluate", "--policy", str(policy_path), "--episodes",
                             "50", "--out", str(out), *(["--processes"] if processes else [])], env=child_env(),
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, children = [], []
    try:
        if processes:  # wait until the sim arm and policy processes run
            import time

            deadline = time.monotonic() + 120
            while len(children) < 2 and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
                children = _children(proc.pid)
        else:
            for line in proc.stdout:  # wait until the sim runs
                lines.append(line)
                if "[policy]" in line:
                    break
        proc.send_signal(sig)
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    output = "".join(lines) + rest
    assert proc.returncode == 128 + sig, output
    assert f"evaluate: interrupted ({sig.name}); nothing written" in output and "Traceback" not in output, output
    assert not out.exists(), "an interrupted evaluation left its output folder"
    assert not processes or len(children) == 2, output
    assert all(not Path(f"/proc/{c}").exists() or "zombie" in Path(f"/proc/{c}/status").read_text()
               for c in children), "a child process outlived the evaluation"


def test_a_signal_while_a_child_starts_still_stops_that_child(policy_path, tmp_path, monkeypatch, capfd):
    """SIGTERM landing inside subprocess.Popen, after the fork: the child must still be noted and stopped
    (a child started but not yet noted was left running once in CI)."""
    from fdq_ros.tools.evaluate import main

    started: list[subprocess.Popen] = []

    class SignalledPopen(subprocess.Popen):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            started.append(self)
            signal.raise_signal(signal.SIGTERM)  # the handler runs here, before the caller has the object

    monkeypatch.setattr(subprocess, "Popen", SignalledPopen)
    out = tmp_path / "eval"
    try:
        code = main(["--policy", str(policy_path), "--episodes", "1", "--processes", "--out", str(out)])
    finally:
        leaked = [p for p in started if p.poll() is None]
        for p in leaked:
            p.kill()
            p.wait()
    assert code == 143, capfd.readouterr().err
    assert len(started) == 1 and not leaked, "the child started when the signal came outlived the evaluation"
    assert not out.exists()


def test_a_failed_evaluation_leaves_no_output_folder(policy_path, tmp_path, capfd):
    from fdq_ros.tools.evaluate import main

    out = tmp_path / "new" / "eval"
    # a loop that stalls at once (no task state within 0 s) must not leave the folder it would write to
    assert main(["--policy", str(policy_path), "--episodes", "1", "--horizon", "50", "--stall-timeout-s", "0",
                 "--out", str(out)]) == 2
    err = capfd.readouterr().err  # capfd: the sim arm needs a real stdout
    assert "the lock-step loop stalled with policy" in err and str(policy_path) in err, err
    assert not (tmp_path / "new").exists()


def test_a_successful_episode_is_tallied_as_success_with_sparse_return_one(spec):
    """The scripted expert (noise-free) lifts the cube: success ends the episode, sparse return 1."""
    from fdq_ros.sim.experts import LiftExpert
    from fdq_ros.sim.rollout import evaluate_policy_fn

    expert = LiftExpert()
    slices = spec.feature_slices

    def policy_fn(obs):
        return expert.act({name: np.asarray(obs[sl], dtype=np.float64) for name, sl in slices.items()})

    res = evaluate_policy_fn(policy_fn, spec, episodes=1, seed=SEED, horizon=150)
    [ep] = res["per_episode"]
    assert ep["success"] and ep["terminated"] and not ep["truncated"], ep
    assert ep["sparse_return"] == 1.0 and ep["return"] == 1.0 and 10 < ep["length"] < 150
    assert res["aggregated"]["success_rate"] == 1.0



@pytest.mark.parametrize("processes", [False, True], ids=["one_process", "processes"])
def test_a_policy_that_commands_nan_is_named_at_once_not_after_a_stall(spec, policy_path, tmp_path, capfd, processes):
    """Before: the policy node dropped every NaN command, and fdq-evaluate reported a stalled loop only
    after its timeout. Now the first dropped command ends the evaluation in one line, exit 2."""
    from policy_helpers import nan_policy_file

    from fdq_ros.tools.evaluate import main

    bad = nan_policy_file(spec, policy_path, tmp_path / "nan.pt2")
    out = tmp_path / "eval"
    argv = ["--policy", str(bad), "--episodes", "2", "--horizon", "20", "--stall-timeout-s", "300", "--out", str(out)]
    assert main(argv + (["--processes"] if processes else [])) == 2
    err = capfd.readouterr().err
    assert f"evaluate: error: policy {bad} commanded NaN or infinite values" in err, err
    assert "stalled" not in err and not out.exists()


def test_a_spec_name_that_is_a_path_is_refused_before_anything_is_written(policy_path, tmp_path, capfd):
    """Before: a spec named '../x' made `--processes` write `<name>_task_spec.yaml` outside its temp folder."""
    from fdq_ros.spec.task_spec import load_task_spec
    from fdq_ros.tools.evaluate import main

    raw = dict(load_task_spec("lift").raw, name="../../escaped")
    spec_file = tmp_path / "spec" / "hostile.yaml"
    spec_file.parent.mkdir()
    spec_file.write_text(yaml.safe_dump(raw, sort_keys=False))
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["--policy", str(policy_path), "--task", str(spec_file), "--episodes", "1", "--processes",
                 "--out", str(tmp_path / "eval")]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "name: '../../escaped' is not a task name" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
