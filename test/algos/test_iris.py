"""IRIS (fdq_core/algos/iris.py): its k-step subgoals follow the episodes, it trains through fdq-train
with and without pretraining, acts towards the proposed subgoal its value (BCQ on the shared
Q-network) scores highest, exports that policy deterministically, and pretraining trains the trunk
that value uses. The registry-wide contract (update, resume, export, variants) is test/core's."""

import json

import numpy as np
import pytest
import torch
import yaml

from fdq_core.algos import ALGORITHMS, make_algo_config
from fdq_core.algos.iris import IRIS, subgoal_rows
from fdq_core.batch import TensorBatchSampler
from fdq_core.cli import TRAIN_CHOICES, train_main
from fdq_core.data import Normalizer, TransitionDataset, write_hdf5
from fdq_core.export import load_policy
from fdq_core.inference import LoadedPolicy
from fdq_core.metrics import read_metrics
from fdq_core.training import TrainConfig, Trainer, load_run
from helpers import make_algo, weights

TOY = {"hidden_sizes": (32, 32), "subgoal_samples": 8, "policy_samples": 4}
TOY_FLAGS = ["--batch-size", "32", "--set", "hidden_sizes=[32, 32]", "--set", "subgoal_samples=8",
             "--set", "policy_samples=4", "--no-progress", "--log-interval", "10"]


def behaviour_dataset(n=1200, obs_dim=4, act_dim=2, length=30, seed=0):
    """Episodes of `length` steps (time-outs) of s' = 0.9 s + B a under a deterministic behaviour policy
    a = tanh(W s), reward -|s|^2: the k-step future, the action given (s, subgoal) and Q are learnable."""
    rng = np.random.default_rng(seed)
    w, b = rng.normal(0, 0.7, (obs_dim, act_dim)), rng.normal(0, 0.3, (act_dim, obs_dim))
    obs, act, nxt = np.zeros((n, obs_dim)), np.zeros((n, act_dim)), np.zeros((n, obs_dim))
    timeouts = np.zeros(n, bool)
    s = rng.normal(size=obs_dim)
    for i in range(n):
        if i % length == 0:
            s = rng.normal(size=obs_dim)
        obs[i], act[i] = s, np.tanh(s @ w)
        s = 0.9 * s + act[i] @ b
        nxt[i], timeouts[i] = s, i % length == length - 1
    return TransitionDataset(obs, act, -(obs**2).sum(1), nxt, np.zeros(n, bool), timeouts)


def counter_dataset():
    """State (t, episode): episode 0 has 5 steps ending in a time-out, episode 1 has 3 ending in a
    terminal, episode 2 has 4 and is open (the data ends)."""
    obs, ends = [], []
    for episode, (length, end) in enumerate([(5, "timeout"), (3, "terminal"), (4, "")]):
        obs += [(t, episode) for t in range(length)]
        ends += [""] * (length - 1) + [end]
    obs = np.array(obs, np.float32)
    ends = np.array(ends)
    nxt = obs + np.array([1.0, 0.0], np.float32)
    return TransitionDataset(obs, np.zeros((len(obs), 1)), np.zeros(len(obs)), nxt, ends == "terminal",
                             ends == "timeout")


def member0(module):
    """The first ensemble member's parameters of an ensemble module, flat."""
    return torch.cat([p.detach()[:1].flatten() for p in module.parameters()])


# --- registration --------------------------------------------------------------------------------

def test_iris_is_registered_and_lists_its_settings(capsys):
    assert ALGORITHMS["iris"] is IRIS and IRIS.uses_q_network  # so pretraining applies to it
    assert "iris" in TRAIN_CHOICES["algo"]
    assert train_main(["--algo", "iris", "--list-settings"]) == 0
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1] for line in capsys.readouterr().out.splitlines()[3:]}
    # robomimic 0.3.0's IRIS defaults, and BCQ's settings for the value
    assert (rows["subgoal_horizon"], rows["subgoal_samples"], rows["goal_latent_dim"]) == ("10", "100", "16")
    assert (rows["goal_lr"], rows["actor_lr"], rows["goal_kl_weight"]) == ("0.0001", "0.0001", "1.0")
    assert {"lmbda", "n_action_samples", "kl_weight", "vae_lr", "critic_lr"} <= set(rows)


@pytest.mark.parametrize(("setting", "match"), [
    ({"phi": 0.05}, "phi must be 0"), ({"policy_latents": "fresh"}, "'fixed'"),
    ({"subgoal_horizon": 0}, "subgoal_horizon"), ({"subgoal_samples": 0}, "subgoal_samples"),
])
def test_settings_iris_cannot_honour_are_refused(setting, match):
    with pytest.raises(ValueError, match=match):
        make_algo_config("iris", setting)


