"""Learning on a real control task (gymnasium Pendulum-v1) from a noisy scripted controller's data,
at a small budget: an algorithm that is broken (wrong target, sign, normalisation, export) does not
get clearly above the random-policy level."""

import numpy as np
import pytest

from fdq_core.algos import ALGORITHMS
from fdq_core.envs import pendulum
from fdq_core.training import TrainConfig, Trainer

STEPS = 3000
EVAL_EPISODES = 10
# CQL (30 extra critic passes per state), BCQ (VAE + 10 samples) and IRIS (BCQ, a goal VAE and a
# goal-conditioned policy) cost 7-20x a TD3+BC update at 256-256; at 64-64 the same 3000-step budget
# fits CI and still separates learning from not.
HIDDEN = {"cql": [64, 64], "bcq": [64, 64], "iris": [64, 64]}
# IRIS's planner and low-level policy learn at robomimic's 1e-4, set for 100x this budget: at 3000
# steps they underfit (return -1051 against a threshold of -703, actor loss 0.23); BCQ's 1e-3,
# which its value already uses, fits the budget (-218).
BUDGET_PARAMS = {"iris": {"actor_lr": 1e-3, "goal_lr": 1e-3}}


@pytest.fixture(scope="module")
def data():
    dataset = pendulum.collect_dataset(episodes_per_level=10, seed=0)
    rng = np.random.default_rng(0)
    random_level = pendulum.evaluate(lambda obs: rng.uniform(-1, 1, 1), EVAL_EPISODES)["eval/return_mean"]
    expert_level = pendulum.evaluate(
        lambda obs: np.array([pendulum.scripted_action(obs) / pendulum.MAX_TORQUE]), EVAL_EPISODES
    )["eval/return_mean"]
    return dataset, random_level, expert_level


# Plain TD3 is not an offline algorithm; filtered BC needs successful episodes, which Pendulum's
# time-limited ones are not; the BC baselines have no Q-network to pretrain (rate 0 only).
CASES = [(name, rate) for name in sorted(set(ALGORITHMS) - {"td3", "filtered_bc"}) for rate in (0.0, 0.1)
         if ALGORITHMS[name].uses_q_network or rate == 0.0]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "pretrain_rate"), CASES)
def test_offline_learning_beats_random_policy_clearly(name, pretrain_rate, data, tmp_path):
    dataset, random_level, expert_level = data
    assert expert_level > random_level + 500  # the task separates good from random behaviour
    config = TrainConfig(algo=name, total_steps=STEPS, pretrain_rate=pretrain_rate, log_interval=500,
                         checkpoint_interval=10**9, progress=False, seed=0,
                         algo_params={**({"hidden_sizes": HIDDEN[name]} if name in HIDDEN else {}),
                                      **BUDGET_PARAMS.get(name, {})})
    result = Trainer(config, dataset, tmp_path, evaluator=pendulum.make_evaluator(EVAL_EPISODES)).run()
    score = result.final_metrics["eval/return_mean"]
    threshold = random_level + 0.4 * (expert_level - random_level)
    assert score > threshold, f"{name} (pretrain {pretrain_rate}) return {score:.0f} <= {threshold:.0f}"
