"""The method's variants on every algorithm (frozen trunk, joint loss, dynamics target, pretraining
rate) and what is specific to CQL, AWAC and BCQ (conservative penalty, Lagrangian weight, VAE,
advantage weighting, the deterministic argmax-Q policy)."""

import numpy as np
import pytest
import torch
import yaml

from fdq_core.algos import ALGORITHMS, make_algo_config
from fdq_core.cli import train_main
from fdq_core.data import TransitionDataset
from fdq_core.metrics import read_metrics
from fdq_core.training import TrainConfig, Trainer
from helpers import SMALL_NETS, linear_system_dataset, make_algo, weights

ALGOS = sorted(ALGORITHMS)
Q_ALGOS = [name for name in ALGOS if ALGORITHMS[name].uses_q_network]  # pretraining applies to these
SMALL = SMALL_NETS


def bandit_dataset(n=2000, obs_dim=3, act_dim=1, best=0.5, seed=0):
    """One-step episodes (every transition terminal), reward -4 |a - best|^2: Q(s, a) = r(a), the
    best dataset action is `best`, uniform actions make the behaviour policy's mean 0."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim))
    act = rng.uniform(-1, 1, (n, act_dim))
    rewards = -4.0 * ((act - best) ** 2).sum(1)
    return TransitionDataset(obs, act, rewards, obs + 0.1, np.ones(n, bool), np.zeros(n, bool))


def narrow_action_dataset(n=2000, obs_dim=3, act_dim=2, seed=0):
    """Actions a deterministic function of the state (a narrow behaviour policy), zero reward."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, obs_dim))
    mix = rng.normal(size=(obs_dim, act_dim))
    act = np.tanh(0.7 * obs @ mix)
    return TransitionDataset(obs, act, np.zeros(n), obs * 0.9, np.zeros(n, bool), np.zeros(n, bool))


@pytest.fixture(scope="module")
def dataset():
    return linear_system_dataset(1000)


# --- variants, on every algorithm ----------------------------------------------------------------

@pytest.mark.parametrize("name", Q_ALGOS)
def test_frozen_trunk_trains_only_the_heads(name, dataset):
    algo, sampler = make_algo(name, dataset, freeze_trunk=True)
    for _ in range(5):
        algo.pretrain_update(sampler.sample(64))
    algo.start_training()
    trunk, q_head = weights(algo.critic.trunk), weights(algo.critic.q_head)
    target_trunk = weights(algo.critic_target.trunk)
    for _ in range(6):
        algo.update(sampler.sample(64))
    assert torch.equal(weights(algo.critic.trunk), trunk)
    assert torch.equal(weights(algo.critic_target.trunk), target_trunk)
    assert not torch.equal(weights(algo.critic.q_head), q_head)


@pytest.mark.parametrize("name", Q_ALGOS)
def test_frozen_trunk_survives_a_state_dict_round_trip(name, dataset):
    algo, sampler = make_algo(name, dataset, freeze_trunk=True)
    algo.start_training()
    copy_algo, _ = make_algo(name, dataset, seed=1, freeze_trunk=True)
    copy_algo.load_state_dict(algo.state_dict())
    trunk = weights(copy_algo.critic.trunk)
    copy_algo.update(sampler.sample(64))
    assert torch.equal(weights(copy_algo.critic.trunk), trunk)


@pytest.mark.parametrize("name", Q_ALGOS)
def test_joint_loss_makes_the_dynamics_loss_fall(name, dataset):
    algo, sampler = make_algo(name, dataset, joint_loss_weight=1.0)
    algo.start_training()  # no pretraining phase: the joint loss alone trains the dynamics head
    heldout = sampler.sample(256)
    before = algo.dynamics_mse(heldout)
    losses = [algo.update(sampler.sample(128))["losses/dynamics_loss"] for _ in range(300)]
    # Slower than pure pretraining (the TD loss shares the trunk), but steadily down.
    assert np.mean(losses[-10:]) < 0.8 * np.mean(losses[:10])
    assert algo.dynamics_mse(heldout) < 0.8 * before


