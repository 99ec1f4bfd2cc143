"""The contract every algorithm meets (parametrized over the registry, so a new one is covered):
update, targets, pretraining, save/load, export, determinism and exact resume."""

import io
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from fdq_core.algos import ALGORITHMS
from fdq_core.algos.base import soft_update
from fdq_core.training import TrainConfig, Trainer
from helpers import SMALL_NETS, linear_system_dataset, make_algo, weights

ALGOS = sorted(ALGORITHMS)
Q_ALGOS = [name for name in ALGOS if ALGORITHMS[name].uses_q_network]  # not the BC baselines
SMALL = SMALL_NETS


@pytest.fixture(scope="module")
def dataset():
    """Every other episode ends in a terminal (a task end), so filtered BC has episodes to keep."""
    data = linear_system_dataset(1000)
    ends = np.nonzero(data.timeouts)[0][::2]
    data.terminals[ends], data.timeouts[ends] = True, False
    return data


@pytest.mark.parametrize("name", ALGOS)
def test_update_returns_finite_namespaced_metrics_and_moves_weights(name, dataset):
    algo, sampler = make_algo(name, dataset)
    algo.start_training()
    critic_before, actor_before = weights(algo.critic), weights(algo.actor)
    for _ in range(4):
        metrics = algo.update(sampler.sample(64))
    assert metrics and all(k.split("/")[0] in {"losses", "charts"} for k in metrics)
    assert all(np.isfinite(v) for v in metrics.values())
    # BC trains its actor only: the base's Q-network stays as built.
    assert torch.equal(weights(algo.critic), critic_before) != algo.uses_q_network
    assert not torch.equal(weights(algo.actor), actor_before)
    a = algo.act(sampler.sample(16).observations)
    assert a.shape == (16, dataset.act_dim) and a.abs().max() <= 1.0


@pytest.mark.parametrize("name", Q_ALGOS)
def test_pretraining_updates_only_trunk_and_dynamics_head(name, dataset):
    algo, sampler = make_algo(name, dataset)
    q_head, actor = weights(algo.critic.q_head), weights(algo.actor)
    trunk, dyn = weights(algo.critic.trunk), weights(algo.critic.dynamics_head)
    first = algo.pretrain_update(sampler.sample(128))["pretrain/dynamics_loss"]
    for _ in range(300):
        last = algo.pretrain_update(sampler.sample(128))["pretrain/dynamics_loss"]
    assert last < 0.5 * first
    assert torch.equal(weights(algo.critic.q_head), q_head)
    assert torch.equal(weights(algo.actor), actor)
    assert not torch.equal(weights(algo.critic.trunk), trunk)
    assert not torch.equal(weights(algo.critic.dynamics_head), dyn)
    algo.start_training()  # every critic target starts from the pretrained critic
    torch.testing.assert_close(weights(algo.critic_target), weights(algo.critic))


def test_soft_update_is_polyak_averaging():
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    expected = 0.9 * weights(a) + 0.1 * weights(b)
    soft_update(a, b, 0.1)
    torch.testing.assert_close(weights(a), expected)


@pytest.mark.parametrize("name", ALGOS)
def test_state_dict_round_trip_continues_identically(name, dataset):
    algo, sampler = make_algo(name, dataset)
    algo.start_training()
    for _ in range(3):
        algo.update(sampler.sample(32))
    buffer = io.BytesIO()  # through bytes, as a checkpoint file would be
    torch.save(algo.state_dict(), buffer)
    buffer.seek(0)
    copy_algo, _ = make_algo(name, dataset, seed=99)
    copy_algo.load_state_dict(torch.load(buffer, weights_only=True))
    batch = sampler.sample(32)
    torch.manual_seed(5)
    m1 = algo.update(batch)
    torch.manual_seed(5)
    m2 = copy_algo.update(batch)
    assert m1 == m2
    for _ in range(2):  # further steps, so every optimizer (delayed actors too) has stepped
        batch = sampler.sample(32)
        torch.manual_seed(6)
        algo.update(batch)
        torch.manual_seed(6)
        copy_algo.update(batch)
    for module in algo.modules():
        torch.testing.assert_close(
            weights(algo.modules()[module]),
            weights(copy_algo.modules()[module]), rtol=0, atol=0,
        )


