"""Every speed-up keeps results within tolerance of the plain implementation.

- Exact ones (no switch): TD3/TD3+BC's actor loss evaluates Q_1 alone (`members=1`) and the actor step
  takes gradients for the actor only (`OfflineAlgorithm.actor_step`): the same numbers as the plain
  "Q of every critic, [0], loss.backward()" step.
- Reduced precision (AlgoConfig.bf16): same seed, same batches, N updates with and without; losses and
  weights must stay close, and bf16 runs stay deterministic.
- Inference (fdq_core.inference): every algorithm's exported policy loads on a flat fast path (not the
  exported module) that reproduces the module: bit-identical in torch, float32 rounding in numpy.
"""

import numpy as np
import pytest
import torch

from fdq_core.algos import ALGORITHMS, algorithm_class, make_algo_config
from fdq_core.batch import TensorBatchSampler
from fdq_core.data import Normalizer
from fdq_core.export import export_policy
from fdq_core.inference import NUMPY_MAX_MACS, LoadedPolicy, flat_program
from fdq_core.networks import SharedQNetwork
from helpers import linear_system_dataset

ALGOS = sorted(ALGORITHMS)
HIDDEN = {"hidden_sizes": (64, 64)}


@pytest.fixture(scope="module")
def dataset():
    return linear_system_dataset(1000)


def make(name, dataset, seed=0, **overrides):
    torch.manual_seed(seed)
    algo = algorithm_class(name)(dataset.obs_dim, dataset.act_dim, make_algo_config(name, {**HIDDEN, **overrides}))
    sampler = TensorBatchSampler(dataset, Normalizer.fit(dataset.observations), seed=seed)
    return algo, sampler


