"""Behaviour of uavrl/IoTCollection-v0 against hand-derivable numbers and the env contract."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import uavrl  # noqa: F401  (registers the ids)
from uavrl.physics.kinematic import KinematicState, kinematic_step
from uavrl.sensors.radio import achievable_rate
from uavrl.tasks.iot_collection import (
    IoTCollectionEnv,
    Layout,
    nominal_layout,
    split_observation,
)

F64 = torch.float64
L = 1000.0  # default region side (m)
# Only one reward term active: every other weight and penalty off.
NO_REWARD = dict(
    collection_weight=0.0,
    distance_weight=0.0,
    arrival_reward=0.0,
    failure_penalty=0.0,
    speed_penalty=0.0,
    acceleration_penalty=0.0,
    energy_penalty=0.0,
)


pytestmark = pytest.mark.usefixtures("single_torch_thread")


def dict_action(path: torch.Tensor, allocation) -> dict[str, torch.Tensor]:
    return {"path": path, "allocation": torch.as_tensor(allocation, dtype=torch.long)}


def random_action(env: IoTCollectionEnv, gen: torch.Generator) -> dict[str, torch.Tensor]:
    n, k, d = env.num_envs, env.config.num_channels, env.config.num_devices
    path = torch.rand(n, 2, generator=gen) * 2.0 - 1.0
    allocation = torch.randint(0, d + 1, (n, k), generator=gen)
    return {"path": path, "allocation": allocation}


def clone_state(state: KinematicState) -> KinematicState:
    return KinematicState(state.position.clone(), state.velocity.clone(), state.energy.clone())


# ---------------------------------------------------------------- registration, contract
@pytest.mark.parametrize("kwargs", [{}, {"allocation_mode": "greedy"}], ids=["agent", "greedy"])
def test_check_env_passes_for_registered_id(kwargs):
    env = gym.make("uavrl/IoTCollection-v0", **kwargs)
    check_env(env.unwrapped, skip_render_check=True)


def test_make_vec_gives_native_batched_env():
    env = gym.make_vec(
        "uavrl/IoTCollection-v0", num_envs=4, vectorization_mode="vector_entry_point"
    )
    assert isinstance(env, IoTCollectionEnv)
    assert env.num_envs == 4
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 8 + 5 * 10)  # 8 + 5 D, D = 10 devices
    assert isinstance(env.single_action_space, gym.spaces.Dict)
    assert env.single_action_space["allocation"].nvec.tolist() == [11, 11, 11]  # K = 3, D + 1


def test_greedy_mode_action_space_is_the_path_box():
    env = IoTCollectionEnv(2, allocation_mode="greedy")
    assert env.single_action_space == gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def test_observation_stays_in_observation_space_after_slowing_down():
    env = IoTCollectionEnv(1, num_devices=2, num_channels=1)
    env.reset(seed=0)
    # slow down from 30 m/s: 0.5 * 10 kg * (30^2 - 25^2) = 1375 J returned > ~100 J used
    obs, *_ = env.step(dict_action(torch.tensor([[-1.0, 0.0]]), [[2]]))
    assert env.single_observation_space.contains(obs[0].numpy())


# ---------------------------------------------------------------- determinism
def test_same_seed_same_trajectory_bit_for_bit():
    a, b = IoTCollectionEnv(6), IoTCollectionEnv(6)
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    assert torch.equal(oa, ob)
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        act = random_action(a, gen)
        oa, ra, ta, ua, ia = a.step(act)
        ob, rb, tb, ub, ib = b.step(act)
        assert torch.equal(oa, ob) and torch.equal(ra, rb)
        assert torch.equal(ta, tb) and torch.equal(ua, ub)
        assert torch.equal(ia["cost"], ib["cost"])
    assert torch.equal(a.remaining_data, b.remaining_data)


def test_different_seeds_give_different_random_layouts():
    a, b = IoTCollectionEnv(4, layout="random"), IoTCollectionEnv(4, layout="random")
    a.reset(seed=1)
    b.reset(seed=2)
    assert not torch.equal(a.device_position, b.device_position)
    # random: every device drawn in [0.05 L, 0.95 L]^2 plus jitter, clipped to the region
    xy = a.device_position[..., :2]
    assert bool(((xy >= 0.0) & (xy <= L)).all())
    assert torch.equal(a.device_position[..., 2], torch.zeros(4, 10))  # on the ground


# ---------------------------------------------------------------- observation
def test_reset_observation_matches_state_by_hand():
    env = IoTCollectionEnv(8, layout="random")
    obs, _ = env.reset(seed=5)
    parts = split_observation(obs, 10)
    start = torch.tensor([0.05 * L, 0.05 * L])
    uav = torch.tensor([0.05 * L, 0.05 * L, -100.0], dtype=F64).expand(8, 3)
    torch.testing.assert_close(parts.position, torch.full((8, 2), 0.05))
    # 30 m/s toward the destination (diagonal), / max speed 50 m/s
    torch.testing.assert_close(parts.velocity, torch.full((8, 2), 0.6 / math.sqrt(2.0)))
    torch.testing.assert_close(parts.to_destination, torch.full((8, 2), 0.9))
    assert torch.equal(parts.energy, torch.ones(8))
    assert torch.equal(parts.time_left, torch.ones(8))
    devices = env.device_position.double()
    torch.testing.assert_close(
        parts.device_offset, ((devices[..., :2] - start.double()) / L).float()
    )
    # rate by hand: single-channel rate, zero beyond the 250 m link distance
    rate = achievable_rate(uav, devices)
    dist = (uav[:, None, :] - devices).norm(dim=-1)
    rate = torch.where(dist <= 250.0, rate, torch.zeros_like(rate))
    # remaining data (all full at reset) is reported only over a link by default ...
    assert torch.equal(parts.remaining, (dist <= 250.0).float())
    assert 0 < int((dist <= 250.0).sum()) < 80  # both cases occur
    # ... and everywhere with the oracle view
    full = IoTCollectionEnv(8, layout="random", data_visibility="full")
    full_obs, _ = full.reset(seed=5)
    assert torch.equal(split_observation(full_obs, 10).remaining, torch.ones(8, 10))
    torch.testing.assert_close(full_obs[:, :28], obs[:, :28])
    below = float(achievable_rate(uav[:1], uav[:1, None, :] + torch.tensor([0.0, 0.0, 100.0])))
    assert below == pytest.approx(6.1301517e6, rel=1e-7)  # straight above at 100 m
    torch.testing.assert_close(parts.rate, (rate / below).float(), rtol=1e-5, atol=1e-7)
    assert torch.equal(parts.available, rate > 0)
    assert bool(parts.available.any()) and bool((~parts.available).any())
    # the mask is the last D entries, as the hybrid contract requires
    assert torch.equal(obs[:, -10:], (rate > 0).float())


def test_split_observation_rejects_a_wrong_width():
    with pytest.raises(ValueError, match="58"):
        split_observation(torch.zeros(2, 57), 10)


# ---------------------------------------------------------------- data accounting
def one_device_env(**kwargs) -> IoTCollectionEnv:
    env = IoTCollectionEnv(
        1, num_devices=1, num_channels=1, layout="A", layout_jitter=0.0, **kwargs
    )
    env.reset(seed=0)
    return env


def expected_bits(env: IoTCollectionEnv, device_xyz: list[float]) -> tuple[float, float]:
    """Rate at the step's midpoint (zero acceleration) x dt, and the device's volume."""
    before = clone_state(env.state)
    after, _ = kinematic_step(before, torch.zeros(1, 2), env.aircraft, env.config.agent_dt)
    midpoint = 0.5 * (before.position + after.position)
    # path [0, 0]: no acceleration, the midpoint is position + v dt / 2
    v = before.velocity[0]
    hand = before.position[0] + torch.cat([v * 0.5, torch.zeros(1)])
    torch.testing.assert_close(midpoint[0], hand)
    device = torch.tensor([[device_xyz]], dtype=F64)
    rate = float(achievable_rate(midpoint.double(), device)[0, 0])
    return rate * env.config.agent_dt, float(env.initial_data[0, 0])


@pytest.mark.parametrize(
    "volume", [{}, {"data_volume_min": 1e5, "data_volume_max": 1e5}], ids=["rate", "volume"]
)
def test_collected_bits_are_min_of_volume_and_midpoint_rate_times_dt(volume):
    env = one_device_env(**volume)
    device = [100.0, 80.0, 0.0]  # ~120 m from the UAV at (50, 50, -100): in range
    env.device_position[0, 0] = torch.tensor(device)
    capacity, total = expected_bits(env, device)
    assert 5e6 < capacity < 7e6  # about 6 Mbit/s at ~120 m
    _, reward, *_ = env.step(dict_action(torch.zeros(1, 2), [[0]]))
    collected = total - float(env.remaining_data[0, 0])
    assert collected == pytest.approx(min(total, capacity), rel=1e-5)
    assert float(env.collected_step[0]) == pytest.approx(collected, rel=1e-12)
    if volume:  # 1e5 bits < capacity: the device is done
        assert float(env.remaining_data[0, 0]) == 0.0


def test_idle_channel_collects_nothing():
    env = one_device_env()
    env.device_position[0, 0] = torch.tensor([100.0, 80.0, 0.0])
    total = float(env.initial_data[0, 0])
    env.step(dict_action(torch.zeros(1, 2), [[1]]))  # value D = 1: idle
    assert float(env.remaining_data[0, 0]) == total
    assert env.allocation.tolist() == [[-1]]


def test_out_of_range_device_collects_nothing_even_if_allocated():
    env = one_device_env()
    # midpoint ~ (60.6, 60.6, -100); device 400 m north of the start: > 250 m away
    env.device_position[0, 0] = torch.tensor([450.0, 50.0, 0.0])
    total = float(env.initial_data[0, 0])
    obs, *_ = env.step(dict_action(torch.zeros(1, 2), [[0]]))
    assert float(env.remaining_data[0, 0]) == total
    parts = split_observation(obs, 1)
    assert float(parts.rate[0, 0]) == 0.0 and not bool(parts.available[0, 0])


# ---------------------------------------------------------------- allocation constraints
def two_device_env(**kwargs) -> IoTCollectionEnv:
    env = IoTCollectionEnv(1, num_devices=2, num_channels=2, layout_jitter=0.0, **kwargs)
    env.reset(seed=0)
    env.device_position[0] = torch.tensor([[100.0, 80.0, 0.0], [80.0, 120.0, 0.0]])
    return env


def test_two_channels_on_one_device_count_once_and_lowest_channel_keeps_it():
    env = two_device_env()
    capacity, total = expected_bits(env, [100.0, 80.0, 0.0])
    env.step(dict_action(torch.zeros(1, 2), [[0, 0]]))
    assert env.allocation.tolist() == [[0, -1]]  # channel 1 idles
    collected = total - float(env.remaining_data[0, 0])
    assert collected == pytest.approx(capacity, rel=1e-5)  # one channel's rate, not two
    assert float(env.remaining_data[0, 1]) == float(env.initial_data[0, 1])
    # device 1 on channel 1 while channel 0 idles
    env = two_device_env()
    env.step(dict_action(torch.zeros(1, 2), [[2, 1]]))
    assert env.allocation.tolist() == [[-1, 1]]
    assert float(env.remaining_data[0, 0]) == float(env.initial_data[0, 0])
    assert float(env.remaining_data[0, 1]) < float(env.initial_data[0, 1])


def test_strict_allocation_rejects_a_shared_device():
    env = two_device_env(strict_allocation=True)
    with pytest.raises(ValueError, match="both pick device 0"):
        env.step(dict_action(torch.zeros(1, 2), [[0, 0]]))
    env.step(dict_action(torch.zeros(1, 2), [[0, 1]]))  # feasible: accepted
    assert env.allocation.tolist() == [[0, 1]]


@pytest.mark.parametrize(
    "action, message",
    [
        (dict_action(torch.zeros(2, 2), [[-1, 0, 0]] * 2), "allocation"),
        (dict_action(torch.zeros(2, 2), [[11, 0, 0]] * 2), "allocation"),
        (dict_action(torch.zeros(2, 2), [[0, 0]] * 2), "allocation"),
        ({"path": torch.zeros(2, 2), "allocation": torch.zeros(2, 3)}, "allocation"),
        (dict_action(torch.zeros(2, 3), [[0, 0, 0]] * 2), "path"),
        (dict_action(torch.full((2, 2), math.nan), [[0, 0, 0]] * 2), "NaN"),
        (dict_action(torch.full((2, 2), 1.5), [[0, 0, 0]] * 2), r"outside \[-1, 1\]"),
        (torch.zeros(2, 2), "dict"),
        ({"path": torch.zeros(2, 2)}, "dict"),
    ],
    ids=[
        "alloc-negative", "alloc-above-D", "alloc-shape", "alloc-float", "path-shape",
        "path-nan", "path-outside", "not-a-dict", "missing-key",
    ],
)  # fmt: skip
def test_bad_actions_are_rejected(action, message):
    env = IoTCollectionEnv(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_greedy_mode_rejects_bad_paths():
    env = IoTCollectionEnv(2, allocation_mode="greedy")
    env.reset(seed=0)
    for bad in (torch.zeros(2, 3), torch.full((2, 2), math.nan), torch.full((2, 2), 1.5)):
        with pytest.raises(ValueError):
            env.step(bad)


# ---------------------------------------------------------------- data is never corrupted
def test_remaining_data_stays_in_bounds_and_episode_metric_is_total_minus_remaining():
    n = 8
    # episodes end within the 64 steps; the oracle view shows every device's remaining data
    env = IoTCollectionEnv(n, max_flight_time=20.0, data_visibility="full")
    env.reset(seed=3)
    gen = torch.Generator().manual_seed(1)
    running = torch.zeros(n, dtype=F64)  # bits collected this episode, step by step
    finished = 0
    for _ in range(64):
        initial = env.initial_data.clone()
        before = env.remaining_data.clone()
        _, _, terminated, truncated, info = env.step(random_action(env, gen))
        done = terminated | truncated
        running += env.collected_step
        after = env.remaining_data
        live = ~done
        assert bool((after >= 0).all()) and bool((after <= env.initial_data).all())
        # a live row only loses data, exactly what the step collected
        assert bool((after[live] <= before[live]).all())
        torch.testing.assert_close(
            (initial - after)[live].sum(-1), running[live], rtol=1e-12, atol=1e-3
        )
        if bool(done.any()):
            episode = info["episode"]
            assert torch.equal(info["_episode"], done)
            final = split_observation(info["final_obs"], 10)
            assert bool((final.remaining >= 0).all()) and bool((final.remaining <= 1).all())
            total = initial.sum(-1)
            left = (final.remaining.double() * initial).sum(-1)
            metric = episode["data_collected_bits"].double()
            torch.testing.assert_close(metric[done], running[done], rtol=1e-6, atol=1.0)
            torch.testing.assert_close(metric[done], (total - left)[done], rtol=1e-6, atol=1e3)
            torch.testing.assert_close(
                episode["data_fraction"][done], (running / total).float()[done]
            )
            finished += int(done.sum())
            running[done] = 0.0
    assert finished >= n * 3  # 20 s episodes: three per row in 64 steps


# ---------------------------------------------------------------- reward
def test_collection_term_alone_is_weight_times_collected_over_total():
    cfg = {**NO_REWARD, "collection_weight": 10.0}
    env = IoTCollectionEnv(8, layout="random", allocation_mode="greedy", **cfg)
    env.reset(seed=2)
    initial = env.initial_data.clone()
    _, reward, *_ = env.step(torch.zeros(8, 2))
    collected = (initial - env.remaining_data).sum(-1)
    assert bool((collected > 0).any()) and bool((collected == 0).any())
    torch.testing.assert_close(reward, (10.0 * collected / initial.sum(-1)).float())


def test_distance_term_alone_follows_the_schedule():
    cfg = {**NO_REWARD, "distance_weight": 2.0, "distance_weight_min": 0.1}
    env = IoTCollectionEnv(3, **cfg)
    env.reset(seed=0)
    # path [0, 0]: straight at the destination at 30 m/s, 30 m closer per 1 s step
    for step in (1, 2, 3):
        _, reward, *_ = env.step(dict_action(torch.zeros(3, 2), [[10, 10, 10]] * 3))
        tau = step * 1.0 / 200.0
        w = 0.1 + 0.9 * tau**2
        torch.testing.assert_close(reward, torch.full((3,), 2.0 * w * 30.0 / L))


# ---------------------------------------------------------------- cost
def test_hard_acceleration_command_costs_one():
    env = IoTCollectionEnv(2)
    env.reset(seed=0)
    # |a| = 5 sqrt(2) = 7.07 > 4; end speed |(30 + 5, 5)| = 35.4 < 40; energy full
    _, reward, _, _, info = env.step(dict_action(torch.ones(2, 2), [[10, 10, 10]] * 2))
    assert torch.equal(info["cost"], torch.ones(2))
    assert torch.equal(env.acceleration_violations, torch.ones(2))
    assert torch.equal(env.speed_violations, torch.zeros(2))
    env.step(dict_action(torch.tensor([[1.0, 0.0], [0.1, 0.0]]), [[10, 10, 10]] * 2))
    # 5 > 4 again for row 0; 0.5 m/s^2 for row 1
    assert torch.equal(env.acceleration_violations, torch.tensor([2.0, 1.0]))


def test_gentle_command_costs_nothing_at_the_start():
    env = IoTCollectionEnv(2)
    env.reset(seed=0)
    _, _, _, _, info = env.step(dict_action(torch.full((2, 2), 0.1), [[10, 10, 10]] * 2))
    assert torch.equal(info["cost"], torch.zeros(2))


def test_overspeed_command_costs_one():
    env = IoTCollectionEnv(1, **NO_REWARD)
    env.reset(seed=0)
    env.state.velocity[:] = torch.tensor([38.0, 0.0])
    # +0.6 x 5 m/s^2 = 3 m/s^2 (< 4): commanded speed 41 m/s > 40 m/s
    _, _, _, _, info = env.step(dict_action(torch.tensor([[0.6, 0.0]]), [[10, 10, 10]]))
    assert torch.equal(info["cost"], torch.ones(1))
    assert torch.equal(env.speed_violations, torch.ones(1))
    assert torch.equal(env.acceleration_violations, torch.zeros(1))


# ---------------------------------------------------------------- termination
def test_arrival_terminates_with_reward_and_metric():
    env = IoTCollectionEnv(2, **{**NO_REWARD, "distance_weight": 2.0, "arrival_reward": 5.0})
    env.reset(seed=0)
    heading = torch.tensor([1.0, 1.0]) / math.sqrt(2.0)
    destination = torch.tensor([0.95 * L, 0.95 * L])
    env.state.position[:, :2] = destination - 110.0 * heading  # 80 m after one step
    env.prev_distance[:] = 110.0
    action = dict_action(torch.zeros(2, 2), [[10, 10, 10]] * 2)
    _, reward, terminated, truncated, info = env.step(action)
    assert bool(terminated.all()) and not bool(truncated.any())
    episode = info["episode"]
    assert torch.equal(episode["reached_destination"], torch.ones(2))
    assert torch.equal(episode["time_out"] + episode["energy_exhausted"], torch.zeros(2))
    w = 0.1 + 0.9 * (1.0 / 200.0) ** 2
    torch.testing.assert_close(reward, torch.full((2,), 5.0 + 2.0 * w * 30.0 / L))
    torch.testing.assert_close(episode["return"], reward)


def test_running_out_of_energy_terminates_as_failure():
    cfg = {**NO_REWARD, "failure_penalty": 5.0}
    env = IoTCollectionEnv(1, initial_energy=50.0, energy_reserve=0.0, **cfg)
    env.reset(seed=0)
    # ~100 W at 30 m/s: 50 J last half a step
    _, reward, terminated, truncated, info = env.step(
        dict_action(torch.zeros(1, 2), [[10, 10, 10]])
    )
    assert bool(terminated[0]) and not bool(truncated[0])
    episode = info["episode"]
    assert float(episode["energy_exhausted"][0]) == 1.0
    assert float(episode["reached_destination"][0]) == 0.0
    assert float(episode["energy_used_j"][0]) == pytest.approx(100.0, rel=0.05)
    assert float(reward[0]) == -5.0
    assert float(info["cost"][0]) == 1.0  # below the (zero) reserve


def test_flight_time_runs_out_after_three_steps():
    env = IoTCollectionEnv(2, max_flight_time=3.0, agent_dt=1.0)
    env.reset(seed=0)
    action = dict_action(torch.zeros(2, 2), [[10, 10, 10]] * 2)
    for _ in range(2):
        _, _, terminated, truncated, info = env.step(action)
        assert not bool(terminated.any()) and not bool(truncated.any())
        assert "episode" not in info
    _, _, terminated, truncated, info = env.step(action)
    assert bool(terminated.all()) and not bool(truncated.any())
    episode = info["episode"]
    assert torch.equal(episode["time_out"], torch.ones(2))
    assert torch.equal(episode["length"], torch.full((2,), 3))
    assert torch.equal(episode["flight_time_s"], torch.full((2,), 3.0))
    assert torch.equal(episode["reached_destination"], torch.zeros(2))


# ---------------------------------------------------------------- layouts
def test_nominal_layouts_by_hand():
    d = 10
    t = (np.arange(d) + 0.5) / d
    a = nominal_layout(Layout.A, d, L)
    np.testing.assert_allclose(a[:, 0], a[:, 1])
    np.testing.assert_allclose(a[:, 0], (0.1 + 0.8 * t) * L)
    b = nominal_layout(Layout.B, d, L)
    # "S" across the diagonal: north - east = sqrt(2) 0.25 L sin(2 pi t)
    np.testing.assert_allclose(b[:, 0] - b[:, 1], math.sqrt(2) * 0.25 * L * np.sin(2 * np.pi * t))
    np.testing.assert_allclose(b.sum(1), 2 * (0.1 + 0.8 * t) * L)  # centred on the diagonal
    side = np.sign(b[:, 0] - b[:, 1])
    assert side.tolist() == [1] * 5 + [-1] * 5  # left of the diagonal, then right
    c = nominal_layout(Layout.C, d, L)
    assert bool((c[:, 0] > c[:, 1]).all())  # left of the diagonal
    assert np.linalg.norm(c - [0.65 * L, 0.25 * L], axis=1).max() <= 0.18 * L + 1e-9
    dd = nominal_layout(Layout.D, d, L)
    assert bool((dd[:, 1] > dd[:, 0]).all())  # right of it
    np.testing.assert_allclose(dd, c[:, ::-1])  # the mirror image of C
    for bad in (Layout.RANDOM, Layout.MIXED):
        with pytest.raises(ValueError, match="nominal"):
            nominal_layout(bad, d, L)


def test_env_places_devices_at_the_nominal_layout_without_jitter():
    for layout in "ABCD":
        env = IoTCollectionEnv(2, layout=layout, layout_jitter=0.0)
        env.reset(seed=0)
        expected = torch.tensor(nominal_layout(Layout(layout), 10, L), dtype=torch.float32)
        torch.testing.assert_close(env.device_position[..., :2], expected.expand(2, 10, 2))


def test_reset_option_switches_the_layout():
    env = IoTCollectionEnv(3, layout="D", layout_jitter=0.0)
    env.reset(seed=0)
    xy = env.device_position[..., :2]
    assert bool((xy[..., 1] > xy[..., 0]).all())
    env.reset(seed=0, options={"layout": "C"})
    xy = env.device_position[..., :2]
    assert bool((xy[..., 0] > xy[..., 1]).all())
    assert env.episode_layout(0) is Layout.C
    # the layout stays for later resets (and autoresets)
    env.reset()
    assert bool((env.device_position[..., 0] > env.device_position[..., 1]).all())
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"density": 3})
    with pytest.raises(ValueError, match="layout"):
        env.reset(options={"layout": "Z"})


def test_mixed_layout_draws_fixed_layouts():
    env = IoTCollectionEnv(64, layout="mixed")
    env.reset(seed=0)
    assert set(env.device_layout.tolist()) == {0, 1, 2, 3}


# ---------------------------------------------------------------- config
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"num_devices": 0}, "num_devices"),
        ({"num_channels": 0}, "num_channels"),
        ({"layout": "Z"}, "layout"),
        ({"data_volume_max": 50e6}, "data_volume_max"),
        ({"allocation_mode": "human"}, "allocation_mode"),
        ({"data_visibility": "psychic"}, "data_visibility"),
        ({"energy_reserve": 20_000.0}, "energy_reserve"),
        ({"region_size": -1.0}, "region_size"),
        ({"num_devcies": 3}, "unknown IoTCollection option"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        IoTCollectionEnv(1, **kwargs)