@pytest.mark.parametrize("name", ["td3_bc", "cql"])
def test_without_joint_loss_rl_leaves_the_dynamics_head_alone(name, dataset):
    algo, sampler = make_algo(name, dataset)
    algo.start_training()
    head = weights(algo.critic.dynamics_head)
    metrics = [algo.update(sampler.sample(64)) for _ in range(3)]
    assert torch.equal(weights(algo.critic.dynamics_head), head)
    assert all("losses/dynamics_loss" not in m for m in metrics)


def test_delta_dynamics_target_learns_the_state_change(dataset):
    algo, sampler = make_algo("td3_bc", dataset, dynamics_target="delta")
    batch = sampler.sample(256)
    torch.testing.assert_close(algo.dynamics_target(batch), batch.next_observations - batch.observations)
    for _ in range(300):
        algo.pretrain_update(sampler.sample(128))
    with torch.no_grad():
        prediction = algo.critic.predict_next(batch.observations, batch.actions)[0]
    delta = batch.next_observations - batch.observations
    assert ((prediction - delta) ** 2).mean() < 0.2 * (delta**2).mean()


def test_unknown_dynamics_target_is_an_error():
    with pytest.raises(ValueError, match="dynamics_target"):
        make_algo_config("cql", {"dynamics_target": "reward"})


# --- pretraining rate: the phase switch ------------------------------------------------------------

@pytest.mark.parametrize(("name", "rate", "switch"), [
    ("td3_bc", 0.0, 0), ("td3_bc", 0.03, 3), ("td3_bc", 0.1, 10), ("td3_bc", 0.3, 30),
    ("cql", 0.1, 10), ("awac", 0.1, 10), ("bcq", 0.1, 10),
])
def test_pretraining_rate_puts_the_switch_at_the_right_step(name, rate, switch, dataset, tmp_path):
    cfg = TrainConfig(algo=name, total_steps=100, pretrain_rate=rate, batch_size=32, log_interval=1,
                      checkpoint_interval=1000, progress=False, algo_params=SMALL)
    assert cfg.pretrain_steps == switch
    phases: dict[int, str] = {}
    trainer = Trainer(cfg, dataset, tmp_path, on_progress=lambda p: phases.__setitem__(p["step"], p["phase"]))
    calls = {"pretrain": 0, "train": 0}
    pretrain_update, update = trainer.algo.pretrain_update, trainer.algo.update

    def counting(kind, fn):
        def wrapped(batch):
            assert trainer.algo.phase == kind
            calls[kind] += 1
            return fn(batch)
        return wrapped

    trainer.algo.pretrain_update, trainer.algo.update = counting("pretrain", pretrain_update), counting("train", update)
    assert trainer.run().finished
    assert calls == {"pretrain": switch, "train": 100 - switch}
    assert [s for s, p in phases.items() if p == "pretrain"] == list(range(1, switch + 1))
    metrics = read_metrics(tmp_path / "metrics.csv")
    if switch:
        assert metrics["pretrain/dynamics_loss"][0].max() == switch
    else:
        assert "pretrain/dynamics_loss" not in metrics
    assert metrics["losses/critic_loss"][0].min() == switch + 1
    saved = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert saved["train"]["pretrain_rate"] == rate


# --- the CLI flags land in the run's config ---------------------------------------------------------

