"""The shared Q-network: shapes, heads sharing one trunk, ensemble members independent."""

import pytest
import torch

from fdq_core.networks import DeterministicActor, EnsembleLinear, GaussianActor, SharedQNetwork


def test_shapes_of_both_heads():
    net = SharedQNetwork(obs_dim=19, act_dim=7, hidden_sizes=(64, 32), ensemble_size=2)
    obs, act = torch.randn(8, 19), torch.randn(8, 7)
    assert net(obs, act).shape == (2, 8)
    assert net.predict_next(obs, act).shape == (2, 8, 19)
    assert net.features(obs, act).shape == (2, 8, 32)
    q, nxt = net.q_and_next(obs, act)
    torch.testing.assert_close(q, net(obs, act))
    torch.testing.assert_close(nxt, net.predict_next(obs, act))


def test_heads_are_linear_on_the_shared_trunk():
    net = SharedQNetwork(4, 2, (16, 16), ensemble_size=1)
    obs, act = torch.randn(5, 4), torch.randn(5, 2)
    z = net.features(obs, act)[0]
    expected_q = z @ net.q_head.weight[0] + net.q_head.bias[0]
    torch.testing.assert_close(net(obs, act)[0], expected_q.squeeze(-1))
    assert set(map(id, net.pretrain_parameters())) == set(
        map(id, list(net.trunk.parameters()) + list(net.dynamics_head.parameters()))
    )


@pytest.mark.parametrize("out_features", [4, 1])  # 1: the Q heads' dot-product path
def test_batched_ensemble_equals_each_member_alone(out_features):
    torch.manual_seed(0)
    layer = EnsembleLinear(3, 6, out_features)
    x = torch.randn(3, 10, 6, requires_grad=True)
    out = layer(x)
    assert out.shape == (3, 10, out_features)
    for i in range(3):
        torch.testing.assert_close(out[i], x[i] @ layer.weight[i] + layer.bias[i])
    # and the same gradients as the plain product
    grads = torch.autograd.grad(out.square().sum(), [x, layer.weight, layer.bias])
    ref = torch.baddbmm(layer.bias, x, layer.weight)
    ref_grads = torch.autograd.grad(ref.square().sum(), [x, layer.weight, layer.bias])
    for g, r in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r)


def test_members_are_initialised_differently():
    net = SharedQNetwork(3, 1, (8,), ensemble_size=2)
    w = net.trunk.layers[0].weight
    assert not torch.equal(w[0], w[1])


def test_actors_stay_in_bounds():
    obs = torch.randn(64, 5) * 100
    for actor in (DeterministicActor(5, 3, (16,)), GaussianActor(5, 3, (16,))):
        a = actor(obs)
        assert a.shape == (64, 3)
        assert a.abs().max() <= 1.0
