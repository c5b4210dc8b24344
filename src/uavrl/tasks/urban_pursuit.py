"""``uavrl/UrbanPursuit-v0``: a quadrotor chases a moving ground target through a city.

The line: Sensing-Aware DRL With HCI-Based Human-in-the-Loop Feedback for Autonomous Nonlinear
Drone Mobility Control (IEEE Access 2024). A drone must reach a ground vehicle that drives
forward at constant speed; buildings stand between them (obstacle density d % places
round(d / 10) buildings at random between the drone and the target, 10 at 100 %) inside a
background city. "Sensing-aware" control observes raycast distances to the nearest obstacles;
the "linear" ablation (``sensing=False``) flies without them.

Vehicle: the 3DR Iris quadrotor (``data/vehicles/iris.yaml``) at 240 Hz with its onboard
cascaded controller; the agent commands a 3-axis NED velocity (the line's "moving
directions") at 30 Hz (``ControlMode.VELOCITY``) or, in ``ControlMode.RAW``, collective thrust
and body rates.

Spaces (per sub-env; ``R = num_horizontal_rays + up + down``, 18 by default)

=================  =====  ==========================================================
observation slice  size   meaning (frame, scale)
=================  =====  ==========================================================
``[0:3]``          3      target position minus drone position, NED, / ``obs_distance_scale`` m
``[3:6]``          3      drone velocity, NED, / ``max_horizontal_speed`` m/s
``[6:9]``          3      drone body rates, FRD, / ``obs_rate_scale`` rad/s
``[9:9+R]``        R      ray distances / ``ray_max_range`` in [0, 1] (only if ``sensing``)
=================  =====  ==========================================================

Action, VELOCITY mode: ``(3,)`` in [-1, 1]: north and east velocity x ``max_horizontal_speed``,
down velocity x ``max_vertical_speed`` (m/s, NED); yaw is held north. RAW mode: ``(4,)`` in
[-1, 1]: collective thrust mapped to [0, max thrust], then roll, pitch and yaw rate
x ``max_body_rate`` (rad/s, FRD).

Reward per agent step (``d`` = drone-target distance, m)::

    r = -0.01                                   (time penalty: do not hover)
        + shaping_per_metre * (d_prev - d)       (approach the target)
        - ray_penalty * sum_rays [building hit at h < ray_penalty_range] / max(h, 0.25)
                                                (ground hits too if ray_penalty_ground)
        + 1   and terminate on reaching the target (d < reach_radius)
        - 1   and terminate on collision (building or ground) or on getting too far
              (d > max_distance, or leaving the arena or flying above its ceiling)

Both variants get the same reward: only the observation differs, so the ablation isolates
what the rays add to the policy.

``info["cost"]``: 1 on collision or when the nearest building ray is shorter than
``safety_distance``, else 0.

Episode metrics (``info["episode"]``, where ``info["_episode"]``): ``success``, ``collision``,
``too_far``, ``time_to_target`` (s; NaN if not reached), ``path_length`` (m),
``buildings`` (obstacles placed in the corridor).

Reset options: ``{"density": percent}`` changes the obstacle density from this reset on
(an error when the env draws densities itself, ``randomize_density=True``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Any

import gymnasium as gym
import numpy as np
import torch

from uavrl.core.config import Range, apply_overrides, check_substeps, coerce_enum
from uavrl.core.env import BatchedEnv, StepOutcome
from uavrl.core.fastpath import Compile, resolve_compiled
from uavrl.physics.quadrotor import (
    ControllerGains,
    ControllerState,
    ControlMode,
    compiled_simulate,
    hover_state,
    load_quadrotor_params,
    simulate,
)
from uavrl.sensors.raycast import (
    HitKind,
    compiled_raycast_hv,
    point_box_distance,
    ray_directions,
    raycast_hv,
)
from uavrl.tasks.city import CityLayout, place_buildings
from uavrl.tasks.registry import (
    Baseline,
    Headline,
    ReproduceRecipe,
    TaskOption,
    TaskSpec,
    TrainRecipe,
    register,
)

ENV_ID = "uavrl/UrbanPursuit-v0"
COMPILE_KERNELS = {"compile_physics": "quadrotor_physics", "compile_sensors": "raycast"}
"""Each ``compile_*`` config field -> the kernel it compiles (see ``uavrl.core.fastpath``)."""
MAX_CORRIDOR_BUILDINGS = 10


@dataclass(frozen=True)
class UrbanPursuitConfig:
    """Everything that defines an urban-pursuit scenario (SI units)."""

    density: float = 40.0
    """Obstacle density in percent, 0-100: round(density / 10) buildings between drone, target."""
    randomize_density: bool = False
    """Draw each episode's density uniformly from 0, 10, ..., 100 % (training across densities)."""
    sensing: bool = True
    """Observe raycast distances (sensing-aware); False is the line's "linear" ablation."""
    control_mode: ControlMode = ControlMode.VELOCITY
    """What the agent commands: NED velocity (velocity) or thrust + body rates (raw)."""
    vehicle: str = "iris"
    """Quadrotor parameter file in data/vehicles/ (name) or a path to a YAML file."""
    agent_hz: float = 30.0
    """Agent decision rate (Hz)."""
    physics_hz: float = 240.0
    """Physics and onboard-controller rate (Hz); a multiple of agent_hz."""
    max_episode_steps: int = 600
    """Agent steps before truncation (20 s at 30 Hz)."""
    arena_half_size: float = 80.0
    """The arena is [-a, a] x [-a, a] m horizontally."""
    ceiling: float = 30.0
    """Highest allowed altitude (m); buildings are taller."""
    start_distance_min: float = 40.0
    """Smallest horizontal drone-target distance at reset (m)."""
    start_distance_max: float = 60.0
    """Largest horizontal drone-target distance at reset (m)."""
    start_altitude_min: float = 5.0
    """Lowest drone start altitude (m)."""
    start_altitude_max: float = 15.0
    """Highest drone start altitude (m)."""
    target_speed: float = 1.5
    """Ground speed of the target (m/s); its heading is uniform at random."""
    target_height: float = 2.0
    """Height of the target vehicle (m); its reference point is at half height."""
    reach_radius: float = 2.5
    """Success when the drone is this close to the target's reference point (m)."""
    max_distance: float = 90.0
    """Episode fails when the drone is farther than this from the target (m)."""
    drone_radius: float = 0.4
    """Collision radius of the drone (m)."""
    max_horizontal_speed: Annotated[float, Range(0.1, 100.0)] = 8.0
    """Velocity mode: action 1 commands this horizontal speed per axis (m/s)."""
    max_vertical_speed: Annotated[float, Range(0.1, 50.0)] = 3.0
    """Velocity mode: action 1 commands this climb/descent speed (m/s)."""
    max_body_rate: float = 3.0
    """Raw mode: action 1 commands this body rate (rad/s)."""
    num_horizontal_rays: Annotated[int, Range(1, 720)] = 16
    """Horizontal rays, evenly spaced from north clockwise."""
    ray_up: bool = True
    """Add a ray straight up."""
    ray_down: bool = True
    """Add a ray straight down."""
    ray_max_range: float = 20.0
    """Rays are clipped at this range (m)."""
    num_background_buildings: Annotated[int, Range(0, 256)] = 12
    """Background city blocks kept away from the drone-target corridor."""
    shaping_per_metre: float = 0.1
    """Reward per metre of decrease in drone-target distance."""
    ray_penalty: float = 0.01
    """Weight of the inverse-distance penalty of rays hitting buildings."""
    ray_penalty_range: float = 5.0
    """Only building hits closer than this are penalised (m)."""
    ray_penalty_ground: bool = False
    """Penalise ground hits (the down ray) like building hits: discourages skimming the
    ground at speed, the main cause of crashes of policies trained without it."""
    safety_distance: float = 2.0
    """Cost is 1 when the nearest building ray is shorter than this (m)."""
    obs_distance_scale: float = 50.0
    """Relative position is divided by this in the observation (m)."""
    obs_rate_scale: float = 2.0
    """Body rates are divided by this in the observation (rad/s)."""
    layout: CityLayout = field(default_factory=CityLayout)
    """Building geometry and placement."""
    compile_physics: bool | Compile = "auto"
    """Run the quadrotor and its controller with torch.compile: ``"auto"`` (compiled from
    :data:`~uavrl.core.fastpath.KERNELS`' batch size on a CPU with a C++ compiler, where the
    compile pays back; eager below it), ``"on"``, ``"off"`` (true/false: on/off). Compiled is
    about 8x the physics at one env and at 4096; the first step, and the first after a change
    of batch size, compiles (about 40 s on a cold inductor cache). Results equal eager's to
    float rounding."""
    compile_sensors: bool | Compile = "auto"
    """Cast the rays of full-batch steps with torch.compile (``"auto"``/``"on"``/``"off"`` as
    ``compile_physics``; faster at thousands of envs; the first step compiles for 5-20 s).
    Results are bit-identical."""

    def validate(self) -> UrbanPursuitConfig:
        """Raise ``ValueError`` naming the first invalid field; return self."""
        if not (0.0 <= float(self.density) <= 100.0) or math.isnan(float(self.density)):
            raise ValueError(f"density must be in [0, 100] percent, got {self.density!r}")
        if not isinstance(self.control_mode, ControlMode):
            raise ValueError(
                f"control_mode must be one of {[m.value for m in ControlMode]}, "
                f"got {self.control_mode!r}"
            )
        positive = (
            "agent_hz", "physics_hz", "arena_half_size", "ceiling", "reach_radius",
            "max_distance", "drone_radius", "max_horizontal_speed", "max_vertical_speed",
            "max_body_rate", "ray_max_range", "target_height", "obs_distance_scale",
            "obs_rate_scale", "start_distance_min",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        check_substeps(self)
        if self.start_distance_max < self.start_distance_min:
            raise ValueError("start_distance_max must be >= start_distance_min")
        if self.max_distance <= self.start_distance_max:
            raise ValueError(
                f"max_distance ({self.max_distance}) must exceed start_distance_max "
                f"({self.start_distance_max}): every episode would fail at its first step"
            )
        if not 0 < self.start_altitude_min <= self.start_altitude_max < self.ceiling:
            raise ValueError(
                "start altitudes must satisfy 0 < start_altitude_min <= start_altitude_max "
                f"< ceiling, got {self.start_altitude_min}, {self.start_altitude_max}, "
                f"{self.ceiling}"
            )
        if self.target_speed < 0:
            raise ValueError(f"target_speed must be >= 0, got {self.target_speed}")
        if not isinstance(self.max_episode_steps, int) or self.max_episode_steps < 1:
            raise ValueError(
                f"max_episode_steps must be an integer >= 1, got {self.max_episode_steps!r}"
            )
        return self

    @property
    def num_rays(self) -> int:
        return self.num_horizontal_rays + int(self.ray_up) + int(self.ray_down)

    @property
    def obs_dim(self) -> int:
        return 9 + (self.num_rays if self.sensing else 0)


def parse_config(
    kwargs: Mapping[str, Any], base: UrbanPursuitConfig | None = None
) -> UrbanPursuitConfig:
    """``base`` (default: the default config) with the env kwargs ``kwargs`` applied,
    validated; ``ValueError`` naming an unknown field or a bad value."""
    kwargs = dict(kwargs)
    coerce_enum(kwargs, "control_mode", ControlMode)
    return apply_overrides(base or UrbanPursuitConfig(), kwargs, "UrbanPursuit")


class UrbanPursuitEnv(BatchedEnv):
    """Batched urban pursuit; see the module docstring for spaces, reward and cost.

    Args:
        num_envs: number of sub-envs simulated at once.
        config: scenario; keyword arguments override its fields (``density=80``).
        device: torch device of all state.
    """

    reset_option_keys = ("density",)

    def __init__(
        self,
        num_envs: int = 1,
        config: UrbanPursuitConfig | None = None,
        device: str | torch.device | None = "cpu",
        **overrides: Any,
    ) -> None:
        self.config = parse_config(overrides, config)
        cfg = self.config
        # Bounds the scaled state cannot leave: an episode ends beyond max_distance from the
        # target, drag caps the speed far below 10 max_horizontal_speed, and body rates stay
        # well within 50 obs_rate_scale while the controller is in the loop.
        rel_bound = (cfg.max_distance + 10.0) / cfg.obs_distance_scale
        # 80 m/s at the least: in raw mode the speed does not follow max_horizontal_speed
        vel_bound = max(10.0, 80.0 / cfg.max_horizontal_speed)
        obs_high = np.concatenate(
            [
                np.full(3, rel_bound),
                np.full(3, vel_bound),
                np.full(3, 50.0),
                np.ones(cfg.obs_dim - 9),
            ]
        ).astype(np.float32)
        obs_low = -obs_high
        if cfg.sensing:
            obs_low[9:] = 0.0
        act_dim = 3 if cfg.control_mode is ControlMode.VELOCITY else 4
        super().__init__(
            num_envs,
            gym.spaces.Box(obs_low, obs_high, dtype=np.float32),
            gym.spaces.Box(-1.0, 1.0, (act_dim,), dtype=np.float32),
            max_episode_steps=cfg.max_episode_steps,
            device=device,
        )
        dev = self.device
        self.compiled = resolve_compiled(cfg, COMPILE_KERNELS, num_envs, dev)
        """``{compile_* field: compiled?}``: what ``"auto"`` chose for this batch (or as set)."""
        self.params = load_quadrotor_params(cfg.vehicle).to(dev)
        self.gains = ControllerGains().to(dev)
        self.substeps = round(cfg.physics_hz / cfg.agent_hz)
        self.agent_dt = 1.0 / cfg.agent_hz
        self.rays = ray_directions(cfg.num_horizontal_rays, cfg.ray_up, cfg.ray_down, device=dev)
        self.arena_min = torch.tensor(
            [-cfg.arena_half_size, -cfg.arena_half_size, -cfg.ceiling], device=dev
        )
        self.arena_max = torch.tensor([cfg.arena_half_size, cfg.arena_half_size, 0.0], device=dev)
        self.density = float(cfg.density)
        n, b = num_envs, MAX_CORRIDOR_BUILDINGS + cfg.num_background_buildings
        self.quad = hover_state(n, self.params, device=dev)
        self.ctrl = ControllerState.zeros(n, device=dev)
        self.target_position = torch.zeros(n, 3, device=dev)
        self.target_velocity = torch.zeros(n, 3, device=dev)
        self.box_min = torch.zeros(n, b, 3, device=dev)
        self.box_max = torch.zeros(n, b, 3, device=dev)
        self.box_active = torch.zeros(n, b, dtype=torch.bool, device=dev)
        self.prev_distance = torch.zeros(n, device=dev)
        self.path_length = torch.zeros(n, device=dev)
        self.ray_distance = torch.full((n, self.rays.shape[0]), cfg.ray_max_range, device=dev)
        self.ray_kind = torch.zeros(n, self.rays.shape[0], dtype=torch.long, device=dev)
        self._action_scale = torch.tensor(
            [cfg.max_horizontal_speed, cfg.max_horizontal_speed, cfg.max_vertical_speed],
            device=dev,
        )
        self._max_thrust = float(self.params.max_total_thrust)
        self._yaw_north = torch.zeros(n, 1, device=dev)

    # ------------------------------------------------------------------ reset
    def _apply_options(self, options: dict[str, Any]) -> None:
        if "density" in options:
            density = options["density"]
            if not isinstance(density, int | float) or not 0.0 <= float(density) <= 100.0:
                raise ValueError(f"density must be in [0, 100] percent, got {density!r}")
            if self.config.randomize_density:
                raise ValueError(
                    "the density option conflicts with randomize_density=True; "
                    "make the env with randomize_density=False to set a density"
                )
            self.density = float(density)

    @property
    def num_corridor_buildings(self) -> int:
        """Corridor buildings at the current density (round half up: 25 % -> 3)."""
        return int(math.floor(self.density / 10.0 + 0.5))

    def _reset_envs(self, mask: torch.Tensor, options: dict[str, Any]) -> None:
        cfg, gen, dev = self.config, self.generator, self.device
        rows = mask.nonzero().squeeze(-1)
        m = rows.numel()
        if m == 0:
            return

        def uniform(shape: tuple[int, ...], low: float, high: float) -> torch.Tensor:
            return low + (high - low) * torch.rand(shape, generator=gen, device=dev)

        midpoint = uniform((m, 2), -20.0, 20.0)
        bearing = uniform((m,), -math.pi, math.pi)
        separation = uniform((m,), cfg.start_distance_min, cfg.start_distance_max)
        unit = torch.stack([torch.cos(bearing), torch.sin(bearing)], dim=-1)
        drone_xy = midpoint - 0.5 * separation[:, None] * unit
        target_xy = midpoint + 0.5 * separation[:, None] * unit
        altitude = uniform((m,), cfg.start_altitude_min, cfg.start_altitude_max)
        heading = uniform((m,), -math.pi, math.pi)
        target_vel_xy = cfg.target_speed * torch.stack([torch.cos(heading), torch.sin(heading)], -1)
        episode_time = cfg.max_episode_steps * self.agent_dt
        target_end_xy = target_xy + target_vel_xy * episode_time

        box_min, box_max, placed = place_buildings(
            drone_xy, target_xy, target_end_xy,
            num_corridor=MAX_CORRIDOR_BUILDINGS,
            num_background=cfg.num_background_buildings,
            arena_half_size=cfg.arena_half_size,
            layout=cfg.layout,
            generator=gen,
        )  # fmt: skip
        if cfg.randomize_density:
            count = torch.randint(0, MAX_CORRIDOR_BUILDINGS + 1, (m, 1), generator=gen, device=dev)
        else:
            count = torch.full((m, 1), self.num_corridor_buildings, device=dev)
        slot = torch.arange(placed.shape[1], device=dev)
        in_use = (slot < count) | (slot >= MAX_CORRIDOR_BUILDINGS)
        self.box_min[rows] = box_min
        self.box_max[rows] = box_max
        self.box_active[rows] = placed & in_use

        drone_position = torch.cat([drone_xy, -altitude[:, None]], dim=-1)
        fresh = hover_state(m, self.params, position=drone_position, device=dev)
        self.quad.assign(rows, fresh)
        self.ctrl.assign(rows, ControllerState.zeros(m, device=dev))
        self.target_position[rows] = torch.cat(
            [target_xy, torch.full((m, 1), -0.5 * cfg.target_height, device=dev)], dim=-1
        )
        self.target_velocity[rows] = torch.cat([target_vel_xy, torch.zeros(m, 1, device=dev)], -1)
        self.prev_distance[rows] = (self.target_position[rows] - drone_position).norm(dim=-1)
        self.path_length[rows] = 0.0
        self._sense(rows)

    # ------------------------------------------------------------------ step
    def _command(self, action: torch.Tensor) -> torch.Tensor:
        if self.config.control_mode is ControlMode.VELOCITY:
            # Yaw is held north so that the world-fixed rays match the body's horizon.
            return torch.cat([action * self._action_scale, self._yaw_north], dim=-1)
        thrust = (action[:, :1] + 1.0) * 0.5 * self._max_thrust
        rates = action[:, 1:] * self.config.max_body_rate
        return torch.cat([thrust, rates], dim=-1)

    def _advance(self, action: torch.Tensor) -> None:
        previous = self.quad.position
        step = compiled_simulate() if self.compiled["compile_physics"] else simulate
        self.quad, self.ctrl = step(
            self.quad,
            self.ctrl,
            self._command(action),
            self.config.control_mode,
            self.params,
            self.gains,
            physics_dt=1.0 / self.config.physics_hz,
            substeps=self.substeps,
        )
        self.path_length += (self.quad.position - previous).norm(dim=-1)
        self.target_position = self.target_position + self.target_velocity * self.agent_dt
        self._sense()

    def _sense(self, rows: torch.Tensor | None = None) -> None:
        """Cast the rays of every row, or only of ``rows`` (integer indices) after a reset."""
        idx = slice(None) if rows is None else rows
        # The compiled cast serves only the full batch: its shape never changes (a subset of
        # rows after a reset would compile again for every new size).
        compiled = rows is None and self.compiled["compile_sensors"]
        cast = compiled_raycast_hv() if compiled else raycast_hv
        result = cast(
            self.quad.position[idx],
            self.rays,
            self.box_min[idx],
            self.box_max[idx],
            self.box_active[idx],
            max_range=self.config.ray_max_range,
            arena_min=self.arena_min,
            arena_max=self.arena_max,
            ground=True,
        )
        self.ray_distance[idx] = result.distance
        self.ray_kind[idx] = result.kind

    def _evaluate(self) -> StepOutcome:
        cfg = self.config
        distance, reached, collision, too_far, reward, cost = _step_terms(
            self.quad.position,
            self.target_position,
            _building_contact(
                self.quad.position, self.box_min, self.box_max, self.box_active, cfg.drone_radius
            ),
            self.ray_kind,
            self.ray_distance,
            self.prev_distance,
            cfg,
        )
        self.prev_distance = distance
        elapsed = (self.episode_length + 1).float() * self.agent_dt
        metrics = {
            "success": reached.float(),
            "collision": collision.float(),
            "too_far": too_far.float(),
            "time_to_target": torch.where(reached, elapsed, math.nan),
            "path_length": self.path_length.clone(),
            "buildings": self.box_active[:, :MAX_CORRIDOR_BUILDINGS].sum(dim=-1).float(),
        }
        return StepOutcome(reward, reached | collision | too_far, cost, metrics)

    # ------------------------------------------------------------------ observe
    def _observe(self) -> torch.Tensor:
        cfg = self.config
        parts = [
            (self.target_position - self.quad.position) / cfg.obs_distance_scale,
            self.quad.velocity / cfg.max_horizontal_speed,
            self.quad.angular_velocity / cfg.obs_rate_scale,
        ]
        if cfg.sensing:
            parts.append(self.ray_distance / cfg.ray_max_range)
        return torch.cat(parts, dim=-1)


def _building_contact(
    position: torch.Tensor,
    box_min: torch.Tensor,
    box_max: torch.Tensor,
    box_active: torch.Tensor,
    radius: float,
) -> torch.Tensor:
    """``(N,)`` bool: the sphere of ``radius`` m at ``position (N, 3)`` touches an active box
    (``box_min``, ``box_max`` ``(N, B, 3)``, ``box_active (N, B)``), NED metres."""
    return (point_box_distance(position, box_min, box_max, box_active) < radius).any(dim=-1)


def _step_terms(
    position: torch.Tensor,
    target_position: torch.Tensor,
    hit_building: torch.Tensor,
    ray_kind: torch.Tensor,
    ray_distance: torch.Tensor,
    prev_distance: torch.Tensor,
    cfg: UrbanPursuitConfig,
) -> tuple[torch.Tensor, ...]:
    """Per-row outcome of a step (reward and termination as in the module docstring).

    Shapes: ``position``, ``target_position`` ``(N, 3)`` m NED; ``hit_building (N,)`` bool;
    rays ``(N, R)``; ``prev_distance (N,)`` m. Returns ``(distance m, reached, collision,
    too_far, reward, cost)``, each ``(N,)``.
    """
    distance = (target_position - position).norm(dim=-1)
    reached = distance < cfg.reach_radius
    altitude = -position[:, 2]
    hit_ground = altitude < cfg.drone_radius
    collision = (hit_building | hit_ground) & ~reached
    outside = (position[:, :2].abs() > cfg.arena_half_size).any(dim=-1) | (altitude > cfg.ceiling)
    too_far = ((distance > cfg.max_distance) | outside) & ~reached & ~collision

    building_ray = ray_kind == HitKind.BUILDING
    penalised = (
        building_ray | (ray_kind == HitKind.GROUND) if cfg.ray_penalty_ground else building_ray
    )
    near = penalised & (ray_distance < cfg.ray_penalty_range)
    proximity = (near / ray_distance.clamp_min(0.25)).sum(dim=-1)
    reward = (
        -0.01
        + cfg.shaping_per_metre * (prev_distance - distance)
        - cfg.ray_penalty * proximity
        + reached.float()
        - (collision | too_far).float()
    )
    nearest_building = torch.where(building_ray, ray_distance, math.inf).amin(dim=-1)
    cost = (collision | (nearest_building < cfg.safety_distance)).float()
    return distance, reached, collision, too_far, reward, cost


TASK = register(
    TaskSpec(
        name="urban-pursuit",
        env_id=ENV_ID,
        env_class=UrbanPursuitEnv,
        compile_kernels=COMPILE_KERNELS,
        parse_config=parse_config,
        summary="a quadrotor chases a ground vehicle through a city, sensing buildings by rays",
        line=1,
        baselines={
            "baseline": Baseline(
                "uavrl.controllers.potential_field:PotentialFieldPolicy.for_task",
                "potential field",
                aliases=("potential-field",),
            )
        },
        recipes={name: TrainRecipe(name) for name in ("ddpg", "td3", "sac", "ppo")},
        options=(
            TaskOption(
                "--density",
                "density",
                "obstacle density, percent (0-100)",
                {"train": 40.0, "play": 80.0, "record": 80.0},
                type=float,
            ),
            TaskOption(
                "--no-sensing",
                "sensing",
                'the line\'s "linear" ablation: no ray observations',
                {"train": True},
                action="store_false",
            ),
            TaskOption(
                "--randomize-density",
                "randomize_density",
                "draw each episode's density from 0, 10, ..., 100 %% (ignores --density)",
                {"train": False},
                action="store_true",
            ),
        ),
        play_policy="shipped:ddpg-sensing",
        evaluation="uavrl.eval.urban_pursuit:PROTOCOL",
        viewer="uavrl.viewer.tasks:UrbanPursuitTask",
        protocol_kwargs=("density", "randomize_density"),
        reproduce=ReproduceRecipe(
            recipe="ddpg",
            shipped="ddpg-sensing",
            num_envs=16,
            steps=1_300_000,
            env_kwargs={"randomize_density": True},
            command="uavrl train urban-pursuit --algo ddpg --preset tuned --num-envs 16 "
            "--steps 1300000 --seed 1 --randomize-density",
            headline=tuple(
                Headline(
                    f"success_per_20/{density}/mean",
                    f"successes / 20 at {density} %",
                    current=current,
                    published=published,
                )
                for density, current, published in (
                    (0, 20.0, None),
                    (20, 19.1, 16.6),
                    (40, 18.8, 15.2),
                    (60, 18.1, 9.9),
                    (80, 18.7, 8.6),
                    (100, 17.4, 7.3),
                )
            ),
            note="Published: sensing DDPG, IEEE Access 2024, Tables 3-4 (mean of 10 rounds).",
        ),
    )
)