def run_trainer(name, dataset, out, steps=60, seed=0, **kw):
    rate = 0.25 if ALGORITHMS[name].uses_q_network else 0.0  # BC: nothing to pretrain
    cfg = TrainConfig(algo=name, total_steps=steps, pretrain_rate=rate, batch_size=32, seed=seed,
                      log_interval=10, checkpoint_interval=20, progress=False, algo_params=SMALL, **kw)
    return Trainer(cfg, dataset, out)


@pytest.mark.parametrize("name", ALGOS)
def test_same_seed_same_weights(name, dataset, tmp_path):
    a = run_trainer(name, dataset, tmp_path / "a")
    a.run()
    b = run_trainer(name, dataset, tmp_path / "b")
    b.run()
    c = run_trainer(name, dataset, tmp_path / "c", seed=1)
    c.run()
    torch.testing.assert_close(weights(a.algo.critic), weights(b.algo.critic), rtol=0, atol=0)
    torch.testing.assert_close(weights(a.algo.actor), weights(b.algo.actor), rtol=0, atol=0)
    assert not torch.equal(weights(a.algo.actor), weights(c.algo.actor))


@pytest.mark.parametrize("name", ALGOS)
@pytest.mark.parametrize("stop_at", [7, 33])  # inside pretraining (15 steps) and inside training
def test_interrupted_run_resumes_to_the_uninterrupted_result(name, stop_at, dataset, tmp_path):
    full = run_trainer(name, dataset, tmp_path / "full")
    full.run()

    interrupted = run_trainer(name, dataset, tmp_path / "resumed")
    original_update = interrupted.algo.update, interrupted.algo.pretrain_update

    def stop_after(fn):
        def wrapped(batch):
            out = fn(batch)
            if interrupted.step + 1 >= stop_at:
                interrupted.request_stop()
            return out
        return wrapped

    interrupted.algo.update, interrupted.algo.pretrain_update = map(stop_after, original_update)
    result = interrupted.run()
    assert not result.finished and result.step == stop_at
    assert not (tmp_path / "resumed" / "policy.pt2").exists()

    resumed = run_trainer(name, dataset, tmp_path / "resumed")  # a fresh process would do exactly this
    assert resumed.run().finished
    for module in ("critic", "critic_target", "actor"):
        torch.testing.assert_close(
            weights(getattr(resumed.algo, module)), weights(getattr(full.algo, module)), rtol=0, atol=0
        )
    rows = (tmp_path / "resumed" / "metrics.csv").read_text().splitlines()
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps == sorted(steps), "resume must not duplicate metric rows"


@pytest.mark.parametrize("name", ALGOS)
def test_exported_policy_loads_without_fdq_and_matches(name, dataset, tmp_path):
    trainer = run_trainer(name, dataset, tmp_path / "run", steps=20)
    result = trainer.run()
    obs = dataset.observations[:5]
    expected = trainer.policy_fn()(obs)
    script = textwrap.dedent(f"""
        import json, sys, numpy as np, torch
        extra = {{"fdq_policy.json": ""}}
        policy = torch.export.load({str(result.policy_path)!r}, extra_files=extra).module()
        meta = json.loads(extra["fdq_policy.json"])
        obs = torch.tensor(np.array({obs.tolist()!r}, dtype=np.float32))
        out = policy(obs)
        single = policy(obs[:1])
        huge = policy(obs * 1e6)
        assert not any(m.startswith("fdq") for m in sys.modules), "export must not need fdq"
        print(json.dumps({{"out": out.tolist(), "single": single.tolist(), "huge_max": huge.abs().max().item(),
                           "meta": meta}}))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    import json

    got = json.loads(proc.stdout.strip().splitlines()[-1])
    np.testing.assert_allclose(np.array(got["out"]), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.array(got["single"])[0], expected[0], rtol=1e-5, atol=1e-6)
    assert got["huge_max"] <= 1.0  # action clipping is part of the artifact
    assert got["meta"]["obs_dim"] == dataset.obs_dim and got["meta"]["act_dim"] == dataset.act_dim
    assert got["meta"]["algo"] == name and len(got["meta"]["feature_names"]) == dataset.obs_dim
