"""IoT planner: the tour against brute force, the greedy allocation against the radio model's,
and the closed loop on the four nominal layouts of uavrl/IoTCollection-v0."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from uavrl.controllers.iot_planner import (
    GreedyAllocationPolicy,
    IoTPlannerPolicy,
    greedy_allocation_from_obs,
    plan_tour,
    tour_length,
)
from uavrl.core.policy import Policy, reset_state
from uavrl.sensors.radio import greedy_allocation
from uavrl.tasks.iot_collection import IoTCollectionEnv

EVAL_SEED = 1_000_000


pytestmark = pytest.mark.usefixtures("single_torch_thread")


def path_length(start: np.ndarray, stops: np.ndarray, end: np.ndarray, order) -> float:
    """Length of start -> stops[order] -> end, by a plain loop."""
    points = [start, *(stops[i] for i in order), end]
    return sum(float(np.hypot(*(b - a))) for a, b in zip(points[:-1], points[1:], strict=True))


# ---------------------------------------------------------------- tour
@pytest.mark.parametrize("seed", range(12))
def test_tour_is_a_permutation_within_ten_percent_of_brute_force(seed):
    rng = np.random.default_rng(seed)
    count = 5 + seed % 2
    start, end = rng.uniform(0, 1000, 2), rng.uniform(0, 1000, 2)
    stops = rng.uniform(0, 1000, (count, 2))
    order = plan_tour(start, stops, end)
    assert sorted(order) == list(range(count))
    best = min(path_length(start, stops, end, p) for p in itertools.permutations(range(count)))
    length = path_length(start, stops, end, order)
    assert best - 1e-9 <= length <= 1.10 * best
    points = np.concatenate([start[None], stops, end[None]])
    assert tour_length(points, [0, *(i + 1 for i in order), count + 1]) == pytest.approx(length)


def test_stops_on_the_line_are_visited_in_order():
    rng = np.random.default_rng(7)
    start, end = np.array([50.0, 50.0]), np.array([950.0, 950.0])
    along = np.array([0.1, 0.25, 0.4, 0.55, 0.7, 0.9])
    perm = rng.permutation(len(along))
    stops = start + along[perm, None] * (end - start)
    order = plan_tour(start, stops, end)
    assert [float(along[perm[i]]) for i in order] == sorted(along.tolist())
    assert path_length(start, stops, end, order) == pytest.approx(float(np.hypot(*(end - start))))


def test_tour_of_no_and_one_stop():
    start, end = np.zeros(2), np.ones(2)
    assert plan_tour(start, np.zeros((0, 2)), end) == []
    assert plan_tour(start, np.array([[3.0, 4.0]]), end) == [0]


# ---------------------------------------------------------------- allocation
def test_greedy_allocation_from_obs_matches_the_radio_model_on_true_rates():
    env = IoTCollectionEnv(16, layout="random", allocation_mode="greedy")
    cfg = env.config
    obs, _ = env.reset(seed=4)
    gen = torch.Generator().manual_seed(0)
    in_range_counts = set()
    for _ in range(25):
        from_obs = greedy_allocation_from_obs(obs, cfg)
        reference = greedy_allocation(env.rates, env.remaining_data, cfg.num_channels)
        # A device out of link range (rate 0) carries nothing on a channel; the observation's
        # availability mask leaves that channel idle, the radio model fills it by index.
        rate_of_pick = env.rates.gather(1, reference.clamp_min(0))
        reference = torch.where((reference >= 0) & (rate_of_pick > 0), reference, -1)
        expected = torch.where(reference < 0, cfg.num_devices, reference)
        assert torch.equal(from_obs, expected)
        in_range_counts.update(((env.rates > 0) & (env.remaining_data > 0)).sum(1).tolist())
        obs, *_ = env.step(torch.rand(16, 2, generator=gen) * 2 - 1)
    assert {0, 1, 2, 3} <= in_range_counts  # idle, partly and fully used channels all met


def test_greedy_allocation_from_obs_serves_what_the_greedy_mode_serves():
    agent = IoTCollectionEnv(16, layout="random")
    greedy = IoTCollectionEnv(16, layout="random", allocation_mode="greedy")
    obs, _ = agent.reset(seed=9)
    greedy.reset(seed=9)
    for _ in range(20):
        path = torch.full((16, 2), 0.05)
        obs, ra, *_ = agent.step(
            {"path": path, "allocation": greedy_allocation_from_obs(obs, agent.config)}
        )
        _, rg, *_ = greedy.step(path)
        assert torch.equal(agent.remaining_data, greedy.remaining_data)
        assert torch.equal(ra, rg)
    assert bool((agent.remaining_data < agent.initial_data).any())


# ---------------------------------------------------------------- closed loop
class ZeroPath:
    """Straight ahead: path [0, 0] (the env starts heading for the destination)."""

    def initial_state(self, num_envs: int):
        return None

    def act(self, obs: torch.Tensor, state=None):
        return torch.zeros(obs.shape[0], 2), state


def first_episodes(policy: Policy, layout: str, n: int = 4) -> dict[str, torch.Tensor]:
    """Metrics of each row's first episode."""
    env = IoTCollectionEnv(n, layout=layout)
    obs, _ = env.reset(seed=EVAL_SEED)
    state = policy.initial_state(n)
    finished = torch.zeros(n, dtype=torch.bool)
    metrics: dict[str, torch.Tensor] = {}
    for _ in range(220):
        action, state = policy.act(obs, state)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated | truncated
        if bool(done.any()):
            new = done & ~finished
            for key, value in info["episode"].items():
                metrics.setdefault(key, torch.zeros(n, dtype=value.dtype))
                metrics[key] = torch.where(new, value, metrics[key])
            finished |= done
            state = reset_state(policy, state, done)
        if bool(finished.all()):
            break
    assert bool(finished.all()), "every row finishes an episode within 220 steps"
    return metrics


@pytest.mark.parametrize("layout", ["A", "B", "C", "D"])
def test_planner_arrives_within_limits_and_beats_straight_flight(layout):
    planner = IoTPlannerPolicy()
    assert isinstance(planner, Policy)
    done = first_episodes(planner, layout)
    assert torch.equal(done["reached_destination"], torch.ones(4))
    assert torch.equal(done["speed_violations"], torch.zeros(4))
    assert torch.equal(done["acceleration_violations"], torch.zeros(4))
    assert torch.equal(done["below_reserve"], torch.zeros(4))
    straight = first_episodes(GreedyAllocationPolicy(ZeroPath(), planner.task), layout)
    assert torch.equal(straight["reached_destination"], torch.ones(4))
    if layout in ("C", "D"):  # devices off the diagonal: the detour pays
        assert bool((done["data_collected_bits"] > straight["data_collected_bits"]).all())