def test_cli_variant_flags_are_recorded_in_the_run_config(dataset, tmp_path):
    from fdq_core.data.hdf5 import write_hdf5

    path = tmp_path / "data.hdf5"
    write_hdf5(path, dataset)
    out = tmp_path / "run"
    rc = train_main([
        "--dataset", str(path), "--out", str(out), "--algo", "cql", "--steps", "12", "--batch-size", "32",
        "--pretrain-rate", "0.25", "--joint-loss-weight", "0.5", "--freeze-trunk", "--dynamics-target", "delta",
        "--set", "hidden_sizes=[16, 16]", "--no-progress", "--log-interval", "4",
    ])
    assert rc == 0
    algo = yaml.safe_load((out / "config.yaml").read_text())["algo"]
    assert (algo["joint_loss_weight"], algo["freeze_trunk"], algo["dynamics_target"]) == (0.5, True, "delta")
    default = tmp_path / "default"
    assert train_main(["--dataset", str(path), "--out", str(default), "--algo", "awac", "--steps", "4",
                       "--batch-size", "16", "--set", "hidden_sizes=[16, 16]", "--no-progress"]) == 0
    algo = yaml.safe_load((default / "config.yaml").read_text())["algo"]
    assert (algo["joint_loss_weight"], algo["freeze_trunk"], algo["dynamics_target"]) == (0.0, False, "next_state")


# --- CQL -------------------------------------------------------------------------------------------

def q_data_minus_q_random(algo, batch):
    with torch.no_grad():
        q_data = algo.critic(batch.observations, batch.actions).mean()
        q_random = algo.critic(batch.observations, torch.rand_like(batch.actions) * 2 - 1).mean()
    return (q_data - q_random).item()


def test_cql_penalty_pushes_random_actions_below_dataset_actions():
    data = narrow_action_dataset()
    gaps = {}
    for cql_alpha in (0.0, 5.0):
        algo, sampler = make_algo("cql", data, cql_alpha=cql_alpha, hidden_sizes=(64, 64))
        algo.start_training()
        for _ in range(150):
            algo.update(sampler.sample(128))
        gaps[cql_alpha] = q_data_minus_q_random(algo, sampler.sample(512))
    assert gaps[5.0] > 0.3  # measured about 0.8 (seeds 0, 1); without the penalty about 0
    assert gaps[5.0] > gaps[0.0] + 0.3


def test_cql_penalty_uses_uniform_and_policy_samples_at_s_and_next_s(dataset):
    algo, sampler = make_algo("cql", dataset, n_action_samples=4)
    batch = sampler.sample(8)
    actions, log_density = algo.penalty_actions(batch)
    assert actions.shape == (12, 8, dataset.act_dim) and log_density.shape == (12, 8)
    assert actions.abs().max() <= 1.0 and torch.isfinite(log_density).all()
    torch.testing.assert_close(log_density[:4], torch.full((4, 8), -dataset.act_dim * np.log(2.0)), check_dtype=False)


@pytest.mark.parametrize(("target_gap", "direction"), [(50.0, -1), (-50.0, 1)])
def test_cql_lagrangian_alpha_moves_toward_the_target_gap(target_gap, direction, dataset):
    algo, sampler = make_algo("cql", dataset, lagrange=True, target_action_gap=target_gap, alpha_prime_lr=1e-2)
    algo.start_training()
    for _ in range(10):
        metrics = algo.update(sampler.sample(64))
    assert np.sign(metrics["charts/alpha_prime"] - 1.0) == direction
    fixed, sampler = make_algo("cql", dataset)
    fixed.start_training()
    fixed.update(sampler.sample(64))
    assert fixed.log_alpha_prime.item() == 0.0  # the fixed-alpha variant never touches alpha'


def test_cql_temperature_is_learned(dataset):
    algo, sampler = make_algo("cql", dataset)
    algo.start_training()
    for _ in range(10):
        metrics = algo.update(sampler.sample(64))
    assert metrics["charts/alpha"] != 1.0


# --- BCQ -------------------------------------------------------------------------------------------

def test_bcq_vae_reconstructs_dataset_actions():
    data = narrow_action_dataset()
    algo, sampler = make_algo("bcq", data, hidden_sizes=(64, 64), vae_lr=1e-3)
    for _ in range(400):
        algo.update_vae(sampler.sample(128))
    batch = sampler.sample(512)
    with torch.no_grad():
        z = torch.zeros(512, algo.vae.latent_dim)
        decoded = algo.vae.decode(batch.observations, z)
    error = ((decoded - batch.actions) ** 2).mean()
    assert error < 0.1 * batch.actions.var(dim=0).mean()


