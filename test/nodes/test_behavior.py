"""Scripted behaviour policies: the clean expert solves Lift, noise stays in bounds, level schedule."""

from __future__ import annotations

import numpy as np
import pytest

from fdq_ros.sim.experts import NoisyPolicy, behaviour_rng, level_of, make_expert
from fdq_ros.spec.task_spec import load_task_spec


def _run(arm, policy, seed, episode, max_steps):
    state = arm.reset(seed, episode)
    policy.reset(behaviour_rng(seed, episode))
    for k in range(max_steps):
        a = policy.act({"robot0_eef_pos": state.eef_pos, policy.expert.object_key: state.obj_pos})
        assert a.shape == (7,) and np.all(a >= -1.0) and np.all(a <= 1.0)
        state = arm.step(a)
        if state.success:
            return True, k + 1
    return False, max_steps


def test_clean_lift_expert_succeeds():
    from fdq_ros.sim.arm import RobosuiteArm

    spec = load_task_spec("lift")
    arm = RobosuiteArm(spec, horizon=120, seed=11)
    policy = NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high, sigma=0.0)
    results = [_run(arm, policy, 11, ep, 120) for ep in range(3)]
    assert all(ok for ok, _ in results), results


def test_noise_is_bounded_seeded_and_validated():
    spec = load_task_spec("lift")
    pol = NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high, sigma=5.0, epsilon=0.5)
    obs = {"robot0_eef_pos": np.zeros(3), "cube_pos": np.array([0.1, 0.0, 0.0])}
    pol.reset(behaviour_rng(1, 2))
    a = np.array([pol.act(obs) for _ in range(50)])
    pol.reset(behaviour_rng(1, 2))
    b = np.array([pol.act(obs) for _ in range(50)])
    np.testing.assert_array_equal(a, b)
    assert a.min() >= -1.0 and a.max() <= 1.0 and a.std() > 0.3
    with pytest.raises(ValueError, match="sigma"):
        NoisyPolicy(make_expert(spec), spec.command.low, spec.command.high, sigma=-1.0)


def test_level_schedule():
    levels = [2.0, 1.0, 0.1]
    assert [level_of(e, levels, 2) for e in range(8)] == [0, 0, 1, 1, 2, 2, 2, 2]
    assert level_of(5, levels, 2, first_episode=4) == 0
