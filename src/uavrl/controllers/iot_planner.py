"""The IoT planner: a tour of the devices by a TSP heuristic, flown under the same limits.

It bounds what a learned policy can be expected to collect on ``uavrl/IoTCollection-v0``, and
it acts through the task's own observation and action (a :class:`~uavrl.core.policy.Policy`),
so the same protocol evaluates it.

1. **Visit order.** At the first step of an episode, an open tour from the UAV's position
   through every device to the destination: nearest neighbour, then 2-opt until no exchange of
   two edges shortens it (:func:`plan_tour`, fixed endpoints).
2. **Guidance.** The UAV flies toward the first device of the tour that still has data, at
   the cruise speed (the airframe's minimum-power speed), turning at a rate proportional to
   the heading error. Once that device is in link range it slows to ``loiter_speed`` and
   circles it at ``loiter_radius`` (a Lyapunov vector field: the commanded course is the
   circle's tangent, bent toward it by ``atan(k (r - R) / R)``, Nelson et al. 2007) until its
   data is uploaded, then goes on. Accelerations
   stay within the mission's acceleration limit and speeds within its speed limit, so the
   planner never incurs a cost.
3. **Return.** It heads for the destination for good as soon as the flight time left or the
   energy above the reserve is within a margin of what the direct flight there needs.
4. **Channels.** Every step, greedily by rate: channel 0 takes the available device with the
   highest rate, channel 1 the next, and so on (:func:`greedy_allocation_from_obs`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from uavrl.core.hybrid import HybridSpec, devices_to_allocation
from uavrl.physics.kinematic import level_flight_power, load_kinematic_params, min_power_speed
from uavrl.sensors.radio import greedy_allocation
from uavrl.tasks.iot_collection import IoTCollectionConfig, parse_config, split_observation


# ---------------------------------------------------------------------------- tour
def tour_length(points: np.ndarray, order: list[int]) -> float:
    """Length of the open path ``points[order[0]] -> ... -> points[order[-1]]`` (m)."""
    path = points[order]
    return float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum())


def plan_tour(start: np.ndarray, stops: np.ndarray, end: np.ndarray) -> list[int]:
    """Visit order of ``stops`` on an open path from ``start`` to ``end``.

    Nearest neighbour from ``start``, then 2-opt (reverse any segment whose reversal shortens
    the path) until no reversal helps; the endpoints stay fixed.

    Args:
        start: (2,) m. stops: (S, 2) m. end: (2,) m.

    Returns:
        a permutation of ``range(S)``.
    """
    count = len(stops)
    if count == 0:
        return []
    points = np.concatenate([start[None], stops, end[None]])  # 0 = start, S + 1 = end
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    left = set(range(1, count + 1))
    route = [0]
    while left:
        nearest = min(left, key=lambda j: (dist[route[-1], j], j))
        route.append(nearest)
        left.remove(nearest)
    route.append(count + 1)
    improved = True
    while improved:
        improved = False
        for i in range(1, len(route) - 2):
            for j in range(i + 1, len(route) - 1):
                a, b, c, d = route[i - 1], route[i], route[j], route[j + 1]
                if dist[a, c] + dist[b, d] < dist[a, b] + dist[c, d] - 1e-9:
                    route[i : j + 1] = route[i : j + 1][::-1]
                    improved = True
    return [k - 1 for k in route[1:-1]]


# ---------------------------------------------------------------------------- allocation
def greedy_allocation_from_obs(obs: torch.Tensor, config: IoTCollectionConfig) -> torch.Tensor:
    """Greedy-by-rate allocation from an observation, as action values (``D`` = idle).

    The same choice as :func:`uavrl.sensors.radio.greedy_allocation` on the env's rates
    (the observed rates are the env's divided by one constant, so the order is the same).

    Returns:
        (N, K) int64.
    """
    parts = split_observation(obs, config.num_devices)
    eligible = torch.where(parts.available, 1.0, 0.0)
    devices = greedy_allocation(parts.rate, eligible, config.num_channels)
    spec = HybridSpec(2, config.num_channels, config.num_devices)
    return devices_to_allocation(devices, spec)


class GreedyAllocationPolicy:
    """Any path-only ``Policy`` (Box action of the GREEDY mode) + greedy channel allocation.

    The DDPG + greedy baseline: its actor was trained with ``allocation_mode="greedy"``; this
    makes it act on the hybrid action of the default task with the same allocation.
    """

    def __init__(self, path_policy, config: IoTCollectionConfig) -> None:
        self.path_policy, self.config = path_policy, config

    def initial_state(self, num_envs: int):
        return self.path_policy.initial_state(num_envs)

    def act(self, obs: torch.Tensor, state=None):
        path, state = self.path_policy.act(obs, state)
        return {"path": path, "allocation": greedy_allocation_from_obs(obs, self.config)}, state


COUNT_FIELDS = ("num_devices", "num_channels", "min_devices", "min_channels", "count_features")


def for_counts(
    policy, env_kwargs: Mapping[str, Any], num_devices: int, num_channels: int
) -> tuple[Any, dict[str, Any]]:
    """An any-count policy (``policy.any_counts``: the set encoder) and its env kwargs for
    the task with ``num_devices`` devices and ``num_channels`` channels, every one present
    and usable, in the count layout it reads."""
    kwargs = {k: v for k, v in env_kwargs.items() if k not in COUNT_FIELDS}
    kwargs |= {"num_devices": num_devices, "num_channels": num_channels, "count_features": True}
    return policy.for_counts(num_devices, num_channels), kwargs


def adapt_checkpoint(policy, env_kwargs: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
    """A checkpoint of ``IoTCollection-v0`` as the protocols fly it (the task registry's
    ``adapt_checkpoint``): a path-only policy trained with ``allocation_mode="greedy"`` gets
    the greedy allocation (:class:`GreedyAllocationPolicy`) and flies the default hybrid
    action; an any-count policy (trained over device and channel counts) flies the line's
    task, 10 devices and 3 channels (:func:`for_counts`; ``uavrl eval --grid`` flies it on
    the others); other policies are returned as they are."""
    env_kwargs = dict(env_kwargs)
    if env_kwargs.pop("allocation_mode", "agent") == "greedy":
        policy = GreedyAllocationPolicy(policy, parse_config(env_kwargs))
    if getattr(policy, "any_counts", False):
        line = IoTCollectionConfig()
        policy, env_kwargs = for_counts(policy, env_kwargs, line.num_devices, line.num_channels)
    return policy, env_kwargs


# ---------------------------------------------------------------------------- planner
def _wrap(angle: torch.Tensor) -> torch.Tensor:
    """Angle wrapped to [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the planner (chosen by hand on training seeds)."""

    cruise_speed: float | None = None
    """Speed between devices (m/s); None = the airframe's minimum-power speed."""
    loiter_speed: float = 25.0
    """Speed while circling a device in range (m/s): tighter circles at this speed."""
    loiter_radius: float = 165.0
    """Radius of the circle flown around a device in range (m); needs loiter_speed^2 /
    loiter_radius below the acceleration limit."""
    orbit_gain: float = 2.0
    """k of the vector field: how sharply the course bends toward the circle."""
    slow_turn_angle: float = math.pi / 3.0
    """Heading errors beyond this (rad) are turned at turn_speed, in tighter circles."""
    turn_speed: float = 18.0
    """Speed of those turns (m/s); turn_speed^2 / acceleration_limit must stay below the
    destination radius (83 m < 100 m), so that turning always reaches the destination."""
    heading_gain: float = 0.6
    """Commanded turn rate per radian of bearing error (1/s)."""
    speed_gain: float = 0.5
    """Commanded along-track acceleration per m/s of speed error (1/s)."""
    time_margin: float = 12.0
    """Head home when the flight time left is within this of the direct flight time (s)."""
    energy_margin: float = 1.15
    """Head home when the energy above the reserve is within this factor of the need."""
    energy_allowance: float = 300.0
    """Energy added to the direct flight's need for turns and speed changes (J)."""
    config: IoTCollectionConfig = field(default_factory=IoTCollectionConfig)
    """The task the planner flies (limits, region, aircraft)."""


class IoTPlannerPolicy:
    """``Policy`` for ``IoTCollection-v0`` (AGENT allocation mode); see the module docstring.

    State: ``(order, homing, current, dwell, known)``: ``order`` (N, D) int64 tour (device
    indices, -1 padded), ``homing`` (N,) bool, ``current`` (N,) the device being served,
    ``dwell`` (N,) s spent circling it, ``known`` (N, D) each device's remaining-data fraction
    as last reported over its link (1 until then). A new tour is planned for rows whose
    observation shows a full flight time (the first step of an episode), so any evaluation
    loop works unchanged.
    """

    @classmethod
    def for_task(cls, env_kwargs: Mapping[str, Any] | None = None) -> IoTPlannerPolicy:
        """The planner for the task made with ``env_kwargs`` (the task registry's factory)."""
        return cls(PlannerConfig(config=parse_config(env_kwargs or {})))

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.planner = config or PlannerConfig()
        task = self.planner.config
        self.task = task
        self.aircraft = load_kinematic_params(task.aircraft)
        self.cruise = self.planner.cruise_speed or min_power_speed(self.aircraft)
        self.cruise = min(self.cruise, task.speed_limit)
        self.cruise_power = float(level_flight_power(self.cruise, self.aircraft))
        # circling at loiter_speed on loiter_radius: the load factor adds induced power
        v, r = self.planner.loiter_speed, self.planner.loiter_radius
        load = 1.0 + (v * v / r / self.aircraft.gravity) ** 2
        self.loiter_power = self.aircraft.c1 * v**3 + self.aircraft.c2 * load / v

    def initial_state(self, num_envs: int):
        order = torch.full((num_envs, self.task.num_devices), -1, dtype=torch.long)
        homing = torch.zeros(num_envs, dtype=torch.bool)
        current = torch.full((num_envs,), -1, dtype=torch.long)
        known = torch.ones(num_envs, self.task.num_devices)
        return order, homing, current, torch.zeros(num_envs), known

    def _remaining_tour_time(self, parts, order, pending, size) -> torch.Tensor:
        """Seconds at cruise speed from the UAV through the pending devices of the tour (in
        order) to the destination, (N,)."""
        n = order.shape[0]
        rows = torch.arange(n)
        previous = torch.zeros(n, 2)  # offsets from the UAV, m
        length = torch.zeros(n)
        for j in range(order.shape[1]):
            point = parts.device_offset[rows, order[:, j].clamp_min(0)] * size
            step = (point - previous).norm(dim=-1)
            length = length + torch.where(pending[:, j], step, 0.0)
            previous = torch.where(pending[:, j, None], point, previous)
        length = length + (parts.to_destination * size - previous).norm(dim=-1)
        return length / self.cruise

    def _plan(self, known, parts, rows: torch.Tensor, order: torch.Tensor) -> None:
        size = self.task.region_size
        for row in rows.tolist():
            position = parts.position[row].numpy() * size
            devices = position + parts.device_offset[row].numpy() * size
            destination = position + parts.to_destination[row].numpy() * size
            pending = np.flatnonzero(known[row].numpy() > 0)
            tour = pending[plan_tour(position, devices[pending], destination)]
            order[row] = -1
            order[row, : len(tour)] = torch.as_tensor(tour, dtype=torch.long)

    def _dwell_limit(self, share: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Seconds the UAV may circle device ``target`` (N,) before giving up on it: its share
        of the slack (N,) s. A subclass flying a given schedule replaces this."""
        return share

    def _loiter_shift(self, target: torch.Tensor) -> torch.Tensor | float:
        """Offset of the circle's centre from device ``target`` (N,), (N, 2) m: 0 (the
        planner circles the device itself)."""
        return 0.0

    @torch.no_grad()
    def act(self, obs: torch.Tensor, state=None):
        task, size = self.task, self.task.region_size
        obs = obs.detach().cpu().float()
        n = obs.shape[0]
        state = state if state is not None else self.initial_state(n)
        order, homing, current, dwell, known = (s.clone() for s in state)
        parts = split_observation(obs, task.num_devices)
        fresh = parts.time_left > 1.0 - 1e-6
        # Remember each device's remaining data as last reported over its link (the task may
        # show it only while linked); unknown devices count as full.
        known[fresh] = 1.0
        if parts.present is not None:  # absent device slots (count layout) hold nothing
            known = torch.where(parts.present, known, 0.0)
        known = torch.where(parts.rate > 0, parts.remaining, known)
        if bool(fresh.any()):
            self._plan(known, parts, fresh.nonzero().squeeze(-1), order)
            homing[fresh] = False
            current[fresh] = -1
            dwell[fresh] = 0.0
        rows = torch.arange(n)
        time_left = parts.time_left * task.max_flight_time
        usable = parts.energy * task.initial_energy - task.energy_reserve

        # next device of the tour with data left; give up on it once its share of the slack
        # (the flight time the budget allows beyond the rest of the tour, split evenly over
        # the devices still pending) is spent circling it
        for _ in range(2):  # at most one give-up per step, then the next device is chosen
            valid = order >= 0
            left = known.gather(1, order.clamp_min(0)) > 0
            pending = valid & left
            has_next = pending.any(dim=1)
            first = pending.float().argmax(dim=1)
            target_device = order.gather(1, first[:, None]).squeeze(1).clamp_min(0)
            switched = target_device != current
            dwell = torch.where(switched, 0.0, dwell)
            current = torch.where(has_next, target_device, -1)
            tour_time = self._remaining_tour_time(parts, order, pending, size)
            spare_energy = usable - self.cruise_power * tour_time - self.planner.energy_allowance
            slack = torch.minimum(
                time_left - tour_time - self.planner.time_margin, spare_energy / self.loiter_power
            )
            share = slack.clamp_min(0.0) / pending.sum(dim=1).clamp_min(1)
            give_up = has_next & (dwell > self._dwell_limit(share, target_device))
            if not bool(give_up.any()):
                break
            order[rows[give_up], first[give_up]] = -1
        device_offset = parts.device_offset[rows, target_device] * size
        device_offset = device_offset + self._loiter_shift(target_device)

        # go home when the time or energy left is close to what the direct flight needs
        home_offset = parts.to_destination * size
        velocity = parts.velocity * self.aircraft.max_speed
        speed = velocity.norm(dim=-1).clamp_min(1e-6)
        heading = torch.atan2(velocity[:, 1], velocity[:, 0])
        # direct flight + the turn onto it at the acceleration limit
        turn = _wrap(torch.atan2(home_offset[:, 1], home_offset[:, 0]) - heading).abs()
        home_time = home_offset.norm(dim=-1) / self.cruise + turn * speed / task.acceleration_limit
        # (+ the kinetic energy back to cruise speed: the model charges speed-ups)
        speed_up = 0.5 * self.aircraft.mass * (self.cruise**2 - speed.square()).clamp_min(0.0)
        home_energy = self.cruise_power * home_time + speed_up + self.planner.energy_allowance
        must_go = (time_left <= home_time + self.planner.time_margin) | (
            usable <= self.planner.energy_margin * home_energy
        )
        homing = homing | must_go | ~has_next
        offset = torch.where(homing[:, None], home_offset, device_offset)

        in_range = parts.rate[rows, target_device] > 0
        loiter = ~homing & in_range
        dwell = dwell + torch.where(loiter, task.agent_dt, 0.0)
        speed_target = torch.where(loiter, self.planner.loiter_speed, self.cruise)

        limit = 0.98 * task.acceleration_limit  # a small margin below the mission's limit
        course = torch.atan2(offset[:, 1], offset[:, 0])  # straight at the target
        # orbit: circle the device clockwise if it lies to the right of the velocity
        # (its centre pulled inside the region so that the circle stays in it)
        radius = self.planner.loiter_radius
        position = parts.position * size
        centre = (position + offset).clamp(radius, size - radius) - position
        distance = centre.norm(dim=-1)
        from_centre = torch.atan2(-centre[:, 1], -centre[:, 0])
        clockwise = torch.where(
            velocity[:, 0] * centre[:, 1] - velocity[:, 1] * centre[:, 0] >= 0, 1.0, -1.0
        )
        bend = torch.atan(self.planner.orbit_gain * (distance - radius) / radius)
        orbit_course = from_centre + clockwise * (0.5 * math.pi + bend)
        course = torch.where(loiter, orbit_course, course)
        error = _wrap(course - heading)
        lateral = speed * self.planner.heading_gain * error
        # Inside the mission's acceleration limit: the speed change takes up to 60 % of it
        # first (slowing down is what tightens a turn), the turn the rest.
        # A large heading change is flown slowly, in a tight turn: a point inside the circle
        # of that turn is within its radius of the circle, so with turn_speed^2 /
        # acceleration_limit below the destination radius the turn always reaches it.
        slow = error.abs() > self.planner.slow_turn_angle
        speed_target = torch.where(slow, self.planner.turn_speed, speed_target)
        along = (self.planner.speed_gain * (speed_target - speed)).clamp(-0.6 * limit, 0.6 * limit)
        lateral_max = (limit**2 - along.square()).sqrt()
        lateral = torch.maximum(torch.minimum(lateral, lateral_max), -lateral_max)
        accel = torch.stack([along, lateral], dim=-1)
        path = (accel / self.aircraft.max_acceleration).clamp(-1.0, 1.0)
        allocation = greedy_allocation_from_obs(obs, task)
        return {"path": path, "allocation": allocation}, (order, homing, current, dwell, known)
