import math

import pytest
import torch
from torch import nn

from uavrl.algos.networks import (
    CriticQ,
    DeterministicActor,
    GaussianActor,
    RunningMeanStd,
    SquashedGaussianActor,
    ValueCritic,
    mlp,
)


def test_mlp_layout():
    net = mlp(3, (5, 7), 2, output_activation=nn.Tanh)
    kinds = [type(m) for m in net]
    assert kinds == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear, nn.Tanh]
    assert net(torch.zeros(4, 3)).shape == (4, 2)


def test_actor_keys_and_range():
    actor = DeterministicActor(3, 2, (16, 16))
    assert "0.weight" in actor.state_dict() and "4.bias" in actor.state_dict()
    out = actor(100 * torch.randn(64, 3))
    assert out.shape == (64, 2) and out.abs().max() <= 1.0


def test_critic_action_joins_after_first_layer_like_the_ddpg_paper():
    critic = CriticQ(obs_dim=6, act_dim=2, hidden=(128, 128), action_at_layer=1)
    assert critic.state_net[0].in_features == 6 and critic.state_net[0].out_features == 128
    assert critic.q_net[0].in_features == 128 + 2
    assert critic.q_net[-1].out_features == 1 and isinstance(critic.q_net[-1], nn.Linear)
    assert critic(torch.zeros(5, 6), torch.zeros(5, 2)).shape == (5,)
    flat = CriticQ(6, 2, (32,), action_at_layer=0)
    assert len(flat.state_net) == 0 and flat.q_net[0].in_features == 8
    with pytest.raises(ValueError, match="action_at_layer"):
        CriticQ(6, 2, (32,), action_at_layer=2)


def test_layer_norm_critic_normalises_each_hidden_layer_by_hand():
    torch.manual_seed(0)
    critic = CriticQ(obs_dim=6, act_dim=2, hidden=(16, 8), action_at_layer=1, layer_norm=True)
    kinds = [type(m) for m in (*critic.state_net, *critic.q_net)]
    assert kinds == [nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear]
    obs, action = torch.randn(5, 6), torch.randn(5, 2)

    def norm(x, layer):  # (x - mean) / sqrt(var + eps) over the width, then scale and shift
        z = (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, unbiased=False, keepdim=True)
                                                        + layer.eps)  # fmt: skip
        return z * layer.weight + layer.bias

    with torch.no_grad():
        critic.state_net[1].weight.uniform_(0.5, 2.0)  # not the identity's 1 and 0
        critic.q_net[1].bias.uniform_(-0.5, 0.5)
        h = torch.relu(norm(critic.state_net[0](obs), critic.state_net[1]))
        h = torch.relu(norm(critic.q_net[0](torch.cat([h, action], -1)), critic.q_net[1]))
        expected = critic.q_net[3](h).squeeze(-1)
        torch.testing.assert_close(critic(obs, action), expected, atol=1e-6, rtol=1e-5)
    plain = CriticQ(6, 2, (16, 8), action_at_layer=1)  # off: the layout checkpoints hold
    assert not any(isinstance(m, nn.LayerNorm) for m in plain.modules())


def test_squashed_gaussian_log_prob_matches_torch_tanh_transform():
    torch.manual_seed(0)
    actor = SquashedGaussianActor(3, 2, (16,))
    obs = torch.randn(200, 3)
    action, log_prob = actor(obs, torch.Generator().manual_seed(1))
    h = actor.trunk(obs)
    base = torch.distributions.Normal(
        actor.mean(h), actor.log_std(h).clamp(actor.LOG_STD_MIN, actor.LOG_STD_MAX).exp()
    )
    ref = torch.distributions.TransformedDistribution(
        base, [torch.distributions.transforms.TanhTransform()]
    )
    a = action.clamp(-1 + 1e-6, 1 - 1e-6)
    torch.testing.assert_close(log_prob, ref.log_prob(a).sum(-1), atol=2e-3, rtol=1e-3)
    assert actor.deterministic(obs).abs().max() <= 1.0


def test_gaussian_actor_and_value_shapes():
    actor = GaussianActor(3, 2, (8, 8), init_log_std=-0.5)
    dist = actor.distribution(torch.zeros(4, 3))
    assert dist.mean.shape == (4, 2)
    torch.testing.assert_close(dist.stddev, torch.full((4, 2), math.exp(-0.5)))
    assert ValueCritic(3, (8,))(torch.zeros(4, 3)).shape == (4,)


def test_running_mean_std_matches_pooled_statistics():
    rms = RunningMeanStd(3, epsilon=0.0)
    batches = [torch.randn(n, 3) * 3 + 1 for n in (10, 50, 7)]
    for b in batches:
        rms.update(b)
    pooled = torch.cat(batches)
    torch.testing.assert_close(rms.mean, pooled.mean(0), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(rms.var, pooled.var(0, unbiased=False), atol=1e-4, rtol=1e-4)
    normalised = rms(pooled)
    torch.testing.assert_close(normalised.mean(0), torch.zeros(3), atol=1e-4, rtol=0)
    assert set(rms.state_dict()) == {"mean", "var", "count"}