# --- subgoals: k steps on in the same episode ------------------------------------------------------

def test_subgoal_rows_stop_at_episode_ends_and_at_missing_rows():
    data = counter_dataset()
    # horizon 3: the next state of the row 2 on, or of the episode's last row (robomimic's padding)
    np.testing.assert_array_equal(subgoal_rows(data, 3), [2, 3, 4, 4, 4, 7, 7, 7, 10, 11, 11, 11])
    np.testing.assert_array_equal(subgoal_rows(data, 1), np.arange(len(data)))  # horizon 1: s'
    # A missing row (a dataset fraction's) cuts the episode: row 0 no longer continues into row 2.
    gapped = data.subset(np.delete(np.arange(len(data)), 1))
    np.testing.assert_array_equal(subgoal_rows(gapped, 3)[:4], [0, 3, 3, 3])


def test_the_planner_and_policy_train_on_the_state_k_steps_later():
    data = counter_dataset()
    algo, _ = make_algo("iris", data, subgoal_horizon=3)
    sampler = TensorBatchSampler(data, Normalizer.identity(data.obs_dim), seed=0)
    algo.attach_dataset(data, sampler)
    torch.manual_seed(0)
    obs, _, subgoals = (x.numpy() for x in algo.goal_batch(sampler.sample(256)))
    lengths = np.array([5, 3, 4])[obs[:, 1].astype(int)]
    np.testing.assert_array_equal(subgoals[:, 1], obs[:, 1])  # the same episode
    np.testing.assert_array_equal(subgoals[:, 0], np.minimum(obs[:, 0] + 3, lengths))  # s_{t+3}, or its end
    assert len(np.unique(obs[:, 0] * 10 + obs[:, 1])) == len(data)  # drawn from every row


def test_data_without_episodes_warns_that_subgoals_are_next_states():
    data = counter_dataset()
    data.terminals[:] = True
    algo, sampler = make_algo("iris", data)
    with pytest.warns(UserWarning, match="horizon of 1"):
        algo.attach_dataset(data, sampler)


# --- training -------------------------------------------------------------------------------------

def test_losses_are_finite_and_fall_on_a_learnable_problem():
    data = behaviour_dataset()
    algo, sampler = make_algo("iris", data, **{**TOY, "hidden_sizes": (64, 64)})
    algo.attach_dataset(data, sampler)
    algo.start_training()
    history = [{k: float(v) for k, v in algo.update(sampler.sample(128)).items()} for _ in range(300)]
    losses = [k for k in history[0] if k.startswith("losses/")]
    assert {"losses/goal_vae_loss", "losses/goal_reconstruction", "losses/actor_loss", "losses/critic_loss",
            "losses/vae_loss"} <= set(losses)
    for key in losses:
        series = np.array([h[key] for h in history])
        assert np.isfinite(series).all(), key
        assert series[-20:].mean() < 0.5 * series[:20].mean(), (key, series[:20].mean(), series[-20:].mean())


@pytest.mark.parametrize("rate", [0.0, 0.25])
def test_fdq_train_trains_iris_with_and_without_pretraining(rate, tmp_path):
    path = write_hdf5(tmp_path / "d.hdf5", behaviour_dataset(600))
    out = tmp_path / "run"
    assert train_main(["--dataset", str(path), "--out", str(out), "--algo", "iris", "--steps", "40",
                       "--pretrain-rate", str(rate), "--set", "subgoal_horizon=5", *TOY_FLAGS]) == 0
    assert json.loads((out / "summary.json").read_text())["pretrain_steps"] == int(rate * 40)
    assert yaml.safe_load((out / "config.yaml").read_text())["algo"]["subgoal_horizon"] == 5
    metrics = read_metrics(out / "metrics.csv")
    for key in ("losses/goal_vae_loss", "losses/goal_reconstruction", "losses/actor_loss", "losses/critic_loss"):
        assert np.isfinite(metrics[key][1]).all() and len(metrics[key][1]) == 4 - int(rate * 4), key
    assert ("pretrain/dynamics_loss" in metrics) == (rate > 0)
    assert (out / "policy.pt2").is_file()


# --- acting and export ----------------------------------------------------------------------------

