"""The device-set actor-critic: order and absent slots change nothing, closed channels choose
none, a sequence equals its steps, and hybrid PPO trains it on the IoT count layout."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from uavrl.algos.hppo import (
    HPPOConfig,
    SequenceBatch,
    build_network,
    evaluate_sequences,
    sample_allocation,
)
from uavrl.algos.set_encoder import SetActorCritic, count_layout_devices
from uavrl.core.hybrid import hybrid_spec
from uavrl.tasks.iot_collection import IoTCollectionEnv

pytestmark = pytest.mark.usefixtures("single_torch_thread")
# float32 sums over a different order of the same terms (pooling, attention): a few ulp
TOL = 1e-5


def make(num_devices=6, num_channels=3, **kwargs):
    env = IoTCollectionEnv(num_envs=8, num_devices=num_devices, num_channels=num_channels,
                           count_features=True, layout="uniform", **kwargs)  # fmt: skip
    obs, _ = env.reset(seed=3)
    for _ in range(5):  # some devices linked, some data collected
        obs, *_ = env.step({"path": torch.zeros(8, 2),
                            "allocation": torch.arange(num_channels).expand(8, -1)})  # fmt: skip
    spec = hybrid_spec(env.single_action_space)
    config = replace(HPPOConfig(set_encoder=True), path_dim=2, num_slots=spec.num_slots,
                     num_choices=spec.num_choices)  # fmt: skip
    torch.manual_seed(0)
    net = build_network(obs.shape[1], config)
    return env, obs, net


def permute_devices(obs: torch.Tensor, d: int, perm: torch.Tensor) -> torch.Tensor:
    """The same observation with device slot ``perm[j]`` moved to slot ``j``."""
    out = obs.clone()
    offset = obs[:, 8 : 8 + 2 * d].view(-1, d, 2)[:, perm]
    out[:, 8 : 8 + 2 * d] = offset.reshape(-1, 2 * d)
    for start in (8 + 2 * d, 8 + 3 * d, 8 + 4 * d, 9 + 5 * d):
        out[:, start : start + d] = obs[:, start : start + d][:, perm]
    return out


def outputs(net, obs):
    features, _ = net.encode(obs, net.initial_state(obs.shape[0]))
    return net.heads(features)


def test_permuting_the_devices_permutes_the_pointers_and_changes_nothing_else():
    _, obs, net = make()
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    mean, std, logits, value = outputs(net, obs)
    mean_p, _, logits_p, value_p = outputs(net, permute_devices(obs, 6, perm))
    assert torch.allclose(mean_p, mean, atol=TOL) and torch.allclose(value_p, value, atol=TOL)
    assert torch.allclose(logits_p[..., :6], logits[..., :6][..., perm], atol=TOL)
    assert torch.allclose(logits_p[..., 6], logits[..., 6], atol=TOL)  # "none"


def test_absent_slots_change_nothing():
    """Six devices, or the same six plus four absent slots: the same path, value and
    pointers (the absent ones are never available)."""
    env, obs, net = make()
    d = 6
    wide = torch.zeros(8, 9 + 6 * (d + 4))
    D = d + 4
    wide[:, :8] = obs[:, :8]
    wide[:, 8 : 8 + 2 * d] = obs[:, 8 : 8 + 2 * d]
    for src, dst in ((8 + 2 * d, 8 + 2 * D), (8 + 3 * d, 8 + 3 * D), (8 + 4 * d, 8 + 4 * D),
                     (9 + 5 * d, 9 + 5 * D)):  # fmt: skip
        wide[:, dst : dst + d] = obs[:, src : src + d]
    wide[:, 8 + 5 * D] = obs[:, 8 + 5 * d]
    wide[:, 8 + 2 * d : 8 + 2 * D] = 0.37  # absent slots' offsets are never read
    assert count_layout_devices(wide.shape[1]) == D
    mean, _, logits, value = outputs(net, obs)
    mean_w, _, logits_w, value_w = outputs(net, wide)
    assert torch.allclose(mean_w, mean, atol=TOL) and torch.allclose(value_w, value, atol=TOL)
    assert torch.allclose(logits_w[..., :d], logits[..., :d], atol=TOL)
    assert torch.allclose(logits_w[..., -1], logits[..., -1], atol=TOL)
    assert not bool(net.availability(wide)[:, d:].any())


def test_channels_beyond_the_usable_count_can_only_choose_none():
    env, obs, net = make(num_channels=4, min_channels=1)
    _, _, logits, _ = outputs(net, obs)
    allocation, _, _ = sample_allocation(logits, net.availability(obs), torch.Generator())
    usable = env.usable_channels
    assert int(usable.min()) < 4  # the seed gives some closed channels
    closed = torch.arange(4)[None, :] >= usable[:, None]
    assert bool((allocation[closed] == 6).all())


def test_a_sequence_equals_its_steps_and_for_counts_shares_the_weights():
    env, _, net = make()
    t_len, batch = 6, 8
    obs_seq, starts = [], []
    obs, _ = env.reset(seed=5)
    for t in range(t_len):
        obs_seq.append(obs)
        starts.append(torch.full((batch,), t == 0))
        obs, *_ = env.step({"path": torch.rand(batch, 2) * 2 - 1,
                            "allocation": torch.full((batch, 3), 6)})  # fmt: skip
    obs_seq, starts = torch.stack(obs_seq), torch.stack(starts)
    state = net.initial_state(batch)
    stepped, s = [], state
    for t in range(t_len):
        features, s = net.encode(obs_seq[t], s, starts[t])
        stepped.append(features)
    sequence = net.encode_sequence(obs_seq, state, starts)
    assert torch.allclose(sequence, torch.stack(stepped), atol=TOL)
    two = net.for_counts(6, 2)
    assert two.spec.num_slots == 2 and two.path_mean is net.path_mean
    assert outputs(two, obs_seq[-1])[2].shape == (batch, 2, 7)


def test_the_replayed_log_probs_of_a_rollout_match_before_any_update():
    env, _, net = make()
    t_len, batch = 5, 8
    obs, _ = env.reset(seed=1)
    state = net.initial_state(batch)
    initial = state
    record = {k: [] for k in ("obs", "starts", "paths", "allocations", "log_probs")}
    starts = torch.ones(batch, dtype=torch.bool)
    gen = torch.Generator().manual_seed(0)
    for _ in range(t_len):
        with torch.no_grad():
            features, state = net.encode(obs, state, starts)
            mean, std, logits, _ = net.heads(features)
            path = mean + std * torch.randn(mean.shape, generator=gen)
            allocation, alloc_lp, _ = sample_allocation(logits, net.availability(obs), gen)
            path_lp = torch.distributions.Normal(mean, std).log_prob(path).sum(-1)
        for key, value in zip(record, (obs, starts, path, allocation, path_lp + alloc_lp),
                              strict=True):  # fmt: skip
            record[key].append(value)
        obs, _, terminated, truncated, _ = env.step({"path": path.clamp(-1, 1),
                                                     "allocation": allocation})  # fmt: skip
        starts = terminated | truncated
    stacked = {k: torch.stack(v) for k, v in record.items()}
    zeros = torch.zeros(t_len, batch)
    batch_data = SequenceBatch(**stacked, advantages=zeros, returns=zeros, values=zeros,
                               state=initial)  # fmt: skip
    with torch.no_grad():
        log_prob, _, _ = evaluate_sequences(net, batch_data)
    assert torch.allclose(log_prob, stacked["log_probs"], atol=1e-4)


def test_the_set_encoder_refuses_an_observation_without_the_count_layout():
    with pytest.raises(ValueError, match="count_features=True"):
        count_layout_devices(58)  # the plain layout of 10 devices
    with pytest.raises(ValueError, match="1 to 8 channels"):
        SetActorCritic(hybrid_spec(IoTCollectionEnv(num_envs=1, num_channels=9,
                                                    count_features=True).single_action_space),
                       32, True, -0.5)  # fmt: skip


def test_one_set_policy_flies_every_device_and_channel_count(tmp_path):
    """Untrained weights, so only the plumbing is checked: the protocol's adapter puts the
    policy on the line's 10 devices and 3 channels, and the grid flies it on every cell."""
    from uavrl.algos.hppo import HybridPolicy
    from uavrl.controllers.iot_planner import adapt_checkpoint
    from uavrl.eval.iot_collection import IoTEvalConfig, evaluate_grid, run_layout

    _, _, net = make(num_devices=20, num_channels=5)
    trained_on = {
        "num_devices": 20, "num_channels": 5, "min_devices": 5, "min_channels": 1,
        "count_features": True, "allocation_mode": "agent", "energy_penalty": 0.5,
    }  # fmt: skip
    policy, kwargs = adapt_checkpoint(HybridPolicy(net), trained_on)
    assert kwargs == {"num_devices": 10, "num_channels": 3, "count_features": True,
                      "energy_penalty": 0.5}  # fmt: skip
    result = run_layout(policy, kwargs, "A", 2)
    assert result.config.num_devices == 10 and len(result.devices) == 10
    config = IoTEvalConfig(episodes=2, grid=True, grid_layout="ring", grid_devices=(7,),
                           grid_channels=(1, 4), reference_generations=1)  # fmt: skip
    grid = evaluate_grid(config, False, tmp_path, policies={"set": (policy, kwargs)})
    for (n, k), cell in grid.items():
        assert cell["set"].config.num_devices == n and cell["set"].config.num_channels == k
        assert cell["set"].devices == cell["optimised reference"].devices


