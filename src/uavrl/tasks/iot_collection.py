"""``uavrl/IoTCollection-v0``: a fixed-wing UAV collects data from ground IoT devices.

The line: He et al., "Deep Reinforcement Learning Algorithm with Long Short-Term Memory
Network for Optimizing UAV Information Transmission", Mathematics 2025, 13, 46. A fixed-wing
UAV flies at constant altitude over a square region, from a start corner to a destination
corner, and uploads the data of ``D`` ground devices over ``K`` shared radio channels, under
speed, acceleration and energy limits. Its action is hybrid: a continuous path command and a
discrete channel allocation.

Models: vehicle = :mod:`uavrl.physics.kinematic` (point mass at fixed altitude, Zeng-Zhang
propulsion energy, ``data/aircraft/iot_uav.yaml``); channel = :mod:`uavrl.sensors.radio`
(probabilistic LoS air-to-ground link of ``shared/reference/iot_channel.md``). Frames: world
NED, the region is ``[0, L] x [0, L]`` (north, east) m, devices on the ground (z = 0), the UAV
at ``z = -altitude``. Time advances ``agent_dt`` per step.

Device layouts (:class:`Layout`): start at ``(0.05 L, 0.05 L)``, destination at
``(0.95 L, 0.95 L)``, the diagonal between them. Plotted with east to the right and north up
(as :mod:`uavrl.eval.iot_collection` draws them), "left of the diagonal" is the upper-left
triangle (north > east).

====  ===========================================================================
A     evenly along the diagonal, from 0.1 L to 0.9 L
B     an "S" across the diagonal: diagonal point + 0.25 L sin(2 pi t) perpendicular to it
C     concentrated left of the diagonal: a sunflower spiral of radius 0.18 L around
      (north 0.65 L, east 0.25 L)
D     concentrated right of it: the mirror image of C, around (north 0.25 L, east 0.65 L)
====  ===========================================================================

``random`` draws every device uniformly in ``[0.05 L, 0.95 L]^2``; ``mixed`` draws one of A-D
per episode (for training on all four). The procedural families of
:mod:`uavrl.tasks.iot_layouts` (``uniform``, ``clustered``, ``line``, ``s-curve``, ``arc``,
``ring``) draw the shape, extent, position and orientation per episode; ``families`` draws one
of the training families per episode and ``held-out`` one of the two kept for evaluation.
Every layout adds Gaussian jitter of ``layout_jitter`` m per device and episode (clipped to the
region).

Spaces (per sub-env; ``D = num_devices``, ``K = num_channels``)

====================  =====  ======================================================
observation slice     size   meaning (scale)
====================  =====  ======================================================
``[0:2]``             2      UAV position (north, east) / L
``[2:4]``             2      UAV velocity (north, east) / max speed of the airframe
``[4:6]``             2      destination minus UAV position / L
``[6]``               1      remaining energy / initial energy (above 1 after slowing down)
``[7]``               1      flight time left / max_flight_time
``[8:8+2D]``          2D     device minus UAV position / L, device-major (n0, e0, n1, ...)
``[8+2D:8+3D]``       D      remaining data / the device's initial data, in [0, 1]; with
                             ``data_visibility=linked`` (default) only while the device is
                             linked, 0 elsewhere
``[8+3D:8+4D]``       D      current single-channel rate / ``rate_scale`` (0 out of range)
``[8+4D:8+5D]``       D      availability mask: 1 if the device has data left and a link
====================  =====  ======================================================

Count layout (``count_features=True``, or whenever ``min_devices`` or ``min_channels`` is set:
each episode then draws how many of the ``D`` device slots hold a device and how many of the
``K`` channels are usable), ``9 + 6 D`` wide: the table above up to ``[8+4D]``, then
``[8+4D:8+5D]`` present (1 if the slot holds a device this episode), ``[8+5D]`` usable channels
/ K, and ``[9+5D:9+6D]`` the availability mask, still last. Absent slots have no data, no link,
and sit at the start corner; allocations on channels beyond the usable count carry nothing.
This is the observation of policies meant for any device and channel count.

Partial observability (``data_visibility``, default ``linked``): a device reports how much
data it still holds only over its link, so out of link range its remaining data reads 0 (the
UAV knows every device's position from mission planning). What was collected from a device
earlier, and so whether it is worth going back, must be remembered: the reason for the line's
LSTM. ``full`` shows every device's remaining data always (a Markov observation).

The last ``D`` entries are the availability mask of :mod:`uavrl.core.hybrid`: hybrid-action
agents read it to mask their allocation heads.

Action (``allocation_mode=AllocationMode.AGENT``, the default): a ``gymnasium.spaces.Dict``

* ``"path"``: ``Box(-1, 1, (2,))``, the commanded acceleration in the velocity frame:
  ``[0]`` along the velocity (speed up / slow down), ``[1]`` to its right (turn), each times
  the airframe's ``max_acceleration``; the vehicle model scales the vector down to that norm.
* ``"allocation"``: ``MultiDiscrete([D + 1] * K)``: entry ``k`` is the device served on
  channel ``k``; the value ``D`` leaves the channel idle.

The line's constraints (a channel serves at most one device, a device uses at most one channel,
its constraints 15-16) are enforced when a step is applied: if several channels pick one
device, the lowest channel keeps it and the others idle (deterministic; or a ``ValueError``
with ``strict_allocation=True``). A channel given to a device without data or out of range
carries nothing. Values outside ``[0, D]`` are invalid input (``ValueError``).
``allocation_mode=AllocationMode.GREEDY`` makes the action the path Box alone and allocates
greedily by rate (:func:`uavrl.sensors.radio.greedy_allocation` at the rates of the step's
start, among devices with data left and a link): the DDPG + greedy baseline trains on it.

Links: a device can upload while the 3-D distance to the UAV is at most ``max_link_distance``
(design choice: the line's Figure 3 shows the UAV linked only to nearby devices; the paper's
threshold is not legible). During a step a served device uploads
``min(remaining, R dt)`` bits with ``R`` its rate at the midpoint of the step's path.

Reward per step (``d`` = distance UAV-destination, m; ``tau = t / max_flight_time``)::

    r =  collection_weight * (bits collected this step) / (total bits of all devices)
       + distance_weight * w(tau) * (d_prev - d) / L        (dynamic distance term)
       - speed_penalty        if the commanded speed exceeds speed_limit
       - acceleration_penalty if the commanded |acceleration| exceeds acceleration_limit
       - energy_penalty       if the remaining energy is below energy_reserve
       + arrival_reward       and terminate on reaching the destination
       - failure_penalty      and terminate on running out of energy or flight time, or on
                              leaving the region by more than region_margin

with the schedule ``w(tau) = distance_weight_min + (1 - distance_weight_min) tau^2``: early in
the flight the distance term is weak so that collection dominates, and it grows to full
weight as the flight time runs out (the line's dynamic reward against sparse arrival
rewards). The line's parameter ``lambda = 1e-9`` has no stated role; reading it as a reward per
bit would make collection worth about 1 over a whole episode, so the collection term is
normalised by the total data instead (``collection_weight`` for all of it).

``info["cost"]``: the number of violated limits this step (speed, acceleration, energy
reserve), 0-3.

Episode metrics (``info["episode"]``): ``data_collected_bits``, ``data_fraction`` (of the
total), ``energy_used_j``, ``reached_destination``, ``energy_exhausted``, ``time_out``,
``left_region``, ``flight_time_s``, ``speed_violations`` and ``acceleration_violations``
(steps), ``below_reserve`` (1 if the energy ever fell below the reserve), ``devices_done``
(devices fully uploaded).

Reset options: ``{"layout": LAYOUT}`` (any :class:`Layout` value) changes the layout from this
reset on; ``{"scene": IoTScene(positions, data_bits)}`` gives every sub-env its devices and data
volumes explicitly (no jitter), from this reset on, until a ``layout`` option replaces it (the
optimised reference of :mod:`uavrl.controllers.iot_reference` replays evaluation scenes so).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any

import gymnasium as gym
import numpy as np
import torch

from uavrl.core.config import Range, apply_overrides, coerce_enum
from uavrl.core.env import BatchedEnv, StepOutcome
from uavrl.physics.kinematic import KinematicState, kinematic_step, load_kinematic_params
from uavrl.sensors.radio import (
    RadioParams,
    achievable_rate,
    greedy_allocation,
    validate_allocation,
)
from uavrl.tasks.iot_layouts import (
    FAMILIES,
    HELDOUT_FAMILIES,
    TRAINING_FAMILIES,
    Family,
    sample_family,
)
from uavrl.tasks.registry import (
    Baseline,
    Headline,
    ReproduceRecipe,
    TaskOption,
    TaskSpec,
    TrainRecipe,
    register,
)

ENV_ID = "uavrl/IoTCollection-v0"
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


class Layout(enum.StrEnum):
    """Where the devices are (see the module docstring)."""

    A = "A"
    B = "B"
    C = "C"
    D = "D"
    RANDOM = "random"
    MIXED = "mixed"
    UNIFORM = "uniform"
    CLUSTERED = "clustered"
    LINE = "line"
    S_CURVE = "s-curve"
    ARC = "arc"
    RING = "ring"
    FAMILIES = "families"
    """One of the training families (uniform, clustered, line, s-curve) per episode."""
    HELDOUT = "held-out"
    """One of the held-out families (arc, ring) per episode."""


FIXED_LAYOUTS = (Layout.A, Layout.B, Layout.C, Layout.D)
FAMILY_LAYOUTS = tuple(Layout(f.value) for f in FAMILIES)
"""The procedural families of :mod:`uavrl.tasks.iot_layouts`, as layouts."""
FAMILY_MIXES = {
    Layout.FAMILIES: tuple(Layout(f.value) for f in TRAINING_FAMILIES),
    Layout.HELDOUT: tuple(Layout(f.value) for f in HELDOUT_FAMILIES),
}


@dataclass(frozen=True)
class IoTScene:
    """Explicit devices for every sub-env, in place of a drawn layout (reset option
    ``{"scene": IoTScene(...)}``): ``positions`` (num_envs, D, 2) m (north, east) and
    ``data_bits`` (num_envs, D) bits, both used as given (no jitter). Row ``i`` is sub-env
    ``i``'s scene at every reset until another ``scene`` or ``layout`` option replaces it."""

    positions: torch.Tensor
    data_bits: torch.Tensor