def test_acts_towards_the_proposed_subgoal_of_highest_value():
    data = behaviour_dataset(600)
    algo, sampler = make_algo("iris", data, **TOY)
    algo.attach_dataset(data, sampler)
    algo.start_training()
    for _ in range(20):
        algo.update(sampler.sample(64))
    obs = sampler.sample(6).observations
    policy = algo.actor
    with torch.no_grad():
        proposals = policy.propose(obs)  # (subgoals, B, obs_dim)
        assert proposals.shape == (8, 6, data.obs_dim)
        torch.testing.assert_close(proposals[0], algo.goal_vae.decode(obs, torch.zeros(6, 16)))  # the prior mean
        # By hand: V(g) = max over the value's latents of Q_1(g, decoded action), with the trained critic.
        values = torch.stack([torch.stack([
            algo.critic(g, algo.vae.decode(g, z.expand(6, -1)), members=1)[0] for z in policy.latents
        ]).max(dim=0).values for g in proposals])
        best = proposals[values.argmax(dim=0), torch.arange(6)]
        expected = algo.goal_policy(torch.cat([obs, best], dim=-1))
    torch.testing.assert_close(algo.act(obs), expected)
    assert torch.equal(algo.act(obs), algo.act(obs))  # a fixed latent set: deterministic


def test_exported_policy_gives_the_in_memory_policy_s_actions_deterministically(tmp_path):
    data = behaviour_dataset(600)
    path = write_hdf5(tmp_path / "d.hdf5", data)
    out = tmp_path / "run"
    assert train_main(["--dataset", str(path), "--out", str(out), "--algo", "iris", "--steps", "30",
                       "--no-monitor", *TOY_FLAGS]) == 0
    algo, normalizer, _ = load_run(out)
    obs = data.observations[:16]
    with torch.no_grad():
        in_memory = algo.act(torch.as_tensor(normalizer(obs))).clamp(-1.0, 1.0).numpy()
    module, meta = load_policy(out / "policy.pt2")
    assert meta["algo"] == "iris"
    with torch.no_grad():
        exported = module(torch.as_tensor(obs)).numpy()
        again = module(torch.as_tensor(obs)).numpy()
        single = module(torch.as_tensor(obs[3:4])).numpy()
    np.testing.assert_allclose(exported, in_memory, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(exported, again)  # no random draw in the exported graph
    np.testing.assert_allclose(single[0], exported[3], rtol=1e-5, atol=1e-6)
    loaded = LoadedPolicy(out / "policy.pt2")  # the policy node's fast path gives the same
    np.testing.assert_allclose(loaded(obs[5]), exported[5], rtol=1e-5, atol=1e-6)


# --- pretraining trains the value's trunk -----------------------------------------------------------

def test_pretraining_trains_the_trunk_the_value_scores_subgoals_with(tmp_path):
    data = behaviour_dataset(600)
    config = TrainConfig(algo="iris", total_steps=60, pretrain_rate=0.5, batch_size=32, log_interval=10,
                         progress=False, monitor=False, algo_params=TOY)
    trainer = Trainer(config, data, tmp_path)
    algo = trainer.algo

    def snapshot():
        return {"trunk": weights(algo.critic.trunk), "q_head": weights(algo.critic.q_head),
                "dynamics_head": weights(algo.critic.dynamics_head), "policy": weights(algo.actor),
                "first_trunk": member0(algo.critic.trunk)}

    initial, seen = snapshot(), {}
    start_training = algo.start_training

    def at_the_switch():
        seen["pretrained"] = snapshot()
        start_training()
        seen["value_trunk"] = weights(algo.actor.critic.trunk)

    algo.start_training = at_the_switch
    trainer.run()
    pretrained = seen["pretrained"]
    assert not torch.equal(pretrained["trunk"], initial["trunk"])  # pretraining moved the trunk ...
    assert not torch.equal(pretrained["dynamics_head"], initial["dynamics_head"])
    assert torch.equal(pretrained["q_head"], initial["q_head"])  # ... and nothing IRIS acts with
    assert torch.equal(pretrained["policy"], initial["policy"])
    # From the switch on, the policy's value is the critic's first member, with the pretrained trunk.
    assert torch.equal(seen["value_trunk"], pretrained["first_trunk"])
    assert torch.equal(weights(algo.actor.critic.trunk), member0(algo.critic.trunk))  # kept in sync after RL
    assert torch.equal(weights(algo.actor.critic.q_head), member0(algo.critic.q_head))
    heldout = read_metrics(tmp_path / "metrics.csv")["pretrain/heldout_dynamics_mse"]
    assert heldout[1][heldout[0] == 30][0] < heldout[1][heldout[0] == 0][0]