def test_bcq_policy_is_deterministic_and_stays_near_decoded_actions(dataset):
    algo, sampler = make_algo("bcq", dataset)
    algo.start_training()
    for _ in range(3):
        algo.update(sampler.sample(64))
    obs = sampler.sample(32).observations
    first, second = algo.act(obs), algo.act(obs)
    assert torch.equal(first, second)
    with torch.no_grad():
        k = algo.actor.latents.shape[0]
        candidates = algo.vae.decode(obs.repeat(k, 1), algo.actor.latents.repeat_interleave(32, 0)).reshape(k, 32, -1)
    distance = (first.unsqueeze(0) - candidates).abs().amax(-1).min(0).values
    assert (distance <= algo.config.phi + 1e-6).all()
    # The policy's critic is the algorithm's first critic after every update.
    torch.testing.assert_close(algo.actor.critic(obs, first)[0], algo.critic(obs, first)[0])


def test_bcq_without_perturbation_acts_with_a_decoded_sample_and_trains_no_actor(dataset):
    """phi = 0 (robomimic's template): the policy picks one of the VAE's decodings as it is."""
    algo, sampler = make_algo("bcq", dataset, phi=0.0, policy_latents="fixed")
    algo.start_training()
    perturbation = weights(algo.perturbation)
    metrics = [algo.update(sampler.sample(64)) for _ in range(3)]
    assert torch.equal(weights(algo.perturbation), perturbation)
    assert all("losses/actor_loss" not in m and "losses/critic_loss" in m for m in metrics)
    obs = sampler.sample(16).observations
    action = algo.act(obs)
    with torch.no_grad():
        k = algo.actor.latents.shape[0]
        candidates = algo.vae.decode(obs.repeat(k, 1), algo.actor.latents.repeat_interleave(16, 0)).reshape(k, 16, -1)
    assert ((action.unsqueeze(0) - candidates).abs().amax(-1).min(0).values < 1e-6).all()


def test_bcq_fresh_latents_draw_anew_at_every_call_and_export(dataset, tmp_path):
    config = TrainConfig(algo="bcq", total_steps=10, pretrain_rate=0.0, batch_size=32, progress=False,
                         algo_params={**SMALL, "policy_latents": "fresh", "latent_clip": 0.0})
    trainer = Trainer(config, dataset, tmp_path)
    assert trainer.run().finished
    obs = torch.as_tensor(trainer.normalizer(dataset.observations[:8]), dtype=torch.float32)
    assert not torch.equal(trainer.algo.act(obs), trainer.algo.act(obs))
    torch.manual_seed(3)
    first = trainer.algo.act(obs)
    torch.manual_seed(3)
    assert torch.equal(trainer.algo.act(obs), first)  # random only through torch's generator
    from fdq_core.inference import LoadedPolicy

    policy = LoadedPolicy(tmp_path / "policy.pt2")
    policy.obs[:] = dataset.observations[0]
    first_action = policy.infer().copy()
    assert np.abs(first_action).max() <= 1.0 and not np.array_equal(first_action, policy.infer())


def test_bcq_policy_redeploys_with_other_latents_without_retraining(dataset):
    """resample changes only how the trained policy draws latents: a fixed set of the asked size (z = 0
    first, the same set for the same seed) or fresh draws, with the weights untouched."""
    algo, sampler = make_algo("bcq", dataset, policy_latents="fixed", policy_samples=10)
    algo.start_training()
    algo.update(sampler.sample(32))
    obs, before = sampler.sample(8).observations, weights(algo.actor)
    algo.actor.resample(25, fresh=False, seed=4)
    assert algo.actor.latents.shape == (25, algo.vae.latent_dim) and not algo.actor.latents[0].any()
    fixed = algo.act(obs)
    assert torch.equal(algo.act(obs), fixed)
    algo.actor.resample(25, fresh=False, seed=4)
    assert torch.equal(algo.act(obs), fixed)
    algo.actor.resample(25, fresh=True)
    assert not torch.equal(algo.act(obs), algo.act(obs))
    assert torch.equal(weights(algo.actor), before)  # parameters only: the latents are a buffer