class DataVisibility(enum.StrEnum):
    """What the UAV knows of each device's remaining data."""

    LINKED = "linked"
    """Only while the device is linked (it reports its buffer over the link); 0 elsewhere."""
    FULL = "full"
    """Always (an oracle view: the observation is then Markov)."""


class AllocationMode(enum.StrEnum):
    """Who allocates the channels."""

    AGENT = "agent"
    """The action is the Dict of path and allocation."""
    GREEDY = "greedy"
    """The action is the path Box; the env allocates greedily by rate."""


@dataclass(frozen=True)
class IoTCollectionConfig:
    """Everything that defines an IoT data-collection scenario (SI units)."""

    num_devices: Annotated[int, Range(1, 256)] = 10
    """Ground devices D (>= 1)."""
    num_channels: Annotated[int, Range(1, 32)] = 3
    """Radio channels K (>= 1)."""
    min_devices: Annotated[int, Range(0, 256)] = 0
    """0: every episode has num_devices devices. Else each episode draws its device count
    uniformly in [min_devices, num_devices]; the other slots are absent (no data, never
    available, marked in the count features)."""
    min_channels: Annotated[int, Range(0, 32)] = 0
    """0: every episode has num_channels channels. Else each episode draws its usable channel
    count uniformly in [min_channels, num_channels]; allocations on the others carry nothing."""
    count_features: bool = False
    """Observe which device slots are present and how many channels are usable (the count
    layout of the observation, 9 + 6 D wide); on whenever min_devices or min_channels is set."""
    layout: Layout = Layout.MIXED
    """Device layout: A, B, C, D, random, mixed (one of A-D per episode), a procedural family
    (uniform, clustered, line, s-curve, arc, ring; :mod:`uavrl.tasks.iot_layouts`), families
    (one training family per episode) or held-out (arc or ring per episode)."""
    allocation_mode: AllocationMode = AllocationMode.AGENT
    """agent: the action allocates channels; greedy: the env allocates by rate."""
    data_visibility: DataVisibility = DataVisibility.LINKED
    """linked: remaining data observed only while a device is linked; full: always."""
    strict_allocation: bool = False
    """Reject an allocation that gives one device two channels instead of resolving it."""
    region_size: float = 1000.0
    """Side L of the square region (m)."""
    altitude: float = 100.0
    """Flight altitude above the devices (m)."""
    aircraft: str = "iot_uav"
    """Kinematic aircraft file in data/aircraft/ (name) or a path to a YAML file."""
    agent_dt: float = 1.0
    """Duration of one step (s)."""
    max_flight_time: float = 200.0
    """Flight time available (s); running out ends the episode as a failure."""
    initial_energy: float = 18_000.0
    """On-board propulsion energy at the start (J); 180 s at the minimum power of iot_uav."""
    energy_reserve: float = 1_800.0
    """Energy that should stay unused (J); below it costs energy_penalty per step."""
    initial_speed: float = 30.0
    """Speed at the start, heading for the destination (m/s)."""
    speed_limit: float = 40.0
    """Mission speed limit (m/s); faster commands cost speed_penalty (airframe max is higher)."""
    acceleration_limit: float = 4.0
    """Mission acceleration limit (m/s^2); stronger commands cost acceleration_penalty."""
    data_volume_min: float = 80e6
    """Smallest data volume of a device (bits)."""
    data_volume_max: float = 160e6
    """Largest data volume of a device (bits)."""
    max_link_distance: float = 250.0
    """A device can upload only while the UAV is this close (3-D, m)."""
    destination_radius: float = 100.0
    """The destination is reached within this horizontal distance (m): about the turn
    radius of the airframe at 20 m/s and the acceleration limit."""
    region_margin: float = 250.0
    """Leaving the region by more than this ends the episode as a failure (m)."""
    layout_jitter: float = 15.0
    """Standard deviation of the per-episode jitter of every device position (m)."""
    collection_weight: float = 10.0
    """Reward for collecting all data of all devices (spread over the steps it is collected)."""
    distance_weight: float = 2.0
    """Reward per region side of approach to the destination, at full schedule weight."""
    distance_weight_min: float = 0.1
    """Weight of the distance term at take-off, relative to the end of the flight time."""
    arrival_reward: float = 5.0
    """Reward on reaching the destination."""
    failure_penalty: float = 5.0
    """Penalty on running out of energy or time, or on leaving the region."""
    speed_penalty: float = 0.1
    """Penalty of a step whose commanded speed exceeds speed_limit."""
    acceleration_penalty: float = 0.1
    """Penalty of a step whose commanded acceleration exceeds acceleration_limit."""
    energy_penalty: float = 0.1
    """Penalty of a step that ends below the energy reserve."""
    radio: RadioParams = RadioParams()
    """Air-to-ground channel parameters (the line's table)."""

    def validate(self) -> IoTCollectionConfig:
        """Raise ``ValueError`` naming the first invalid field; return self."""
        if not isinstance(self.layout, Layout):
            raise ValueError(
                f"layout must be one of {[m.value for m in Layout]}, got {self.layout!r}"
            )
        if not isinstance(self.data_visibility, DataVisibility):
            raise ValueError(
                f"data_visibility must be one of {[m.value for m in DataVisibility]}, "
                f"got {self.data_visibility!r}"
            )
        if not isinstance(self.allocation_mode, AllocationMode):
            raise ValueError(
                f"allocation_mode must be one of {[m.value for m in AllocationMode]}, "
                f"got {self.allocation_mode!r}"
            )
        positive = (
            "region_size", "altitude", "agent_dt", "max_flight_time", "initial_energy",
            "initial_speed", "speed_limit", "acceleration_limit", "data_volume_min",
            "max_link_distance", "destination_radius",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        non_negative = (
            "energy_reserve", "region_margin", "layout_jitter", "collection_weight",
            "distance_weight", "arrival_reward", "failure_penalty", "speed_penalty",
            "acceleration_penalty", "energy_penalty",
        )  # fmt: skip
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not 0.0 <= self.distance_weight_min <= 1.0:
            raise ValueError(
                f"distance_weight_min must be in [0, 1], got {self.distance_weight_min!r}"
            )
        if self.data_volume_max < self.data_volume_min:
            raise ValueError(
                f"data_volume_max ({self.data_volume_max}) must be >= data_volume_min "
                f"({self.data_volume_min})"
            )
        if self.energy_reserve >= self.initial_energy:
            raise ValueError(
                f"energy_reserve ({self.energy_reserve}) must be below initial_energy "
                f"({self.initial_energy})"
            )
        for name, slots in (("min_devices", "num_devices"), ("min_channels", "num_channels")):
            if getattr(self, name) > getattr(self, slots):
                raise ValueError(
                    f"{name} ({getattr(self, name)}) must be <= {slots} ({getattr(self, slots)})"
                )
        return self

    @property
    def counts_observed(self) -> bool:
        """Whether the observation has the count layout (present devices, usable channels)."""
        return self.count_features or self.min_devices > 0 or self.min_channels > 0

    @property
    def obs_dim(self) -> int:
        if self.counts_observed:
            return 9 + 6 * self.num_devices
        return 8 + 5 * self.num_devices

    @property
    def max_steps(self) -> int:
        """Steps of the longest possible flight."""
        return int(math.ceil(self.max_flight_time / self.agent_dt - 1e-9))

    @property
    def start(self) -> tuple[float, float]:
        return (0.05 * self.region_size, 0.05 * self.region_size)

    @property
    def destination(self) -> tuple[float, float]:
        return (0.95 * self.region_size, 0.95 * self.region_size)


def parse_config(
    kwargs: Mapping[str, Any], base: IoTCollectionConfig | None = None
) -> IoTCollectionConfig:
    """``base`` (default: the default config) with the env kwargs ``kwargs`` applied,
    validated; ``ValueError`` naming an unknown field or a bad value."""
    kwargs = dict(kwargs)
    coerce_enum(kwargs, "layout", Layout)
    coerce_enum(kwargs, "allocation_mode", AllocationMode)
    coerce_enum(kwargs, "data_visibility", DataVisibility)
    return apply_overrides(base or IoTCollectionConfig(), kwargs, "IoTCollection")


def nominal_layout(layout: Layout, num_devices: int, region_size: float) -> np.ndarray:
    """Nominal device positions of a fixed layout, ``(num_devices, 2)`` m (north, east)."""
    if layout not in FIXED_LAYOUTS:
        raise ValueError(f"layout {layout!r} has no nominal positions; use one of A, B, C, D")
    size = region_size
    t = (np.arange(num_devices) + 0.5) / num_devices
    along = (0.1 + 0.8 * t) * size
    if layout is Layout.A:
        return np.stack([along, along], axis=-1)
    if layout is Layout.B:
        offset = 0.25 * size * np.sin(2.0 * np.pi * t)
        perpendicular = np.array([1.0, -1.0]) / math.sqrt(2.0)
        return np.stack([along, along], axis=-1) + offset[:, None] * perpendicular
    radius = 0.18 * size * np.sqrt(t)
    angle = np.arange(num_devices) * GOLDEN_ANGLE
    spiral = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    centre = np.array([0.65, 0.25]) if layout is Layout.C else np.array([0.25, 0.65])
    return centre * size + (spiral if layout is Layout.C else spiral[:, ::-1])


@dataclass(frozen=True)
class IoTObservation:
    """The observation vector split into named parts (see the module docstring's table).

    Attributes (``N`` rows): ``position`` (N, 2) / L; ``velocity`` (N, 2) / airframe max
    speed; ``to_destination`` (N, 2) / L; ``energy`` (N,) fraction of the initial energy;
    ``time_left`` (N,) fraction of max_flight_time; ``device_offset`` (N, D, 2) / L;
    ``remaining`` (N, D) fraction of each device's data; ``rate`` (N, D) / rate_scale;
    ``available`` (N, D) bool.
    """

    position: torch.Tensor
    velocity: torch.Tensor
    to_destination: torch.Tensor
    energy: torch.Tensor
    time_left: torch.Tensor
    device_offset: torch.Tensor
    remaining: torch.Tensor
    rate: torch.Tensor
    available: torch.Tensor
    present: torch.Tensor | None = None
    """(N, D) bool: the device slot holds a device this episode (count layout only)."""
    usable_channels: torch.Tensor | None = None
    """(N,) fraction of the K channels usable this episode (count layout only)."""


def split_observation(obs: torch.Tensor, num_devices: int) -> IoTObservation:
    """Name the parts of a batched observation ``(N, 8 + 5 D)``, or of the count layout
    ``(N, 9 + 6 D)`` (told apart by the width; ``present`` and ``usable_channels`` are then
    filled in)."""
    d = num_devices
    if obs.dim() != 2 or obs.shape[1] not in (8 + 5 * d, 9 + 6 * d):
        raise ValueError(
            f"an IoTCollection observation with {d} devices is (N, {8 + 5 * d}), or (N, "
            f"{9 + 6 * d}) with count features, got {tuple(obs.shape)}"
        )
    counts = obs.shape[1] == 9 + 6 * d
    return IoTObservation(
        position=obs[:, 0:2],
        velocity=obs[:, 2:4],
        to_destination=obs[:, 4:6],
        energy=obs[:, 6],
        time_left=obs[:, 7],
        device_offset=obs[:, 8 : 8 + 2 * d].reshape(-1, d, 2),
        remaining=obs[:, 8 + 2 * d : 8 + 3 * d],
        rate=obs[:, 8 + 3 * d : 8 + 4 * d],
        available=obs[:, obs.shape[1] - d :] > 0.5,
        present=obs[:, 8 + 4 * d : 8 + 5 * d] > 0.5 if counts else None,
        usable_channels=obs[:, 8 + 5 * d] if counts else None,
    )


class IoTCollectionEnv(BatchedEnv):
    """Batched IoT data collection; see the module docstring for spaces, reward and cost.

    Args:
        num_envs: number of sub-envs simulated at once.
        config: scenario; keyword arguments override its fields (``layout="C"``).
        device: torch device of all state.
    """

    reset_option_keys = ("layout", "scene")

    def __init__(
        self,
        num_envs: int = 1,
        config: IoTCollectionConfig | None = None,
        device: str | torch.device | None = "cpu",
        **overrides: Any,
    ) -> None:
        self.config = parse_config(overrides, config)
        cfg = self.config
        n_dev, k = cfg.num_devices, cfg.num_channels
        self.aircraft = load_kinematic_params(cfg.aircraft)
        if not self.aircraft.min_speed <= cfg.initial_speed <= self.aircraft.max_speed:
            raise ValueError(
                f"initial_speed must be within {cfg.aircraft!r}'s speed range "
                f"[{self.aircraft.min_speed:g}, {self.aircraft.max_speed:g}] m/s, "
                f"got {cfg.initial_speed!r}"
            )
        # Bounds the scaled state cannot leave: the UAV stays within region_margin of the
        # region (else the episode ends) and its speed within the airframe's maximum.
        pos_hi = 1.0 + cfg.region_margin / cfg.region_size + 0.1
        obs_low = np.concatenate(
            [
                np.full(2, -pos_hi + 1.0),
                np.full(2, -1.0),
                np.full(2, -pos_hi),
                [-1.0, 0.0],
                np.full(2 * n_dev, -pos_hi),
                np.zeros((4 if cfg.counts_observed else 3) * n_dev + int(cfg.counts_observed)),
            ]
        ).astype(np.float32)
        # Slowing down returns kinetic energy (the Zeng-Zhang model), so the energy can rise
        # above its initial value by up to m v_max^2 / 2.
        energy_hi = 1.0 + 0.5 * self.aircraft.mass * self.aircraft.max_speed**2 / cfg.initial_energy
        obs_high = np.concatenate(
            [
                np.full(2, pos_hi),
                np.full(2, 1.0),
                np.full(2, pos_hi),
                [energy_hi, 1.0],
                np.full(2 * n_dev, pos_hi),
                np.ones(n_dev),
                np.full(n_dev, 2.0),
                np.ones(n_dev + 1 if cfg.counts_observed else 0),  # present, usable channels
                np.ones(n_dev),
            ]
        ).astype(np.float32)
        self.path_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.allocation_space = gym.spaces.MultiDiscrete(np.full(k, n_dev + 1, dtype=np.int64))
        if cfg.allocation_mode is AllocationMode.AGENT:
            action_space: gym.spaces.Space = gym.spaces.Dict(
                {"path": self.path_space, "allocation": self.allocation_space}
            )
        else:
            action_space = self.path_space
        super().__init__(
            num_envs,
            gym.spaces.Box(obs_low, obs_high, dtype=np.float32),
            action_space,
            # The flight-time limit is part of the task (time left is observed), so it ends
            # episodes as terminated; this truncation bound is never reached.
            max_episode_steps=cfg.max_steps + 1,
            device=device,
        )
        dev = self.device
        self.layout = cfg.layout
        self.scene: IoTScene | None = None
        n = num_envs
        self.start_xy = torch.tensor(cfg.start, device=dev)
        self.destination_xy = torch.tensor(cfg.destination, device=dev)
        self.state = KinematicState(
            position=torch.zeros(n, 3, device=dev),
            velocity=torch.zeros(n, 2, device=dev),
            energy=torch.zeros(n, dtype=torch.float64, device=dev),
        )
        self.device_position = torch.zeros(n, n_dev, 3, device=dev)
        self.device_layout = torch.zeros(n, dtype=torch.long, device=dev)
        # Bits are kept in float64: 1e8-bit totals take 1e5-bit steps without rounding.
        self.initial_data = torch.zeros(n, n_dev, dtype=torch.float64, device=dev)
        self.remaining_data = torch.zeros(n, n_dev, dtype=torch.float64, device=dev)
        self.rates = torch.zeros(n, n_dev, device=dev)
        self.collected_step = torch.zeros(n, dtype=torch.float64, device=dev)
        self.flight_time = torch.zeros(n, device=dev)
        self.prev_distance = torch.zeros(n, device=dev)
        self.speed_violations = torch.zeros(n, device=dev)
        self.acceleration_violations = torch.zeros(n, device=dev)
        self.below_reserve = torch.zeros(n, dtype=torch.bool, device=dev)
        self.step_overspeed = torch.zeros(n, dtype=torch.bool, device=dev)
        self.step_overaccel = torch.zeros(n, dtype=torch.bool, device=dev)
        self.allocation = torch.full((n, k), -1, dtype=torch.long, device=dev)
        #: (n, D) bool: the slot holds a device this episode (all True without min_devices).
        self.present = torch.ones(n, n_dev, dtype=torch.bool, device=dev)
        #: (n,) usable channels this episode (num_channels without min_channels).
        self.usable_channels = torch.full((n,), k, dtype=torch.long, device=dev)
        self._nominal = {
            layout: torch.tensor(
                nominal_layout(layout, n_dev, cfg.region_size), dtype=torch.float32, device=dev
            )
            for layout in FIXED_LAYOUTS
        }
        self._nominal_counts: dict[tuple[Layout, int], torch.Tensor] = {}
        #: Rate directly below the UAV: the observation's rate scale (bit/s).
        self.rate_scale = float(
            achievable_rate(
                torch.tensor([[0.0, 0.0, -cfg.altitude]]), torch.zeros(1, 1, 3), cfg.radio
            )[0, 0]
        )

    # ------------------------------------------------------------------ options, validation
    def _apply_options(self, options: dict[str, Any]) -> None:
        if "layout" in options:
            value = options["layout"]
            try:
                self.layout = value if isinstance(value, Layout) else Layout(value)
            except ValueError:
                allowed = [m.value for m in Layout]
                raise ValueError(f"layout must be one of {allowed}, got {value!r}") from None
            self.scene = None
        if "scene" in options:
            self.scene = self._checked_scene(options["scene"])

    def _checked_scene(self, scene: Any) -> IoTScene:
        if not isinstance(scene, IoTScene):
            raise ValueError(f"scene must be an IoTScene, got {type(scene).__name__}")
        n, d, size = self.num_envs, self.config.num_devices, self.config.region_size
        positions = torch.as_tensor(scene.positions, dtype=torch.float32, device=self.device)
        data = torch.as_tensor(scene.data_bits, dtype=torch.float64, device=self.device)
        if tuple(positions.shape) != (n, d, 2):
            raise ValueError(
                f"scene.positions must have shape {(n, d, 2)} (num_envs, num_devices, "
                f"north/east), got {tuple(positions.shape)}"
            )
        if tuple(data.shape) != (n, d):
            raise ValueError(f"scene.data_bits must have shape {(n, d)}, got {tuple(data.shape)}")
        if not bool(((positions >= 0) & (positions <= size)).all()):
            raise ValueError(f"scene.positions must lie in the region [0, {size:g}] m")
        if not bool((torch.isfinite(data) & (data > 0)).all()):
            raise ValueError("scene.data_bits must be finite and > 0")
        return IoTScene(positions, data)

    def validate_action(self, action: Any) -> Any:
        """Check a step's action; return it as tensors on the env's device.

        AGENT mode: a dict with ``"path"`` ``(num_envs, 2)`` real in [-1, 1] and
        ``"allocation"`` ``(num_envs, K)`` integers in ``[0, D]`` (``D`` = idle). Returns
        ``{"path": float32, "allocation": int64 device index or -1}``, the allocation already
        made feasible (or rejected with ``strict_allocation``). GREEDY mode: the path alone.
        """
        if self.config.allocation_mode is AllocationMode.GREEDY:
            return super().validate_action(action)
        if not isinstance(action, dict) or set(action) != {"path", "allocation"}:
            raise ValueError(
                "action must be a dict with keys 'allocation' and 'path', got "
                f"{type(action).__name__}"
                + (f" with keys {sorted(action)}" if isinstance(action, dict) else "")
            )
        path = self._validate_path(action["path"])
        allocation = action["allocation"]
        if isinstance(allocation, np.ndarray):
            if not np.issubdtype(allocation.dtype, np.integer):
                raise ValueError(
                    f"action['allocation'] must have an integer dtype, got {allocation.dtype}"
                )
            allocation = torch.from_numpy(np.ascontiguousarray(allocation))
        if not isinstance(allocation, torch.Tensor):
            raise ValueError(
                "action['allocation'] must be a torch.Tensor or numpy.ndarray, got "
                f"{type(allocation).__name__}"
            )
        if allocation.dtype.is_floating_point or allocation.dtype in (torch.bool, torch.complex64):
            raise ValueError(
                f"action['allocation'] must have an integer dtype, got {allocation.dtype}"
            )
        k, n_dev = self.config.num_channels, self.config.num_devices
        expected = (self.num_envs, k)
        if tuple(allocation.shape) != expected:
            raise ValueError(
                f"action['allocation'] must have shape {expected}, got {tuple(allocation.shape)}"
            )
        allocation = allocation.to(device=self.device, dtype=torch.long)
        if bool(((allocation < 0) | (allocation > n_dev)).any()):
            raise ValueError(
                f"action['allocation'] entries must be in [0, {n_dev}] (device index, "
                f"{n_dev} = idle channel)"
            )
        as_devices = torch.where(allocation == n_dev, -1, allocation)
        resolved = validate_allocation(as_devices, n_dev, strict=self.config.strict_allocation)
        return {"path": path, "allocation": resolved}

    def _validate_path(self, path: Any) -> torch.Tensor:
        if isinstance(path, np.ndarray):
            if not np.issubdtype(path.dtype, np.number):
                raise ValueError(f"action['path'] must be numeric, got dtype {path.dtype}")
            path = torch.from_numpy(np.ascontiguousarray(path))
        if not isinstance(path, torch.Tensor) or path.dtype == torch.bool or path.is_complex():
            raise ValueError("action['path'] must be a real torch.Tensor or numpy.ndarray")
        if tuple(path.shape) != (self.num_envs, 2):
            raise ValueError(
                f"action['path'] must have shape {(self.num_envs, 2)}, got {tuple(path.shape)}"
            )
        path = path.to(device=self.device, dtype=torch.float32)
        if not bool(torch.isfinite(path).all()):
            raise ValueError("action['path'] contains NaN or inf")
        if bool((path.abs() > 1.0 + 1e-6).any()):
            raise ValueError("action['path'] outside [-1, 1]; clip it before stepping")
        return path.clamp(-1.0, 1.0)

    # ------------------------------------------------------------------ reset
    def _reset_envs(self, mask: torch.Tensor, options: dict[str, Any]) -> None:
        cfg, gen, dev = self.config, self.generator, self.device
        rows = mask.nonzero().squeeze(-1)
        m = rows.numel()
        if m == 0:
            return
        n_dev, size = cfg.num_devices, cfg.region_size
        if self.scene is not None:
            self.present[rows] = True
            self.usable_channels[rows] = cfg.num_channels
            self._place_devices(rows, self.scene.positions[rows], -2)
            self.initial_data[rows] = self.scene.data_bits[rows]
            self.remaining_data[rows] = self.scene.data_bits[rows]
            self._reset_flight(rows)
            return
        counts = None
        if cfg.min_devices > 0:
            counts = torch.randint(cfg.min_devices, n_dev + 1, (m,), generator=gen, device=dev)
        if cfg.min_channels > 0:
            channels = torch.randint(
                cfg.min_channels, cfg.num_channels + 1, (m,), generator=gen, device=dev
            )
            self.usable_channels[rows] = channels
        xy, which = self._draw_layouts(m, counts)
        jitter = cfg.layout_jitter * torch.randn(m, n_dev, 2, generator=gen, device=dev)
        volume = cfg.data_volume_min + (cfg.data_volume_max - cfg.data_volume_min) * torch.rand(
            m, n_dev, generator=gen, device=dev, dtype=torch.float64
        )
        if counts is not None:
            present = torch.arange(n_dev, device=dev)[None, :] < counts[:, None]
            self.present[rows] = present
            # absent slots sit at the start corner (never available, no data)
            xy = torch.where(present[..., None], xy, self.start_xy)
            jitter = torch.where(present[..., None], jitter, 0.0)
            volume = torch.where(present, volume, 0.0)
        self._place_devices(rows, (xy + jitter).clamp(0.0, size), which)
        self.initial_data[rows] = volume
        self.remaining_data[rows] = volume
        self._reset_flight(rows)

    def _draw_layouts(
        self, m: int, counts: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Device positions (m, D, 2) m before jitter and the layout index of ``m`` episodes;
        with ``counts`` (m,), episode ``i`` has its first ``counts[i]`` slots laid out (one
        draw per count in the batch, in increasing order: reproducible), so a family's shape
        is spread over the devices that exist; the other slots are left at 0."""
        draw = (
            self._draw_families
            if self.layout in FAMILY_LAYOUTS or self.layout in FAMILY_MIXES
            else self._draw_line_layouts
        )
        n_dev, dev = self.config.num_devices, self.device
        if counts is None:
            return draw(m, n_dev)
        xy = torch.zeros(m, n_dev, 2, device=dev)
        which = torch.zeros(m, dtype=torch.long, device=dev)
        for count in torch.unique(counts).tolist():
            group = (counts == count).nonzero().squeeze(-1)
            drawn, kind = draw(group.numel(), count)
            xy[group, :count] = drawn
            which[group] = kind
        return xy, which

    def _draw_line_layouts(self, m: int, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A-D, random or mixed: positions (m, count, 2) m before jitter and the layout index
        (0-3 = A-D, -1 = random). The random draws keep their order of earlier releases, so
        seeds give the same scenes as before the families existed."""
        cfg, gen, dev = self.config, self.generator, self.device
        if self.layout is Layout.MIXED:
            which = torch.randint(0, len(FIXED_LAYOUTS), (m,), generator=gen, device=dev)
        elif self.layout is Layout.RANDOM:
            which = torch.full((m,), -1, dtype=torch.long, device=dev)
        else:
            which = torch.full((m,), FIXED_LAYOUTS.index(self.layout), device=dev)
        nominal = torch.stack([self._nominal_for(layout, count) for layout in FIXED_LAYOUTS])
        uniform = 0.05 + 0.9 * torch.rand(m, count, 2, generator=gen, device=dev)
        uniform = uniform * cfg.region_size
        xy = torch.where((which >= 0)[:, None, None], nominal[which.clamp_min(0)], uniform)
        return xy, which

    def _nominal_for(self, layout: Layout, count: int) -> torch.Tensor:
        """Nominal positions (count, 2) m of a fixed layout with ``count`` devices."""
        if count == self.config.num_devices:
            return self._nominal[layout]
        key = (layout, count)
        if key not in self._nominal_counts:
            nominal = nominal_layout(layout, count, self.config.region_size)
            self._nominal_counts[key] = torch.tensor(
                nominal, dtype=torch.float32, device=self.device
            )
        return self._nominal_counts[key]

    def _draw_families(self, m: int, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A procedural family, or a mix of them one per episode: positions (m, count, 2) m
        before jitter and the layout index (4 + index in FAMILY_LAYOUTS)."""
        cfg, gen, dev = self.config, self.generator, self.device
        kinds = FAMILY_MIXES.get(self.layout, (self.layout,))
        pick = torch.randint(0, len(kinds), (m,), generator=gen, device=dev)
        xy = torch.zeros(m, count, 2, device=dev)
        for i, kind in enumerate(kinds):
            drawn = sample_family(Family(kind.value), m, count, cfg.region_size, gen, dev)
            xy = torch.where((pick == i)[:, None, None], drawn, xy)
        index = torch.tensor([FAMILY_LAYOUTS.index(k) for k in kinds], device=dev)
        return xy, index[pick] + len(FIXED_LAYOUTS)

    def _place_devices(self, rows: torch.Tensor, xy: torch.Tensor, which) -> None:
        m, n_dev = xy.shape[:2]
        self.device_position[rows] = torch.cat([xy, xy.new_zeros(m, n_dev, 1)], -1)
        self.device_layout[rows] = which

    def _reset_flight(self, rows: torch.Tensor) -> None:
        """The UAV at the start, heading for the destination, with full energy and time."""
        cfg, dev = self.config, self.device
        heading = self.destination_xy - self.start_xy
        heading = heading / heading.norm()
        position = torch.cat([self.start_xy, torch.tensor([-cfg.altitude], device=dev)])
        self.state.position[rows] = position
        self.state.velocity[rows] = cfg.initial_speed * heading
        self.state.energy[rows] = cfg.initial_energy
        self.flight_time[rows] = 0.0
        self.prev_distance[rows] = (self.destination_xy - self.start_xy).norm()
        self.speed_violations[rows] = 0.0
        self.acceleration_violations[rows] = 0.0
        self.below_reserve[rows] = False
        self.allocation[rows] = -1
        self.rates[rows] = self._link_rates(self.state.position[rows], rows)

    def _link_rates(self, uav_position: torch.Tensor, rows: torch.Tensor | slice) -> torch.Tensor:
        """Single-channel rate of every device from ``uav_position`` (m, 0 beyond range)."""
        devices = self.device_position[rows]
        rate = achievable_rate(uav_position, devices, self.config.radio)
        dist = (uav_position[:, None, :] - devices).norm(dim=-1)
        linked = (dist <= self.config.max_link_distance) & self.present[rows]
        return torch.where(linked, rate, torch.zeros_like(rate))

    # ------------------------------------------------------------------ step
    def _advance(self, action: Any) -> None:
        cfg = self.config
        if cfg.allocation_mode is AllocationMode.GREEDY:
            path = action
            # eligible as in the observation's mask: data left and a link now
            linked = torch.where(self.rates > 0, self.remaining_data, 0.0)
            allocation = greedy_allocation(self.rates, linked, cfg.num_channels)
        else:
            path, allocation = action["path"], action["allocation"]
        # Both are feasible already: validate_action resolved the agent's, and the greedy
        # allocation gives each device at most one channel by construction. Channels beyond
        # the episode's usable count carry nothing.
        if cfg.min_channels > 0:
            usable = (
                torch.arange(cfg.num_channels, device=self.device) < self.usable_channels[:, None]
            )
            allocation = torch.where(usable, allocation, -1)
        self.allocation = allocation

        # path command: along / right of the velocity, times the airframe's max acceleration
        velocity = self.state.velocity
        forward = velocity / velocity.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        right = torch.stack([-forward[:, 1], forward[:, 0]], dim=-1)  # NED: east of north
        scale = self.aircraft.max_acceleration
        acceleration = (path[:, :1] * forward + path[:, 1:] * right) * scale
        previous = self.state.position
        self.state, step = kinematic_step(self.state, acceleration, self.aircraft, cfg.agent_dt)
        self.flight_time = self.flight_time + cfg.agent_dt

        # uploads at the rate of the step's midpoint
        midpoint = 0.5 * (previous + self.state.position)
        rate = self._link_rates(midpoint, slice(None))
        devices = torch.arange(cfg.num_devices, device=self.device)
        served = (self.allocation[:, :, None] == devices).any(dim=1)
        capacity = torch.where(served, rate, torch.zeros_like(rate)).double() * cfg.agent_dt
        collected = torch.minimum(capacity, self.remaining_data)
        self.remaining_data = self.remaining_data - collected
        # An upload that leaves less than one bit finishes the device (float rounding).
        self.remaining_data = torch.where(self.remaining_data < 1.0, 0.0, self.remaining_data)
        self.collected_step = collected.sum(dim=-1)

        self.step_overspeed = step.commanded_speed > cfg.speed_limit
        self.step_overaccel = step.commanded_acceleration_norm > cfg.acceleration_limit + 1e-6
        self.speed_violations += self.step_overspeed.float()
        self.acceleration_violations += self.step_overaccel.float()
        self.below_reserve |= self.state.energy < cfg.energy_reserve
        self.rates = self._link_rates(self.state.position, slice(None))

    def _evaluate(self) -> StepOutcome:
        cfg = self.config
        xy = self.state.position[:, :2]
        distance = (self.destination_xy - xy).norm(dim=-1)
        arrived = distance < cfg.destination_radius
        energy_exhausted = (self.state.energy <= 0.0) & ~arrived
        time_out = (self.flight_time >= cfg.max_flight_time - 1e-6) & ~arrived & ~energy_exhausted
        outside = ((xy < -cfg.region_margin) | (xy > cfg.region_size + cfg.region_margin)).any(-1)
        left_region = outside & ~arrived & ~energy_exhausted & ~time_out
        failed = energy_exhausted | time_out | left_region

        total = self.initial_data.sum(dim=-1)
        tau = (self.flight_time / cfg.max_flight_time).clamp(0.0, 1.0)
        schedule = cfg.distance_weight_min + (1.0 - cfg.distance_weight_min) * tau.square()
        low_energy = self.state.energy < cfg.energy_reserve
        reward = (
            cfg.collection_weight * (self.collected_step / total).float()
            + cfg.distance_weight * schedule * (self.prev_distance - distance) / cfg.region_size
            - cfg.speed_penalty * self.step_overspeed.float()
            - cfg.acceleration_penalty * self.step_overaccel.float()
            - cfg.energy_penalty * low_energy.float()
            + cfg.arrival_reward * arrived.float()
            - cfg.failure_penalty * failed.float()
        )
        self.prev_distance = distance
        cost = self.step_overspeed.float() + self.step_overaccel.float() + low_energy.float()
        collected = total - self.remaining_data.sum(dim=-1)
        metrics = {
            "data_collected_bits": collected.float(),
            "data_fraction": (collected / total).float(),
            "energy_used_j": (cfg.initial_energy - self.state.energy).float(),
            "reached_destination": arrived.float(),
            "energy_exhausted": energy_exhausted.float(),
            "time_out": time_out.float(),
            "left_region": left_region.float(),
            "flight_time_s": self.flight_time.clone(),
            "speed_violations": self.speed_violations.clone(),
            "acceleration_violations": self.acceleration_violations.clone(),
            "below_reserve": self.below_reserve.float(),
            "devices_done": ((self.remaining_data <= 0) & self.present).sum(dim=-1).float(),
            "num_devices": self.present.sum(dim=-1).float(),
            "num_channels": self.usable_channels.float(),
        }
        return StepOutcome(reward, arrived | failed, cost, metrics)

    # ------------------------------------------------------------------ observe
    def _observe(self) -> torch.Tensor:
        cfg = self.config
        size = cfg.region_size
        xy = self.state.position[:, :2]
        rel = (self.device_position[..., :2] - xy[:, None, :]) / size
        remaining = (self.remaining_data / self.initial_data.clamp_min(1.0)).float()
        linked = self.rates > 0
        if cfg.data_visibility is DataVisibility.LINKED:
            remaining = torch.where(linked, remaining, 0.0)
        available = linked & (self.remaining_data > 0)
        counts = []
        if cfg.counts_observed:
            counts = [
                self.present.float(),
                (self.usable_channels.float() / cfg.num_channels)[:, None],
            ]
        return torch.cat(
            [
                xy / size,
                self.state.velocity / self.aircraft.max_speed,
                (self.destination_xy - xy) / size,
                (self.state.energy / cfg.initial_energy).float()[:, None],
                (1.0 - self.flight_time / cfg.max_flight_time).clamp_min(0.0)[:, None],
                rel.reshape(self.num_envs, -1),
                remaining,
                self.rates / self.rate_scale,
                *counts,
                available.float(),
            ],
            dim=-1,
        )

    # ------------------------------------------------------------------ per episode
    def episode_layout(self, row: int = 0) -> Layout | None:
        """The device layout of sub-env ``row``'s current episode, drawn at its reset: one of
        :data:`FIXED_LAYOUTS` (``layout="mixed"`` draws one per episode), ``Layout.RANDOM``
        (devices uniform over the region), one of :data:`FAMILY_LAYOUTS` (``families`` and
        ``held-out`` draw one per episode), or None for a given ``scene``; the devices are at
        ``device_position[row]``."""
        index = int(self.device_layout[row])
        if index == -2:
            return None
        if index < 0:
            return Layout.RANDOM
        return (*FIXED_LAYOUTS, *FAMILY_LAYOUTS)[index]


TASK = register(
    TaskSpec(
        name="iot-collection",
        env_id=ENV_ID,
        env_class=IoTCollectionEnv,
        parse_config=parse_config,
        summary="a fixed-wing collects IoT devices' data over K shared radio channels",
        line=4,
        baselines={
            "planner": Baseline(
                "uavrl.controllers.iot_planner:IoTPlannerPolicy.for_task",
                "planner (TSP + greedy)",
                aliases=("baseline",),
            )
        },
        recipes={
            "lstm-hppo": TrainRecipe("hppo", "lstm", {"allocation_mode": "agent"}),
            "mlp-hppo": TrainRecipe("hppo", "mlp", {"allocation_mode": "agent"}),
            "ddpg-greedy": TrainRecipe("ddpg", None, {"allocation_mode": "greedy"}),
            # one policy for any layout, device count (5-20) and channel count (1-5)
            "iot-set": TrainRecipe(
                "hppo",
                "set",
                {
                    "allocation_mode": "agent",
                    "layout": "families",
                    "num_devices": 20,
                    "num_channels": 5,
                    "min_devices": 5,
                    "min_channels": 1,
                    "energy_penalty": 0.5,
                },  # fmt: skip
            ),
        },
        options=(
            TaskOption(
                "--layout",
                "layout",
                "device layout: A|B|C|D|random|mixed (mixed: A-D at random)",
                {"train": "mixed", "play": None, "record": None},
            ),
            TaskOption("--num-devices", "num_devices", "devices N", {"train": 10}, type=int),
            TaskOption("--num-channels", "num_channels", "channels K", {"train": 3}, type=int),
        ),
        play_policy="planner",
        evaluation="uavrl.eval.iot_collection:PROTOCOL",
        viewer="uavrl.viewer.tasks:IoTCollectionTask",
        protocol_kwargs=("layout",),
        adapt_checkpoint="uavrl.controllers.iot_planner:adapt_checkpoint",
        reproduce=ReproduceRecipe(
            recipe="lstm-hppo",
            shipped="lstm-hppo",
            num_envs=64,
            steps=5_000_000,
            env_kwargs={"energy_penalty": 0.5},
            command="uavrl train iot-collection --algo lstm-hppo --num-envs 64 --steps 4000000 "
            "--seed 1, then resumed to 5000000 with --env-set energy_penalty=0.5",
            headline=tuple(
                Headline(
                    f"layouts/{layout}/data_fraction",
                    f"data collected % layout {layout}",
                    scale=100.0,
                    current=current,
                )
                for layout, current in zip("ABCD", (97.2, 94.0, 95.2, 94.5), strict=True)
            )
            + (
                Headline(
                    "layouts/A/reached_destination", "destination reached % (A)", 100.0, 100.0
                ),
            ),
            note="The shipped policy was trained 4M steps and fine-tuned to 5M with "
            "energy_penalty 0.5; a reproduce trial trains one 5M-step run with energy_penalty "
            "0.5 throughout.",
        ),
    )
)
