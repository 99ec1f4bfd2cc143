"""The monitor's detection study: perturbed worlds in the sim (each changes what it names, per
episode reproducibly), the rollout hook that sees what a node sees, the statistics, and
fdq-monitor-study end to end on a toy run (table, plot, cache, one-line refusals)."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest

from fdq_experiments.monitor_study import auroc, first_crossing, main, running_mean
from fdq_ros.sim.perturbations import (
    ObjectMass,
    Perturbation,
    parse_perturbation,
    parse_perturbations,
)


@pytest.fixture(scope="module")
def arm():
    from fdq_ros.sim.arm import RobosuiteArm
    from fdq_ros.spec.task_spec import load_task_spec

    arm = RobosuiteArm(load_task_spec("lift"), horizon=20, seed=1000)
    yield arm
    arm.close()


def _reset(arm, perturbation, episode=0):
    arm.reset(1000, episode)
    perturbation.after_reset(arm, np.random.default_rng(episode))


def test_model_perturbations_scale_the_unperturbed_model_at_every_reset(arm, spec):
    model = arm.env.sim.model
    body = model.body_name2id(arm.env.cube.root_body)
    geom = model.geom_name2id(arm.env.cube.contact_geoms[0])
    pad = model.geom_name2id("gripper0_right_finger1_pad_collision")  # the larger coefficient of a contact wins
    mass, friction, pad_friction = (float(model.body_mass[body]), float(model.geom_friction[geom, 0]),
                                    float(model.geom_friction[pad, 0]))
    kp = np.array(arm.env.robots[0].part_controllers["right"].kp, dtype=np.float64)
    kd = np.array(arm.env.robots[0].part_controllers["right"].kd, dtype=np.float64)
    for _ in range(2):  # scales apply to the model as built, not to an already scaled one
        _reset(arm, parse_perturbation("mass=4", spec))
        _reset(arm, parse_perturbation("friction=0.5", spec))
    assert model.body_mass[body] == pytest.approx(4 * mass)
    assert model.geom_friction[geom, 0] == pytest.approx(0.5 * friction)
    assert model.geom_friction[pad, 0] == pytest.approx(0.5 * pad_friction)
    _reset(arm, parse_perturbation("gain=0.25", spec))  # the controller is rebuilt at reset: scaled again
    controller = arm.env.robots[0].part_controllers["right"]
    np.testing.assert_allclose(controller.kp, 0.25 * kp)
    np.testing.assert_allclose(controller.kd, 0.5 * kd)  # the same damping ratio
    _reset(arm, ObjectMass(value=1.0))
    _reset(arm, parse_perturbation("friction=1", spec))
    assert model.body_mass[body] == pytest.approx(mass) and model.geom_friction[geom, 0] == pytest.approx(friction)


def test_command_noise_and_sensor_offset_change_only_what_they_name(arm, spec):
    noise = parse_perturbation("command_noise=0.3", spec)
    action = np.zeros(spec.act_dim)
    _reset(arm, noise, episode=3)
    first = [noise.execute(action) for _ in range(3)]
    _reset(arm, noise, episode=3)
    assert all(np.array_equal(a, b) for a, b in zip(first, [noise.execute(action) for _ in range(3)], strict=True))
    assert np.all(np.abs(first[0]) <= 1.0) and np.std(first) == pytest.approx(0.3, rel=0.5)
    offset = parse_perturbation("sensor_offset=0.05", spec)
    obs = np.zeros(spec.obs_dim, np.float32)
    shifted = offset.observe(obs)
    slices = spec.feature_slices
    moved = np.zeros(spec.obs_dim, bool)
    for name in ("cube_pos", "gripper_to_cube_pos"):
        moved[slices[name]] = True
    np.testing.assert_allclose(shifted[moved], 0.05)
    assert not shifted[~moved].any() and not obs.any()  # the caller's buffer is left alone
    assert Perturbation().observe(obs) is obs and Perturbation().execute(action) is action


@pytest.mark.parametrize(("text", "match"), [("heavier", "unknown perturbation 'heavier'"),
                                             ("mass=big", "must be a number")])
def test_bad_perturbations_are_named(spec, text, match):
    with pytest.raises(ValueError, match=match):
        parse_perturbation(text, spec)
    with pytest.raises(ValueError, match="twice"):
        parse_perturbations(["mass", "mass=2"], spec)


def test_rollout_hook_sees_every_observation_and_command_of_an_episode(arm, spec):
    from fdq_ros.sim.rollout import evaluate_policy_fn

    seen: dict[int, list] = {}

    def on_step(episode, obs, action):
        seen.setdefault(episode, []).append((obs.copy(), None if action is None else action.copy()))

    def policy(obs):
        return np.full(spec.act_dim, 0.1)

    plain = evaluate_policy_fn(policy, spec, 2, 1000, arm=arm)
    hooked = evaluate_policy_fn(policy, spec, 2, 1000, arm=arm, perturbation=Perturbation(), on_step=on_step)
    assert hooked["per_episode"] == plain["per_episode"]  # nominal and watched: the same episodes
    for e in hooked["per_episode"]:
        steps = seen[e["episode"]]
        assert len(steps) == e["length"] + 1 and steps[-1][1] is None
        assert all(a is not None for _o, a in steps[:-1])
    offset = evaluate_policy_fn(policy, spec, 1, 1000, arm=arm, perturbation=parse_perturbation("sensor_offset", spec),
                                on_step=lambda k, o, a: seen.setdefault(10 + k, []).append(o.copy()))
    assert offset["per_episode"][0]["length"] == 20
    cube = spec.feature_slices["cube_pos"]
    np.testing.assert_allclose(seen[10][0][cube] - seen[0][0][0][cube], 0.02, atol=1e-6)


def test_running_mean_is_the_nodes_and_the_statistics_behave():
    from fdq_ros.nodes.monitoring import TransitionMonitor

    scores = np.random.default_rng(0).exponential(size=40)

    class Stub:
        calibration = {"quantiles": {"0.99": 1.0, "0.999": 2.0}}

        def __init__(self):
            self.values = iter(scores)

        def score(self, obs, action, next_obs):
            return next(self.values)

    node, window = TransitionMonitor(Stub(), 7, 0.99, 0.999), deque(maxlen=7)
    for s, expected in zip(scores, running_mean(scores, 7), strict=True):
        node.sent(np.zeros(2), np.zeros(1))
        window.append(s)
        assert node.observe(np.zeros(2)).mean == pytest.approx(expected) == pytest.approx(np.mean(window))
    assert auroc([3, 4, 5], [0, 1, 2]) == 1.0 and auroc([0, 1, 2], [3, 4, 5]) == 0.0
    assert auroc([1, 2, 3], [1, 2, 3]) == 0.5
    assert first_crossing(np.array([0.0, 0.0, 3.0, 3.0]), 2, 1.0) == 3
    assert first_crossing(np.zeros(5), 2, 1.0) is None


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """A few training steps on a Lift-sized dataset: a run with checkpoint, policy and monitor."""
    from fdq_core.data import TransitionDataset
    from fdq_core.data.hdf5 import write_hdf5
    from fdq_core.training import TrainConfig, Trainer
    from fdq_ros.spec.task_spec import load_task_spec

    spec = load_task_spec("lift")
    root = tmp_path_factory.mktemp("monitor_study")
    rng = np.random.default_rng(0)
    n = 400
    obs = rng.normal(size=(n, spec.obs_dim))
    ds = TransitionDataset(obs, rng.uniform(-1, 1, (n, spec.act_dim)), np.zeros(n), obs + 0.01,
                           np.zeros(n, bool), np.arange(n) % 100 == 99, feature_names=spec.feature_names)
    dataset = write_hdf5(root / "data.hdf5", ds)
    cfg = TrainConfig(algo="td3_bc", total_steps=20, batch_size=32, log_interval=20, checkpoint_interval=20,
                      progress=False)
    meta = {"task_spec": spec.to_yaml(), "task_spec_fingerprint": spec.fingerprint()}
    Trainer(cfg, ds, root / "run", metadata=meta).run()
    return root / "run", dataset


def test_study_reports_every_detector_caches_conditions_and_reruns_only_what_changed(toy_run, tmp_path, capsys):
    run, dataset = toy_run
    out = tmp_path / "report"
    argv = ["--run", str(run), "--dataset", str(dataset), "--episodes", "3", "--horizon", "15",
            "--perturbations", "gain,sensor_offset=0.05", "--window", "3", "--early-steps", "5",
            "--bootstrap", "20", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "detection.json").read_text())
    assert [r["condition"] for r in report["outcome"]] == ["nominal", "gain 0.3x", "sensor_offset 0.05 m"]
    assert all(r["episodes"] == 3 for r in report["outcome"])
    for row in report["detection"]:
        for det in ("dynamics monitor", "twin-critic gap", "Mahalanobis"):
            d = row[det]
            assert 0.0 <= d["auroc"] <= 1.0 and d["auroc95"][0] <= d["auroc95"][1]
            assert d["nominal_false_alarms"] <= 1 / 3 + 1e-9
    # A constant sensor offset moves every observation: Mahalanobis sees it in every episode.
    offset = report["detection"][1]["Mahalanobis"]
    assert offset["auroc"] == 1.0 and offset["detected"] == 1.0
    text = (out / "detection.md").read_text()
    assert "| sensor_offset 0.05 m | dynamics monitor |" in text and "| nominal | 0/3 |" in text
    assert (out / "score_over_time.png").stat().st_size > 0
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "scores").glob("*.npz")}
    assert sorted(stamps) == ["gain.npz", "nominal.npz", "sensor_offset.npz"]
    assert main([*argv[:-2], "--perturbations", "gain,sensor_offset=0.1", "--out", str(out)]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in (out / "scores").glob("*.npz")}
    assert after["nominal.npz"] == stamps["nominal.npz"] and after["gain.npz"] == stamps["gain.npz"]
    assert after["sensor_offset.npz"] != stamps["sensor_offset.npz"]  # another size: measured again


def test_study_refuses_a_run_without_a_monitor_in_one_line(toy_run, tmp_path, capsys):
    run, dataset = toy_run
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("checkpoint.pt", "policy.pt2"):
        (bare / name).write_bytes((run / name).read_bytes())
    assert main(["--run", str(bare), "--dataset", str(dataset), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no monitor.pt2" in err
    assert main(["--run", str(run), "--dataset", str(dataset), "--perturbations", "heavier",
                 "--out", str(tmp_path / "o")]) == 2
    assert "unknown perturbation 'heavier'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
