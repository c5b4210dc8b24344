"""The simulated keyboard operator: blending, reaction delay, quiet when on course, seeding,
and that it rescues a poor agent among dense buildings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavrl.core.policy import reset_state
from uavrl.eval.hitl import (
    OperatorConfig,
    blend_batch,
    evaluate_density_sweep_with_operator,
    held_keys,
    with_simulated_operator,
)
from uavrl.eval.urban_pursuit import PursuitEvalConfig, evaluate_density_sweep
from uavrl.tasks.urban_pursuit import UrbanPursuitConfig
from uavrl.viewer.session import blend, human_vector

ENV = UrbanPursuitConfig()
QUIET = OperatorConfig(miss_probability=0.0, wrong_probability=0.0)
# The earlier default: escape rule on (4 m or 1 s ahead), brake rule off.
ESCAPE = OperatorConfig(
    miss_probability=0.0,
    wrong_probability=0.0,
    collision_distance=4.0,
    time_to_contact_s=1.0,
    brake_rule=False,
)


class Constant:
    """Feed-forward agent that always commands ``action``."""

    def __init__(self, action) -> None:
        self.action = torch.tensor(action, dtype=torch.float32)

    def initial_state(self, num_envs):
        return None

    def act(self, obs, state):
        return self.action.expand(obs.shape[0], 3).clone(), state


class Straight:
    """Naive pursuit: ``speed`` x the unit vector toward the target, blind to buildings."""

    def __init__(self, speed: float) -> None:
        self.speed = speed

    def initial_state(self, num_envs):
        return None

    def act(self, obs, state):
        rel = obs[:, :3]
        return self.speed * rel / rel.norm(dim=-1, keepdim=True).clamp_min(1e-6), state


def observation(rel_m, vel_ms, wall_north_m=None) -> torch.Tensor:
    """One hand-built observation: target offset and velocity (NED), optional wall north."""
    obs = torch.zeros(1, ENV.obs_dim)
    obs[0, 0:3] = torch.tensor(rel_m) / ENV.obs_distance_scale
    obs[0, 3:6] = torch.tensor(vel_ms) / ENV.max_horizontal_speed
    obs[0, 9:] = 1.0  # every ray at max range
    obs[0, 9 + ENV.num_horizontal_rays + 1] = 10.0 / ENV.ray_max_range  # down: 10 m up
    if wall_north_m is not None:
        # Ray 0 points north; its neighbours at +-22.5 deg see the wall a bit farther.
        obs[0, 9] = wall_north_m / ENV.ray_max_range
        obs[0, 10] = obs[0, 9 + 15] = wall_north_m / 0.924 / ENV.ray_max_range
    return obs


def test_blending_is_the_viewers_rule():
    agent = torch.tensor([[0.5, -1.0, 1.0], [0.2, 0.3, -0.4], [-1.0, 1.0, 0.0], [2.0, -3.0, 0.9]])
    keys = torch.tensor([[1.0, 0, -1], [0, 0, 0], [1, -1, 1], [-1, 1, 0]])
    got = blend_batch(agent, keys)
    # The docs' example: agent (0.5, -1, 1), forward + up -> (1, -1, -0.25).
    assert torch.allclose(got[0], torch.tensor([1.0, -1.0, -0.25]))
    assert torch.allclose(got[1], agent[1])  # no key: the agent's action
    assert torch.allclose(got[2], torch.tensor([0.25, -0.25, 1.0]))
    assert torch.allclose(got[3], torch.tensor([-0.25, 0.25, 0.9]))  # agent clipped first
    for a, h in zip(agent, keys, strict=True):
        viewer = blend(np.clip(a.numpy(), -1, 1), human_vector(held_keys(h)))
        assert np.array_equal(viewer, blend_batch(a[None], h[None])[0].numpy())


def test_key_names_round_trip_through_the_viewers_key_map():
    for h in ([1, 0, 0], [-1, 1, 0], [0, -1, -1], [1, 1, 1], [0, 0, 0]):
        assert human_vector(held_keys(h)).tolist() == [float(v) for v in h]
    assert sorted(held_keys([1, -1, -1])) == ["forward", "left", "up"]


def test_escape_rule_presses_away_and_sideways_exactly_after_the_delay():
    # The escape rule (off by default). Flying north at 2 m/s, target 30 m north-east, a wall
    # 2 m north: away = south, the target's side = east.
    agent = Constant([0.25, 0.0, 0.0])
    policy = with_simulated_operator(agent, ENV, ESCAPE)
    obs = observation([30.0, 5.0, 0.0], [2.0, 0.0, 0.0], wall_north_m=2.0)
    state = policy.initial_state(1)
    actions = []
    for _ in range(ESCAPE.delay_steps + 3):
        action, state = policy.act(obs, state)
        actions.append(action[0])
    for a in actions[: ESCAPE.delay_steps]:
        assert torch.equal(a, agent.action)  # nothing seen yet: the agent alone
    pressed = actions[ESCAPE.delay_steps]
    # back + right: clip(0.25 - 1.25, 0 + 1.25) = (-1, 1)
    assert torch.allclose(pressed, torch.tensor([-1.0, 1.0, 0.0]))
    assert held_keys(state.operator.keys[0]) == ["back", "right"]
    assert int(state.operator.interventions[0]) == 1
    assert int(state.operator.intervention_steps[0]) == 3


def _brake_run(speeds_north, wall_north_m):
    """Default operator, no noise, agent commanding full speed north; the drone flies north at
    ``speeds_north[t]`` m/s at step t with a wall ``wall_north_m`` ahead. Returns the keys."""
    agent = Constant([1.0, 0.0, 0.0])
    policy = with_simulated_operator(agent, ENV, QUIET)
    state = policy.initial_state(1)
    keys = []
    for speed in speeds_north:
        obs = observation([40.0, 0.0, 0.0], [speed, 0.0, 0.0], wall_north_m=wall_north_m)
        _, state = policy.act(obs, state)
        keys.append(held_keys(state.operator.keys[0]))
    return keys


def test_brake_rule_brakes_for_a_wall_within_the_stopping_distance():
    # 6 m/s toward the wall: stopping distance 36 / (2 x 6.7) + 6 x 1.0 + 1 = 9.69 m.
    d = QUIET.delay_steps
    steady = [6.0] * (d + 3)
    keys = _brake_run(steady, wall_north_m=9.3)
    # Nothing perceived in the first d steps; "not slowing" needs a second perceived step.
    assert keys[: d + 1] == [[]] * (d + 1)
    assert keys[d + 1 :] == [["back"]] * 2  # away from the wall, held
    assert _brake_run(steady, wall_north_m=10.1) == [[]] * (d + 3)  # beyond it: nothing


def test_brake_rule_leaves_a_drone_that_is_already_slowing_alone():
    # The same wall at 9.3 m, but the closing speed falls by 0.2 m/s per step (6 m/s^2).
    d = QUIET.delay_steps
    slowing = [6.0 - 0.2 * t for t in range(d + 3)]
    assert _brake_run(slowing, wall_north_m=9.3) == [[]] * (d + 3)


def test_presses_nothing_when_on_course_in_open_space():
    policy = with_simulated_operator(Constant([0.5, 0.5, 0.0]), ENV, QUIET)
    obs = observation([20.0, 20.0, 5.0], [4.0, 4.0, 0.0])
    state = policy.initial_state(1)
    for _ in range(60):
        action, state = policy.act(obs, state)
        assert torch.equal(action[0], torch.tensor([0.5, 0.5, 0.0]))
    assert int(state.operator.interventions[0]) == 0


def test_turns_toward_the_target_after_the_patience_and_the_delay():
    # Flying south, target north: wrong heading; the operator presses forward only after
    # delay + patience steps.
    policy = with_simulated_operator(Constant([-0.5, 0.0, 0.0]), ENV, QUIET)
    obs = observation([30.0, 0.0, 0.0], [-4.0, 0.0, 0.0])
    state = policy.initial_state(1)
    first = None
    for step in range(40):
        action, state = policy.act(obs, state)
        if first is None and action[0, 0] > 0:
            first = step
    assert first == QUIET.delay_steps + QUIET.bearing_patience - 1
    assert held_keys(state.operator.keys[0]) == ["forward"]


def test_same_seed_same_actions_and_reset_state_works():
    def run(seed: int) -> torch.Tensor:
        config = OperatorConfig(seed=seed, miss_probability=0.3, wrong_probability=0.3)
        policy = with_simulated_operator(Straight(1.0), {}, config)
        gen = torch.Generator().manual_seed(5)
        state = policy.initial_state(8)
        out = []
        for step in range(40):
            obs = observation([3.0, 30.0, 0.0], [6.0, 0.0, 0.0], wall_north_m=3.0).repeat(8, 1)
            obs[:, :3] += 0.1 * torch.rand(8, 3, generator=gen)
            action, state = policy.act(obs, state)
            out.append(action)
            state = reset_state(policy, state, torch.arange(8) == (0 if step == 20 else -1))
        return torch.stack(out)

    assert torch.equal(run(3), run(3))
    assert not torch.equal(run(3), run(4))


def test_rejects_a_task_without_rays():
    with pytest.raises(ValueError, match="sensing=True"):
        with_simulated_operator(Straight(1.0), {"sensing": False}, QUIET)
    with pytest.raises(ValueError, match="delay_steps"):
        OperatorConfig(delay_steps=-1).validate()


def test_operator_rescues_a_poor_agent_at_full_density():
    # A blind straight-line pursuit at half speed crashes into the corridor buildings.
    agent = Straight(0.5)
    config = PursuitEvalConfig(densities=(100,), rounds=2, trials=10)
    (alone,) = evaluate_density_sweep(agent, {}, config, progress=False)
    (helped,) = evaluate_density_sweep_with_operator(agent, {}, config, progress=False)
    # Measured on these evaluation scenes (density 100 seeded by its value): 1/20 alone (95 %
    # collisions), 6/20 with the operator (40 % collisions), which intervened 1.8 times per
    # episode; the gap must stay clear.
    assert sum(alone.successes_per_round) <= 1
    assert sum(helped.successes_per_round) >= max(4, sum(alone.successes_per_round) + 3)
    assert helped.collision_rate < alone.collision_rate
    assert helped.extra["interventions_per_episode"] > 0.5