def test_a_set_policy_exports_to_onnx_and_matches_torch():
    pytest.importorskip("onnxruntime")
    from uavrl.algos.hppo import HybridPolicy
    from uavrl.controllers.iot_planner import for_counts
    from uavrl.export import compare_outputs, export_graph, onnx_session, policy_graph

    _, _, net = make(num_devices=20, num_channels=5)  # trained on 20 slots, flown on 10
    policy, kwargs = for_counts(HybridPolicy(net), {}, 10, 3)
    graph = policy_graph(policy)
    assert graph.kind == "hybrid-set" and [i.name for i in graph.inputs] == ["obs", "h", "c"]
    session = onnx_session(export_graph(graph).SerializeToString())
    # random inputs: floats to float32 noise, integer allocations exactly
    assert compare_outputs(graph, session, graph.example_inputs(16, torch.Generator())) < 1e-5
    env = IoTCollectionEnv(num_envs=4, **kwargs)
    obs, _ = env.reset(seed=0)
    action, state = policy.act(obs, policy.initial_state(4))
    zeros = torch.zeros(4, 128).numpy()
    path, allocation, h, _ = session.run(None, {"obs": obs.numpy(), "h": zeros, "c": zeros})
    assert (allocation == action["allocation"].numpy()).all()
    assert abs(path - action["path"].numpy()).max() < 1e-5
    assert abs(h - state[0].numpy()).max() < 1e-5