def weights(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def run(name, dataset, n_pretrain=5, n_updates=20, **overrides):
    algo, sampler = make(name, dataset, **overrides)
    torch.manual_seed(1)  # the updates' own noise (target smoothing, policy samples) alike in both runs
    for _ in range(n_pretrain):
        algo.pretrain_update(sampler.sample(128))
    algo.start_training()
    history = [algo.update(sampler.sample(128)) for _ in range(n_updates)]
    return algo, history


def relative_distance(a, b):
    return ((a - b).norm() / b.norm()).item()


def test_first_members_equal_the_full_ensemble_slice():
    torch.manual_seed(0)
    net = SharedQNetwork(5, 2, (32, 32), ensemble_size=3)
    obs, act = torch.randn(40, 5), torch.randn(40, 2)
    full = net(obs, act)
    torch.testing.assert_close(net(obs, act, members=1), full[:1], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(net(obs, act, members=2), full[:2], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", ["td3", "td3_bc"])
def test_actor_step_matches_plain_backward(name, dataset):
    """The fast actor step gives the actor the gradients of the plain step: all critics, [0], backward."""
    algo, sampler = make(name, dataset)
    algo.start_training()
    batch = sampler.sample(128)
    actions = algo.actor(batch.observations)
    q = algo.critic(batch.observations, actions)[0]
    if name == "td3_bc":
        plain = -(algo.config.alpha / q.abs().mean().detach()) * q.mean() + ((actions - batch.actions) ** 2).mean()
    else:
        plain = -q.mean()
    algo.actor_optimizer.zero_grad(set_to_none=True)
    plain.backward()
    plain_grads = [p.grad.clone() for p in algo.actor.parameters()]
    fast, _ = algo.actor_loss(batch)
    torch.testing.assert_close(fast, plain, rtol=1e-6, atol=1e-7)
    fast_grads = torch.autograd.grad(fast, list(algo.actor.parameters()))
    for g, p in zip(fast_grads, plain_grads, strict=True):
        torch.testing.assert_close(g, p, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("name", ALGOS)
def test_bf16_stays_close_to_float32(name, dataset):
    fp32, fp32_history = run(name, dataset)
    bf16, bf16_history = run(name, dataset, bf16=True)
    for key in fp32_history[-1]:
        a = torch.tensor([m[key] for m in bf16_history])
        b = torch.tensor([m[key] for m in fp32_history])
        # Loss/metric curves: within 2% of their scale over the run, plus 0.05 absolute for the metrics
        # that are differences of nearly equal Q-values (advantages, BCQ's -Q of near-zero Q); measured:
        # <= 0.5% relative for losses, ~0.04 absolute for those differences.
        assert (a - b).abs().max() <= 0.02 * b.abs().max() + 0.05, (key, a, b)
    for part in ("critic", "actor"):
        distance = relative_distance(weights(getattr(bf16, part)), weights(getattr(fp32, part)))
        assert distance < 2e-2, (part, distance)  # measured: <= 0.1% (BCQ's actor 0.7%)
    obs = torch.randn(64, dataset.obs_dim)
    assert (bf16.act(obs) - fp32.act(obs)).abs().max() < 0.05


@pytest.mark.parametrize("name", ["td3_bc", "cql"])
def test_bf16_is_deterministic(name, dataset):
    a, _ = run(name, dataset, n_updates=6, bf16=True)
    b, _ = run(name, dataset, n_updates=6, bf16=True)
    assert torch.equal(weights(a.critic), weights(b.critic))
    assert torch.equal(weights(a.actor), weights(b.actor))


@pytest.fixture(scope="module")
def exported(dataset, tmp_path_factory):
    """name -> a toy policy file of each algorithm (untrained: the graph, not the weights, decides the path)."""
    out = tmp_path_factory.mktemp("policies")
    paths = {}
    for name in ALGOS:
        # BCQ with its perturbation actor: 100 latents through three networks, over NUMPY_MAX_MACS at
        # these widths, so auto's torch branch is exercised too.
        algo, _ = make(name, dataset, **({"phi": 0.05} if name == "bcq" else {}))
        paths[name] = export_policy(algo.actor, Normalizer.fit(dataset.observations), out / f"{name}.pt2",
                                    {"act_dim": dataset.act_dim})
    return paths


def edge_observations(dataset, n=24):
    """Random, in-distribution, all-zero and extreme (saturating) observations, float32."""
    rng = np.random.default_rng(7)
    mean, std = dataset.observations.mean(0), dataset.observations.std(0)
    rows = [rng.normal(size=(n, dataset.obs_dim)), mean + std * rng.normal(size=(n, dataset.obs_dim)),
            np.zeros((1, dataset.obs_dim)), 1e4 * rng.normal(size=(4, dataset.obs_dim)),
            np.full((1, dataset.obs_dim), -1e6)]
    return np.concatenate(rows).astype(np.float32)


def module_actions(policy, x):
    with torch.inference_mode():  # one row at a time, as the node calls it (batched GEMMs round differently)
        return np.stack([policy.module(torch.as_tensor(row[None])).numpy()[0] for row in x]).astype(np.float64)


def assert_reproduces(backend, got, ref, scale):
    if backend == "torch":  # the same aten kernels in the same order
        np.testing.assert_array_equal(got, ref)
    else:  # numpy sums the products in another order: float32 rounding (LoadedPolicy's load check)
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * scale)


@pytest.mark.parametrize("name", ALGOS)
def test_auto_backend_is_a_fast_path_that_reproduces_the_module(name, exported, dataset):
    policy = LoadedPolicy(exported[name])
    assert policy.fast_path and policy.backend in ("numpy", "torch"), policy.backend
    # BCQ's policy runs 100 latents through three networks, IRIS's 100 subgoals x 10 actions through its
    # value: torch's GEMMs, not numpy's einsum loops.
    assert policy.backend == ("torch" if policy.product_macs > NUMPY_MAX_MACS else "numpy")
    assert (policy.backend == "torch") == (name in ("bcq", "iris"))
    x = edge_observations(dataset)
    got = np.stack([policy(row) for row in x])
    assert got.shape == (len(x), dataset.act_dim) and np.isfinite(got).all()
    for part, scale in ((slice(0, -5), 1.0), (slice(-5, None), 1e6)):
        assert_reproduces(policy.backend, got[part], module_actions(policy, x[part]), scale)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
@pytest.mark.parametrize("name", ALGOS)
def test_each_flat_backend_reproduces_the_module_on_batches(name, backend, exported, dataset):
    """Both flat programs exist for every algorithm; batched input (the graph is batch-polymorphic) too."""
    policy = LoadedPolicy(exported[name], backend=backend)
    assert policy.backend == backend
    x = edge_observations(dataset)[:-5]
    got = np.stack([policy(row) for row in x])
    assert_reproduces(backend, got, module_actions(policy, x), 1.0)
    batch = x[:7]
    run = flat_program(policy.module, backend)
    with torch.inference_mode():
        ref = policy.module(torch.as_tensor(batch)).numpy()
        flat = run(batch if backend == "numpy" else torch.as_tensor(batch))
    assert_reproduces(backend, np.asarray(flat, dtype=np.float64), ref.astype(np.float64), 1.0)