@pytest.mark.parametrize(("clip", "bound"), [(0.5, 0.5), (0.0, None)])
def test_bcq_latent_clip_bounds_the_prior_samples(clip, bound):
    algo, _ = make_algo("bcq", linear_system_dataset(100), latent_clip=clip)
    z = algo.vae.prior_sample(4000, torch.device("cpu"))
    if bound is None:
        assert z.abs().max() > 2.0  # N(0, 1) as drawn
    else:
        assert z.abs().max() <= bound and (z.abs() == bound).any()


def test_bcq_a_larger_kl_weight_keeps_the_posterior_near_the_prior():
    """The KL is summed over latent dimensions (robomimic's, the ELBO's): weight 1 keeps the encoder's
    means near N(0, 1)'s, BCQ's reference 0.5 / latent_dim lets them spread (decoding prior samples
    then reaches actions the data does not hold)."""
    data = bandit_dataset(act_dim=2)  # actions independent of the state: only z can carry them
    spread = {}
    for weight in (0.5 / 4, 1.0):
        algo, sampler = make_algo("bcq", data, hidden_sizes=(64, 64), vae_lr=1e-3, kl_weight=weight)
        for _ in range(300):
            algo.update_vae(sampler.sample(128))
        batch = sampler.sample(512)
        with torch.no_grad():
            _, mean, _ = algo.vae(batch.observations, batch.actions)
        spread[weight] = mean.pow(2).sum(-1).mean().item()
    assert spread[1.0] < 0.5 * spread[0.5 / 4]


def test_bcq_unknown_policy_latents_is_an_error():
    with pytest.raises(ValueError, match="policy_latents"):
        make_algo_config("bcq", {"policy_latents": "random"})


# --- all three on a one-step bandit: they must prefer the best dataset action ----------------------

# BCQ's reference settings: a weak KL keeps the action in the latent (0.5 x mean over the 2 latent dims).
BCQ_REFERENCE = {"kl_weight": 0.25, "phi": 0.05, "latent_clip": 0.5}


@pytest.mark.parametrize(("name", "overrides"), [("cql", {}), ("awac", {}), ("bcq", BCQ_REFERENCE)])
def test_prefers_the_best_dataset_action_on_a_bandit(name, overrides):
    data = bandit_dataset()
    algo, sampler = make_algo(name, data, hidden_sizes=(64, 64), actor_lr=1e-3, critic_lr=1e-3, **overrides)
    algo.start_training()
    for _ in range(400):
        algo.update(sampler.sample(128))
    actions = algo.act(sampler.sample(256).observations)
    assert (actions - 0.5).abs().mean() < 0.3, actions.mean()  # behaviour cloning: about 0.5


def test_bcq_default_kl_weight_clones_the_mean_action_where_actions_do_not_depend_on_the_state():
    """The price of the default (robomimic's KL weight 1, best on Lift-MG): on a bandit whose actions
    are uniform whatever the state, the posterior collapses, every latent decodes to about the mean
    action, and the argmax has no better candidate to pick."""
    algo, sampler = make_algo("bcq", bandit_dataset(), hidden_sizes=(64, 64), actor_lr=1e-3, critic_lr=1e-3)
    algo.start_training()
    for _ in range(400):
        algo.update(sampler.sample(128))
    actions = algo.act(sampler.sample(256).observations)
    assert actions.abs().mean() < 0.15, actions.mean()  # the behaviour mean, not the best action (0.5)


@pytest.mark.parametrize("overrides", [{"importance_sample": False}, {"lagrange": True}, {"backup_entropy": True}])
def test_cql_options_give_finite_updates(overrides, dataset):
    algo, sampler = make_algo("cql", dataset, **overrides)
    algo.start_training()
    for _ in range(2):
        metrics = algo.update(sampler.sample(32))
    assert all(np.isfinite(v) for v in metrics.values())
