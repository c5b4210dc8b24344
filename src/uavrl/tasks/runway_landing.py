"""``uavrl/RunwayLanding-v0``: a fixed-wing lands on a runway centreline from its camera images.

The line: End-to-End Deep Reinforcement Learning for Image-Based UAV Autonomous Control (Zhao
et al., Appl. Sci. 2021, 11, 8419): one network maps the onboard camera's image directly to
the actuator commands, trained with DDPG, from three start cases (the paper's Table): 1.
exactly aligned with the runway centreline; 2. parallel to it with a small lateral offset; 3.
perpendicular to it with a large lateral offset. The paper ran ROS + Gazebo and gives no
geometry, reward or limits; every choice below is ours and is a config field.

Aircraft and world. A 6-DOF fixed-wing (:mod:`uavrl.physics.fixed_wing`; ``aircraft=
"aerosonde"`` by default, any aircraft file) at ``physics_hz`` (100 Hz, RK4), agent at
``agent_hz`` (10 Hz, zero-order hold). The runway frame: origin at the runway threshold on the
ground (world NED origin), ``x_r`` along the runway heading ``runway_heading_deg`` (0: north),
``y_r`` to its right, ``h`` up; the runway covers ``0 <= x_r <= runway_length``, ``|y_r| <=
runway_width / 2`` (1000 m x 30 m, with ICAO markings). The glide path descends at
``glide_slope_deg`` (3.5 deg) to the aim point ``aim_distance`` (300 m, the aiming-point
marking) past the threshold: ``h_gs(x_r) = tan(gamma) (aim -
x_r)`` before it, 0 after. The air density is the airframe's ``rho``. Wind: a steady
``crosswind`` (m/s, blowing from the runway's right to its left; negative: from the left)
plus Dryden turbulence of ``turbulence`` level (none, light, moderate, severe;
:mod:`uavrl.physics.wind`), along the runway axes.

Start cases (``case=1|2|3|random``; random draws one per episode), each episode from the
env's generator; every aircraft starts trimmed in a steady descent on the glide-path angle at
an airspeed uniform in [``speed_min``, ``speed_max``] (19-23 m/s) from a trim table over
airspeed (:class:`uavrl.physics.trim.TrimTable`), ``start_distance`` m before the threshold
(``x_r = -d``) at the glide-path height ``h_gs(-d)`` plus ``U(-altitude_noise,
altitude_noise)``:

======  =================  ===================  ============================================
case    distance d (m)     lateral ``y_r`` (m)  heading, relative to the runway
======  =================  ===================  ============================================
1       500-800            U(-3, 3)             U(-2, 2) deg
2       500-800            +/- U(20, 50)        U(-3, 3) deg
3       600-900            +/- U(150, 250)      -/+ 90 deg + U(-10, 10) deg (toward the
                           (``case3_side``)     centreline)
======  =================  ===================  ============================================

Case 3 starts on the east (right-hand) side by default (``case3_side="east"``: a right-hand
base leg, heading west). There the runway lies 60-80 deg right of the nose, outside the
camera's field of view (60 deg wide) until the aircraft has turned toward it: with a random side an
image-only policy could not know which way to turn (``case3_side="random"`` offers that harder
variant).

Spaces (per sub-env). Observation (``observation=``):

* ``image`` (default, as in the line): the last ``frame_stack`` camera frames,
  ``Box(0, 255, (frame_stack, camera_height, camera_width), uint8)`` (3 x 64 x 64), newest
  last, rendered by :mod:`uavrl.sensors.camera` for every env at once (a pinhole camera on
  the nose, ``camera_fov_deg`` wide, tilted ``camera_tilt_deg`` down);
* ``image_proprio``: ``Dict(image=..., proprio=Box((2,)))`` with airspeed / 25 m/s and the
  gear height / 100 m (what an air-data computer and a radar altimeter give);
* ``state``: the true state (below), ``Box((20,), float32)``, for classical baselines and
  state-based RL; nothing is rendered.

The state (also ``info["state"]`` every step in every mode, and ``info["final_state"]`` of
the true last step, for asymmetric critics): ``[0]`` ``x_r`` / 1000 m, ``[1]`` ``y_r`` / 100
m, ``[2]`` gear height / 100 m, ``[3]`` glide-path deviation ``(h - h_gs)`` / 20 m,
``[4:7]`` ground velocity along, across (right) and down / (25, 10, 5) m/s, ``[7:10]`` roll,
pitch and heading error ``wrap(psi - psi_r)`` (rad), ``[10:13]`` body rates p, q, r / 2 rad/s,
``[13]`` (airspeed - 21 m/s) / 5 m/s, ``[14:16]`` alpha, beta (rad), ``[16:20]`` the previous
action; clipped to [-10, 10].

Action ``(4,)`` in [-1, 1]: elevator, aileron and rudder deflections and the throttle
(Beard & McLain signs: positive elevator pitches nose down). ``action_mode="trim"`` (the
default): ``a x action_span_deg`` (10 deg) and ``a3 x throttle_span`` (0.3) added to the
steady-descent trim at the middle of the start airspeeds: the zero action flies the trimmed
glide, and a policy needs no large constant output to hold it nor full-deflection authority
to explore with. ``"absolute"``: ``a x`` the airframe's limits (30 deg) and ``(a3 + 1) / 2``.
Both are clamped to the actuator limits (:class:`ActionMap`). The actuators follow
their lag and rate limits.

Touchdown: the gear point (``gear_depth`` m below the centre of mass, body z) reaches the
ground. The episode ends there (ground roll is not simulated); the touchdown point and the
sink rate, roll, pitch and heading at it are interpolated linearly within the agent step. It
is a **success** when it lies on the runway (``0 <= x_r <= runway_length``) with ``|y_r| <=
lateral_limit`` (5 m), ``|heading error| <= heading_limit_deg`` (10), sink rate (down
velocity) ``<= sink_limit`` (2 m/s), ``|roll| <= roll_limit_deg`` (10) and pitch in
[``pitch_min_deg``, ``pitch_max_deg``] ([-2, 15] deg: not nose wheel first, no tail strike);
any other touchdown is a crash. The episode also ends on a
loss of control (``|roll| > 80`` deg, ``|pitch| > 60`` deg, a non-finite state) or on leaving
the approach (``|y_r| > max_lateral`` 600 m, ``h > max_height`` 300 m, ``x_r <
-max_behind`` 1500 m, or past the runway's end in the air). Truncation at ``max_time`` (90 s).

Reward (every term a config field). A shaping potential, the sum of the distances still to
fly::

    Phi(s) = -(max(aim - x_r, 0) / 100 m + |y_r| / 20 m + |h - h_gs| / 10 m + |e_psi| / 30 deg)

gives ``r_t = Phi(s_{t+1}) - Phi(s_t) - time_penalty`` each step (potential-based shaping: it
rewards progress toward the aim point, the centreline, the glide path and the runway heading,
and telescopes over an episode to ``Phi(s_T) - Phi(s_0)``; ``time_penalty`` 0.01 makes a
flight that never lands cost something), plus at the end: a success
``success_bonus`` (20) + ``quality_bonus`` (10) x quality, ``quality = mean(1 - |y_r| /
lateral_limit, 1 - sink / sink_limit, 1 - |e_psi| / heading_limit)``; a crash
``-crash_penalty`` (10); a loss of control or leaving the approach ``-abort_penalty`` (20).

``info["cost"]``: 1.0 while the aircraft is outside the approach envelope (``|roll| > 45``,
``|pitch| > 25``, ``|alpha| > 12`` deg, or airspeed below ``min_airspeed`` 15 m/s), else 0.

Episode metrics (``info["episode"]``): ``success``, ``touchdown``, ``crash``,
``loss_of_control``, ``left_approach``, ``case`` (1-3), ``envelope_violations`` (steps), and
at touchdown (NaN without one) ``lateral_error_m`` (``|y_r|``), ``distance_past_threshold_m``
(``x_r``), ``sink_rate_mps``, ``heading_error_deg`` (absolute), ``touchdown_roll_deg``,
``touchdown_pitch_deg``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch

from uavrl.core.config import Range, apply_overrides, check_substeps, coerce_enum
from uavrl.core.env import BatchedEnv, StepOutcome
from uavrl.core.fastpath import Compile, resolve_compiled
from uavrl.physics.fixed_wing import (
    FixedWingState,
    air_data,
    compiled_rk4_step,
    load_fixed_wing_params,
    rk4_step,
)
from uavrl.physics.rotations import quat_to_euler, quat_to_rotation_matrix
from uavrl.physics.trim import TrimTable
from uavrl.physics.wind import DrydenState, TurbulenceLevel, dryden_reset, dryden_step
from uavrl.sensors.camera import CameraConfig, FrameStack, RunwayWorld, compiled_render, render
from uavrl.tasks.registry import (
    Baseline,
    Headline,
    ReproduceRecipe,
    TaskOption,
    TaskSpec,
    TrainRecipe,
    register,
)

ENV_ID = "uavrl/RunwayLanding-v0"
COMPILE_KERNELS = {"compile_physics": "fixed_wing_physics", "compile_camera": "camera"}
"""Each ``compile_*`` config field -> the kernel it compiles (see ``uavrl.core.fastpath``)."""
STATE_DIM = 20
OBS_CLIP = 10.0
DEG = math.pi / 180.0


class StartCase(enum.StrEnum):
    """The line's three start cases (``case=1|2|3``) or one of them per episode."""

    ALIGNED = "1"
    PARALLEL = "2"
    PERPENDICULAR = "3"
    RANDOM = "random"


class ObservationMode(enum.StrEnum):
    IMAGE = "image"
    IMAGE_PROPRIO = "image_proprio"
    STATE = "state"


class ActionMode(enum.StrEnum):
    """How an action maps to the actuator commands (see the module docstring)."""

    TRIM = "trim"
    ABSOLUTE = "absolute"


class Side(enum.StrEnum):
    """Side of the extended centreline a case-3 start lies on (east = right of a north
    runway)."""

    EAST = "east"
    WEST = "west"
    RANDOM = "random"


class Turbulence(enum.StrEnum):
    NONE = "none"
    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"

    @property
    def level(self) -> TurbulenceLevel:
        return TurbulenceLevel[self.name]


def parse_case(value: Any) -> StartCase:
    """``1``, ``"1"``, ..., ``"random"`` -> :class:`StartCase`; ``ValueError`` naming the
    allowed values."""
    if isinstance(value, StartCase):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        value = str(value)
    try:
        return StartCase(value)
    except ValueError:
        allowed = [c.value for c in StartCase]
        raise ValueError(f"case must be one of {allowed}, got {value!r}") from None


@dataclass(frozen=True)
class RunwayLandingConfig:
    """Everything that defines a landing scenario (SI units; angles in degrees at this edge)."""

    aircraft: str = "aerosonde"
    """Shipped aircraft name or a YAML path."""
    case: StartCase = StartCase.RANDOM
    """Start case: 1 aligned, 2 parallel with a small offset, 3 perpendicular with a large
    offset, random (one per episode)."""
    observation: ObservationMode = ObservationMode.IMAGE
    """image (stacked camera frames, the line's), image_proprio (+ airspeed and height) or
    state (the true state; nothing rendered)."""
    action_mode: ActionMode = ActionMode.TRIM
    """trim: actions are deflections from the approach trim (0 flies the trimmed glide);
    absolute: actions are the deflections themselves."""
    action_span_deg: float = 10.0
    """trim mode: deflection of elevator, aileron and rudder at |action| = 1, deg (the autoland
    uses a few degrees; the airframe's limits still clamp)."""
    throttle_span: float = 0.3
    """trim mode: throttle change at |action| = 1."""
    physics_hz: float = 100.0
    """RK4 steps per second."""
    agent_hz: float = 10.0
    """Agent steps per second (a camera frame each)."""
    max_time: float = 90.0
    """s before truncation."""
    runway_heading_deg: float = 0.0
    """Runway heading, deg from north."""
    runway_length: float = 1000.0
    """m (the camera's markings need >= 690 m at the default layout)."""
    runway_width: float = 30.0
    """m."""
    glide_slope_deg: float = 3.5
    """Glide-path angle, deg."""
    aim_distance: float = 300.0
    """m past the threshold where the glide path meets the runway (the aiming-point
    marking)."""
    speed_min: float = 19.0
    """Start airspeed range, m/s (the Aerosonde's stall is near 16 m/s)."""
    speed_max: float = 23.0
    """m/s."""
    start_distance_min: float = 500.0
    """Cases 1 and 2: distance before the threshold, m."""
    start_distance_max: float = 800.0
    """m."""
    case1_offset: float = 3.0
    """Case 1: lateral offset uniform in +/- this, m."""
    case2_offset_min: float = 20.0
    """Case 2: |lateral offset| range, m (random side)."""
    case2_offset_max: float = 50.0
    """m."""
    case3_distance_min: float = 600.0
    """Case 3: distance before the threshold, m."""
    case3_distance_max: float = 900.0
    """m."""
    case3_offset_min: float = 150.0
    """Case 3: |lateral offset| range, m."""
    case3_offset_max: float = 250.0
    """m."""
    case3_side: Side = Side.EAST
    """Case 3: east (a right-hand base leg), west or random side of the centreline."""
    case1_heading_deg: float = 2.0
    """Case 1: heading error uniform in +/- this, deg."""
    case2_heading_deg: float = 3.0
    """Case 2: heading error uniform in +/- this, deg."""
    case3_heading_deg: float = 10.0
    """Case 3: heading uniform in +/- this around perpendicular, deg."""
    altitude_noise: float = 3.0
    """Start height uniform in the glide-path height +/- this, m."""
    gear_depth: float = 0.3
    """m below the centre of mass (body z) where the gear touches."""
    lateral_limit: float = 5.0
    """Success: |lateral offset| at touchdown, m."""
    heading_limit_deg: float = 10.0
    """Success: |heading error| at touchdown, deg."""
    sink_limit: float = 2.0
    """Success: sink rate at touchdown, m/s."""
    roll_limit_deg: float = 10.0
    """Success: |roll| at touchdown, deg."""
    pitch_min_deg: float = -2.0
    """Success: pitch at touchdown at least this, deg (not nose wheel first)."""
    pitch_max_deg: float = 15.0
    """Success: pitch at touchdown at most this, deg (no tail strike)."""
    envelope_roll_deg: float = 45.0
    """Cost: |roll| beyond this, deg."""
    envelope_pitch_deg: float = 25.0
    """Cost: |pitch| beyond this, deg."""
    envelope_alpha_deg: float = 12.0
    """Cost: |alpha| beyond this, deg."""
    min_airspeed: float = 15.0
    """Cost: airspeed below this, m/s."""
    roll_terminate_deg: float = 80.0
    """Loss of control: |roll| beyond this, deg."""
    pitch_terminate_deg: float = 60.0
    """Loss of control: |pitch| beyond this, deg."""
    max_lateral: float = 600.0
    """Left the approach: |lateral offset| beyond this, m."""
    max_height: float = 300.0
    """Left the approach: height above this, m."""
    max_behind: float = 1500.0
    """Left the approach: more than this before the threshold, m."""
    success_bonus: float = 20.0
    """Reward at a successful touchdown."""
    quality_bonus: float = 10.0
    """Reward x touchdown quality (0-1) at a successful touchdown."""
    crash_penalty: float = 10.0
    """Reward -this at any other touchdown."""
    abort_penalty: float = 20.0
    """Reward -this at a loss of control or on leaving the approach."""
    time_penalty: float = 0.01
    """Reward -this every step (a flight that never lands is not free)."""
    distance_scale: float = 100.0
    """Shaping: m of distance to the aim point per unit of potential."""
    lateral_scale: float = 20.0
    """Shaping: m of lateral offset per unit."""
    glide_scale: float = 10.0
    """Shaping: m of glide-path deviation per unit."""
    heading_scale_deg: float = 30.0
    """Shaping: deg of heading error per unit."""
    crosswind: float = 0.0
    """Steady wind across the runway, m/s, from its right (negative: from its left)."""
    turbulence: Turbulence = Turbulence.NONE
    """Dryden turbulence level: none, light, moderate, severe."""
    camera_width: Annotated[int, Range(8, 1024)] = 64
    """Pixels."""
    camera_height: Annotated[int, Range(8, 1024)] = 64
    """Pixels."""
    camera_fov_deg: float = 60.0
    """Horizontal field of view, deg."""
    camera_tilt_deg: float = 6.0
    """Optical axis below the body x axis, deg."""
    camera_supersample: Annotated[int, Range(1, 8)] = 1
    """Subpixels per pixel side (anti-aliasing)."""
    camera_noise: float = 0.0
    """Gaussian sensor noise std, grey levels."""
    frame_stack: Annotated[int, Range(1, 16)] = 3
    """Frames in an image observation."""
    compile_physics: bool | Compile = "auto"
    """torch.compile the RK4 step of the full batch (faster at large batches on a CPU):
    ``"auto"`` (by batch size, :mod:`uavrl.core.fastpath`), ``"on"``, ``"off"``."""
    compile_camera: bool | Compile = "auto"
    """torch.compile the camera's per-pixel shader for the full batch's frames (several times
    faster at thousands of envs; the first step compiles): ``"auto"``, ``"on"``, ``"off"``."""

    def validate(self) -> RunwayLandingConfig:
        positive = (
            "physics_hz", "agent_hz", "max_time", "runway_length", "runway_width",
            "glide_slope_deg", "speed_min", "start_distance_min", "case3_distance_min",
            "lateral_limit", "heading_limit_deg", "sink_limit", "max_lateral", "max_height",
            "max_behind", "distance_scale", "lateral_scale", "glide_scale", "heading_scale_deg",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for lo, hi in (
            ("speed_min", "speed_max"),
            ("start_distance_min", "start_distance_max"),
            ("case2_offset_min", "case2_offset_max"),
            ("case3_distance_min", "case3_distance_max"),
            ("case3_offset_min", "case3_offset_max"),
            ("pitch_min_deg", "pitch_max_deg"),
        ):
            if not getattr(self, lo) <= getattr(self, hi):
                raise ValueError(f"need {lo} <= {hi}, got {getattr(self, lo)}, {getattr(self, hi)}")
        if not self.glide_slope_deg < 15.0:
            raise ValueError(f"glide_slope_deg must be in (0, 15), got {self.glide_slope_deg}")
        check_substeps(self)
        if not math.isfinite(self.crosswind):
            raise ValueError(f"crosswind must be finite, got {self.crosswind}")
        if not 0.0 < self.camera_fov_deg < 180.0:  # a camera that looks at nothing
            raise ValueError(f"camera_fov_deg must be in (0, 180) deg, got {self.camera_fov_deg}")
        self.camera()  # the camera's and the world's own checks (tilt, noise, markings)
        self.world()
        return self

    @property
    def max_episode_steps(self) -> int:
        return round(self.max_time * self.agent_hz)

    def camera(self) -> CameraConfig:
        return CameraConfig(
            width=self.camera_width,
            height=self.camera_height,
            hfov=self.camera_fov_deg * DEG,
            tilt=self.camera_tilt_deg * DEG,
            supersample=self.camera_supersample,
            noise_std=self.camera_noise,
        )

    def world(self) -> RunwayWorld:
        return RunwayWorld(
            threshold=(0.0, 0.0),
            heading=self.runway_heading_deg * DEG,
            length=self.runway_length,
            width=self.runway_width,
        )


def parse_config(
    kwargs: Mapping[str, Any], base: RunwayLandingConfig | None = None
) -> RunwayLandingConfig:
    """``base`` (default: the default config) with the env kwargs ``kwargs`` applied,
    validated; ``ValueError`` naming an unknown field or a bad value."""
    kwargs = dict(kwargs)
    if "case" in kwargs:
        kwargs["case"] = parse_case(kwargs["case"])
    for name, enum_cls in (
        ("observation", ObservationMode),
        ("action_mode", ActionMode),
        ("case3_side", Side),
        ("turbulence", Turbulence),
    ):
        coerce_enum(kwargs, name, enum_cls)
    return apply_overrides(base or RunwayLandingConfig(), kwargs, "RunwayLanding")


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(x + math.pi, 2.0 * math.pi) - math.pi


class Flight(NamedTuple):
    """Derived quantities of the aircraft's current state, ``(N,)`` unless noted."""

    xy: torch.Tensor
    """``(N, 2)`` runway frame (``x_r``, ``y_r``) m."""
    height: torch.Tensor
    """Gear height above the ground, m."""
    v_ned: torch.Tensor
    """``(N, 3)`` ground velocity in NED, m/s (``[:, 2]``: the sink rate)."""
    roll: torch.Tensor
    pitch: torch.Tensor
    heading_error: torch.Tensor
    """``wrap(psi - psi_runway)``, rad (roll and pitch rad too)."""
    airspeed: torch.Tensor
    alpha: torch.Tensor
    beta: torch.Tensor


class ActionMap:
    """Actions in [-1, 1] <-> actuator commands (elevator, aileron, rudder rad; throttle).

    ``command = clamp(offset + span a, limits)``: ``absolute``: ``offset`` = (0, 0, 0, 0.5),
    ``span`` = (the airframe's elevator, aileron and rudder limits, 0.5); ``trim``: ``offset``
    = the steady-descent trim on the glide-path angle at the middle of the start airspeeds
    (the zero action flies the trimmed glide), ``span`` = (``action_span_deg`` x 3,
    ``throttle_span``)."""

    def __init__(self, config: RunwayLandingConfig, params, trim: TrimTable, device) -> None:
        lim = params.actuator_limits
        self.low = torch.tensor([lo for lo, _ in lim], device=device)
        self.high = torch.tensor([hi for _, hi in lim], device=device)
        if config.action_mode is ActionMode.TRIM:
            mid = torch.tensor([0.5 * (config.speed_min + config.speed_max)])
            _, _, controls, _ = trim.interpolate(mid)
            self.offset = controls[0].to(device=device, dtype=torch.float32)
            span = config.action_span_deg * DEG
            self.span = torch.tensor([span, span, span, config.throttle_span], device=device)
        else:
            self.offset = torch.tensor([0.0, 0.0, 0.0, 0.5], device=device)
            self.span = torch.tensor([lim[0][1], lim[1][1], lim[2][1], 0.5], device=device)

    @classmethod
    def for_config(cls, config: RunwayLandingConfig, device="cpu") -> ActionMap:
        """The map of a task made with ``config`` (builds its airframe and trim table)."""
        params = load_fixed_wing_params(config.aircraft)
        return cls(config, params, _trim_table(config, params), device)

    def to_command(self, action: torch.Tensor) -> torch.Tensor:
        return torch.minimum(torch.maximum(self.offset + self.span * action, self.low), self.high)

    def to_action(self, command: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_command` inside the limits (not clipped to [-1, 1])."""
        return (command - self.offset) / self.span


def _trim_table(config: RunwayLandingConfig, params) -> TrimTable:
    """Steady descents on the glide-path angle over the start airspeeds (+/- 1 m/s)."""
    gamma = -config.glide_slope_deg * DEG
    return TrimTable.build(params, config.speed_min - 1.0, config.speed_max + 1.0, 0.5, gamma)


class RunwayLandingEnv(BatchedEnv):
    """Batched runway landing; see the module docstring for spaces, reward and cost.

    Args:
        num_envs: sub-envs simulated at once.
        config: scenario; keyword arguments override its fields (``case=3``).
        device: torch device of all state.
    """

    reset_option_keys = ("case",)
    privileged_state_dim = STATE_DIM

    def __init__(
        self,
        num_envs: int = 1,
        config: RunwayLandingConfig | None = None,
        device: str | torch.device | None = "cpu",
        **overrides: Any,
    ) -> None:
        self.config = cfg = parse_config(overrides, config)
        state_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (STATE_DIM,), dtype=np.float32)
        image_space = gym.spaces.Box(
            0, 255, (cfg.frame_stack, cfg.camera_height, cfg.camera_width), dtype=np.uint8
        )
        if cfg.observation is ObservationMode.STATE:
            obs_space: gym.spaces.Space = state_space
        elif cfg.observation is ObservationMode.IMAGE:
            obs_space = image_space
        else:
            proprio = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (2,), dtype=np.float32)
            obs_space = gym.spaces.Dict({"image": image_space, "proprio": proprio})
        super().__init__(
            num_envs,
            obs_space,
            gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32),
            max_episode_steps=cfg.max_episode_steps,
            device=device,
        )
        dev, n = self.device, num_envs
        self.compiled = resolve_compiled(cfg, COMPILE_KERNELS, num_envs, dev)
        """``{compile_* field: compiled?}``: what ``"auto"`` chose for this batch (or as set)."""
        self.params = load_fixed_wing_params(cfg.aircraft)
        self.substeps = round(cfg.physics_hz / cfg.agent_hz)
        self.physics_dt = 1.0 / cfg.physics_hz
        self.agent_dt = 1.0 / cfg.agent_hz
        self.gamma_gs = cfg.glide_slope_deg * DEG
        self.trim = _trim_table(cfg, self.params)
        self.action_map = ActionMap(cfg, self.params, self.trim, dev)
        self.case = cfg.case
        self.camera, self.world = cfg.camera(), cfg.world()
        self.renders = cfg.observation is not ObservationMode.STATE
        psi = cfg.runway_heading_deg * DEG
        self.runway_heading = psi
        # runway frame (x_r along, y_r right) -> NED horizontal: R = [[c, -s], [s, c]]
        self._runway_rot = torch.tensor(
            [[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]], device=dev
        )
        z3 = torch.zeros(n, 3, device=dev)
        self.fw = FixedWingState(
            z3.clone(), z3.clone(), torch.zeros(n, 4, device=dev), z3.clone(),
            torch.zeros(n, 4, device=dev),
        )  # fmt: skip
        self.fw.quaternion[:, 0] = 1.0
        self.prev_action = torch.zeros(n, 4, device=dev)
        self.trim_action = torch.zeros(n, 4, device=dev)
        self.row_case = torch.ones(n, dtype=torch.int64, device=dev)
        self.steady_wind = torch.zeros(n, 3, device=dev)
        self.wind = torch.zeros(n, 3, device=dev)
        self.dryden = DrydenState(torch.zeros(n, 1), torch.zeros(n, 2), torch.zeros(n, 2))
        self.dryden = self.dryden.to(dev)
        self.potential = torch.zeros(n, device=dev)
        self.prev_gear_height = torch.zeros(n, device=dev)
        self.prev_runway_xy = torch.zeros(n, 2, device=dev)
        self.violations = torch.zeros(n, device=dev)
        self.frames = (
            FrameStack(n, cfg.frame_stack, self.camera.frame_shape, device=dev)
            if self.renders
            else None
        )
        self._render_all = compiled_render() if self.compiled["compile_camera"] else render
        self._state = torch.zeros(n, STATE_DIM, device=dev)
        self._prev_state = self._state

    # ------------------------------------------------------------------ geometry
    def action_to_command(self, action: torch.Tensor) -> torch.Tensor:
        """Actions in [-1, 1] -> actuator commands (rad, rad, rad, throttle in [0, 1])."""
        return self.action_map.to_command(action)

    def command_to_action(self, command: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`action_to_command` (not clipped)."""
        return self.action_map.to_action(command)

    def runway_coordinates(self, position: torch.Tensor | None = None) -> torch.Tensor:
        """``(N, 2)`` (``x_r``, ``y_r``) m of ``position`` (NED, default the aircraft's)."""
        pos = self.fw.position if position is None else position
        return pos[:, :2] @ self._runway_rot  # (x_n, y_n) R = (x_r, y_r)

    def to_world(self, runway_xy: torch.Tensor) -> torch.Tensor:
        """``(N, 2)`` runway-frame (``x_r``, ``y_r``) -> NED (north, east), m."""
        return runway_xy @ self._runway_rot.T

    def glide_height(self, x_r: torch.Tensor) -> torch.Tensor:
        """Height of the glide path above ground at ``x_r`` (m)."""
        return (math.tan(self.gamma_gs) * (self.config.aim_distance - x_r)).clamp_min(0.0)

    def gear_height(self, rot: torch.Tensor | None = None) -> torch.Tensor:
        """``(N,)`` m, height of the gear point above the ground (``rot``: the aircraft's
        ``(N, 3, 3)`` body-to-NED rotation if already computed)."""
        rot = quat_to_rotation_matrix(self.fw.quaternion) if rot is None else rot
        down = self.fw.position[:, 2] + rot[:, 2, 2] * self.config.gear_depth
        return -down

    def _potential(self, xy: torch.Tensor, height: torch.Tensor, heading_error: torch.Tensor):
        cfg = self.config
        x_r, y_r = xy.unbind(-1)
        return -(
            (cfg.aim_distance - x_r).clamp_min(0.0) / cfg.distance_scale
            + y_r.abs() / cfg.lateral_scale
            + (height - self.glide_height(x_r)).abs() / cfg.glide_scale
            + heading_error.abs() / (cfg.heading_scale_deg * DEG)
        )

    # ------------------------------------------------------------------ reset
    def _apply_options(self, options: dict[str, Any]) -> None:
        if "case" in options:
            self.case = parse_case(options["case"])

    def _reset_envs(self, mask: torch.Tensor, options: dict[str, Any]) -> None:
        cfg, gen, dev = self.config, self.generator, self.device
        rows = mask.nonzero().squeeze(-1)
        m = rows.numel()
        if m == 0:
            return

        def uniform(low: float, high: float) -> torch.Tensor:
            return low + (high - low) * torch.rand(m, generator=gen, device=dev)

        def sign() -> torch.Tensor:
            return torch.where(torch.rand(m, generator=gen, device=dev) < 0.5, -1.0, 1.0)

        if self.case is StartCase.RANDOM:
            case = torch.randint(1, 4, (m,), generator=gen, device=dev)
        else:
            case = torch.full((m,), int(self.case.value), device=dev)
        # draw every case's numbers for every row (fixed draw count: reproducible by seed)
        near = uniform(cfg.start_distance_min, cfg.start_distance_max)
        far = uniform(cfg.case3_distance_min, cfg.case3_distance_max)
        y1 = uniform(-cfg.case1_offset, cfg.case1_offset)
        y2 = sign() * uniform(cfg.case2_offset_min, cfg.case2_offset_max)
        side = {Side.EAST: 1.0, Side.WEST: -1.0}.get(cfg.case3_side)
        y3 = (sign() if side is None else side) * uniform(
            cfg.case3_offset_min, cfg.case3_offset_max
        )
        h1 = uniform(-cfg.case1_heading_deg, cfg.case1_heading_deg) * DEG
        h2 = uniform(-cfg.case2_heading_deg, cfg.case2_heading_deg) * DEG
        h3 = uniform(-cfg.case3_heading_deg, cfg.case3_heading_deg) * DEG
        dh = uniform(-cfg.altitude_noise, cfg.altitude_noise)
        speed = uniform(cfg.speed_min, cfg.speed_max)
        c1, c3 = case == 1, case == 3
        distance = torch.where(c3, far, near)
        y_r = torch.where(c1, y1, torch.where(c3, y3, y2))
        # case 3 heads toward the centreline: west (-90 deg) from the east side
        heading_error = torch.where(c1, h1, torch.where(c3, -torch.sign(y3) * math.pi / 2 + h3, h2))
        x_r = -distance
        height = self.glide_height(x_r) + dh
        theta, phi, controls, alpha = (
            t.to(device=dev, dtype=torch.float32) for t in self.trim.interpolate(speed)
        )
        north_east = self.to_world(torch.stack([x_r, y_r], -1))
        pos = torch.cat([north_east, -(height + cfg.gear_depth)[:, None]], -1)
        v_air = torch.stack([speed * torch.cos(alpha), 0 * speed, speed * torch.sin(alpha)], -1)
        yaw = wrap_angle(self.runway_heading + heading_error)
        fresh = FixedWingState.from_euler(pos, v_air, phi, theta, yaw)
        steady = self._steady_wind(m)
        rot = quat_to_rotation_matrix(fresh.quaternion)
        fresh.velocity = v_air + torch.einsum("nji,nj->ni", rot, steady)
        fresh.actuators = controls.clone()
        self.fw.assign(rows, fresh)
        self.trim_action[rows] = self.command_to_action(controls).clamp(-1.0, 1.0)
        self.prev_action[rows] = self.trim_action[rows]
        self.row_case[rows] = case
        self.steady_wind[rows] = steady
        self.wind[rows] = steady
        self.dryden.assign(rows, dryden_reset(m, gen, device=dev))
        self.violations[rows] = 0.0
        xy = torch.stack([x_r, y_r], -1)
        gear = self.gear_height()[rows]
        self.prev_gear_height[rows] = gear
        self.prev_runway_xy[rows] = xy
        self.potential[rows] = self._potential(xy, gear, wrap_angle(yaw - self.runway_heading))
        self._state[rows] = self._state_vector()[rows]
        if self.frames is not None:
            first = self.frames.frames[:, -1].clone()
            first[rows] = self._render(rows)
            self.frames.reset(mask, first)

    def _steady_wind(self, m: int) -> torch.Tensor:
        """``(m, 3)`` NED m/s: the crosswind, blowing from the runway's right to its left."""
        psi = self.runway_heading
        # the runway's right is (-sin psi, cos psi) in (north, east); wind toward its left
        toward = torch.tensor([math.sin(psi), -math.cos(psi), 0.0], device=self.device)
        return (self.config.crosswind * toward).expand(m, 3).clone()

    # ------------------------------------------------------------------ step
    def _update_wind(self) -> None:
        level = self.config.turbulence.level
        if level is TurbulenceLevel.NONE:
            self.wind = self.steady_wind
            return
        va, _, _ = air_data(self.fw, self.wind)
        altitude = (-self.fw.position[:, 2]).clamp_min(1.0)
        self.dryden, gust = dryden_step(
            self.dryden, va, altitude, level, self.agent_dt, self.generator
        )
        psi = self.runway_heading
        c, s = math.cos(psi), math.sin(psi)
        gx, gy, gz = gust.unbind(-1)
        self.wind = self.steady_wind + torch.stack((c * gx - s * gy, s * gx + c * gy, gz), -1)

    def _advance(self, action: torch.Tensor) -> None:
        self.prev_action = action
        self.prev_gear_height = self.gear_height()
        self.prev_runway_xy = self.runway_coordinates()
        self._prev_state = self._state
        command = self.action_to_command(action)
        self._update_wind()
        step = compiled_rk4_step() if self.compiled["compile_physics"] else rk4_step
        st = self.fw
        for _ in range(self.substeps):
            st = step(st, command, self.params, self.physics_dt, self.wind)
        self.fw = st

    def _flight(self) -> Flight:
        """The quantities of the current state that the reward, the limits and the state
        vector read, each computed once per step."""
        fw = self.fw
        rot = quat_to_rotation_matrix(fw.quaternion)
        roll, pitch, yaw = quat_to_euler(fw.quaternion)
        va, alpha, beta = air_data(fw, self.wind, rot)
        return Flight(
            xy=self.runway_coordinates(),
            height=self.gear_height(rot),
            v_ned=torch.einsum("nij,nj->ni", rot, fw.velocity),
            roll=roll,
            pitch=pitch,
            heading_error=wrap_angle(yaw - self.runway_heading),
            airspeed=va,
            alpha=alpha,
            beta=beta,
        )

    def _state_vector(self, flight: Flight | None = None) -> torch.Tensor:
        f = self._flight() if flight is None else flight
        x_r, y_r = f.xy.unbind(-1)
        v_rw = f.v_ned[:, :2] @ self._runway_rot
        cols = [
            x_r / 1000.0,
            y_r / 100.0,
            f.height / 100.0,
            (f.height - self.glide_height(x_r)) / 20.0,
            v_rw[:, 0] / 25.0,
            v_rw[:, 1] / 10.0,
            f.v_ned[:, 2] / 5.0,
            f.roll,
            f.pitch,
            f.heading_error,
            *(self.fw.angular_velocity / 2.0).unbind(-1),
            (f.airspeed - 21.0) / 5.0,
            f.alpha,
            f.beta,
        ]
        state = torch.cat([torch.stack(cols, -1), self.prev_action], -1)
        state = torch.nan_to_num(state, nan=0.0, posinf=OBS_CLIP, neginf=-OBS_CLIP)
        return state.clamp(-OBS_CLIP, OBS_CLIP)

    def _render(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """Frames of every row (the compiled shader with ``compile_camera``: always the full
        batch, one compilation) or of ``rows`` (eager: their number varies)."""
        if rows is None:
            fw, draw = self.fw, self._render_all
        else:
            fw, draw = self.fw.index(rows), render
        return draw(fw.position, fw.quaternion, self.camera, self.world, self.generator)

    def _evaluate(self) -> StepOutcome:
        cfg, fw = self.config, self.fw
        finite = torch.isfinite(
            torch.cat([fw.position, fw.velocity, fw.quaternion, fw.angular_velocity], -1)
        ).all(-1)
        if not bool(finite.all()):  # NaN guard: park broken rows on a harmless state
            bad = ~finite
            for name in ("position", "velocity", "angular_velocity"):
                getattr(fw, name)[bad] = 0.0
            fw.position[bad, 2] = -100.0
            fw.velocity[bad, 0] = cfg.speed_min
            fw.quaternion[bad] = torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device)
        flight = self._flight()
        xy, height, heading_error = flight.xy, flight.height, flight.heading_error
        x_r, y_r = xy.unbind(-1)
        roll, pitch, va, alpha = flight.roll, flight.pitch, flight.airspeed, flight.alpha
        sink = flight.v_ned[:, 2]

        # touchdown: the gear crossed the ground in this step; everything is judged at the
        # contact, interpolated linearly between the start and the end of the step
        touchdown = (height <= 0.0) & finite
        frac = self.prev_gear_height / (self.prev_gear_height - height).clamp_min(1e-6)
        frac = frac.clamp(0.0, 1.0)

        def at_contact(before: torch.Tensor, after: torch.Tensor) -> torch.Tensor:
            return before + frac.view(-1, *([1] * (after.dim() - 1))) * (after - before)

        td_x, td_y = at_contact(self.prev_runway_xy, xy).unbind(-1)
        before = self._prev_state
        td_sink = at_contact(before[:, 6] * 5.0, sink)
        td_roll, td_pitch = at_contact(before[:, 7], roll), at_contact(before[:, 8], pitch)
        td_heading = at_contact(before[:, 9], heading_error)
        on_runway = (td_x >= 0.0) & (td_x <= cfg.runway_length)
        good = (
            on_runway
            & (td_y.abs() <= cfg.lateral_limit)
            & (td_heading.abs() <= cfg.heading_limit_deg * DEG)
            & (td_sink <= cfg.sink_limit)
            & (td_roll.abs() <= cfg.roll_limit_deg * DEG)
            & (td_pitch >= cfg.pitch_min_deg * DEG)
            & (td_pitch <= cfg.pitch_max_deg * DEG)
        )
        success = touchdown & good
        crash = touchdown & ~good
        loss = (
            (roll.abs() > cfg.roll_terminate_deg * DEG)
            | (pitch.abs() > cfg.pitch_terminate_deg * DEG)
            | ~finite
        ) & ~touchdown
        left = (
            (
                (y_r.abs() > cfg.max_lateral)
                | (height > cfg.max_height)
                | (x_r < -cfg.max_behind)
                | (x_r > cfg.runway_length)
            )
            & ~touchdown
            & ~loss
        )
        violation = (
            (roll.abs() > cfg.envelope_roll_deg * DEG)
            | (pitch.abs() > cfg.envelope_pitch_deg * DEG)
            | (alpha.abs() > cfg.envelope_alpha_deg * DEG)
            | (va < cfg.min_airspeed)
            | ~finite
        )
        cost = violation.float()
        self.violations += cost

        potential = self._potential(xy, height.clamp_min(0.0), heading_error)
        reward = potential - self.potential - cfg.time_penalty
        self.potential = potential
        quality = (
            (1.0 - td_y.abs() / cfg.lateral_limit)
            + (1.0 - td_sink / cfg.sink_limit)
            + (1.0 - td_heading.abs() / (cfg.heading_limit_deg * DEG))
        ).clamp(0.0, 3.0) / 3.0
        reward = reward + success.float() * (cfg.success_bonus + cfg.quality_bonus * quality)
        reward = reward - crash.float() * cfg.crash_penalty
        reward = reward - (loss | left).float() * cfg.abort_penalty

        self._state = self._state_vector(flight)
        if self.frames is not None:
            self.frames.push(self._render())

        nan = torch.full_like(td_x, math.nan)

        def at_touchdown(value: torch.Tensor) -> torch.Tensor:
            return torch.where(touchdown, value, nan)

        metrics = {
            "success": success.float(),
            "touchdown": touchdown.float(),
            "crash": crash.float(),
            "loss_of_control": loss.float(),
            "left_approach": left.float(),
            "case": self.row_case.float(),
            "envelope_violations": self.violations.clone(),
            "lateral_error_m": at_touchdown(td_y.abs()),
            "distance_past_threshold_m": at_touchdown(td_x),
            "sink_rate_mps": at_touchdown(td_sink),
            "heading_error_deg": at_touchdown(td_heading.abs() / DEG),
            "touchdown_roll_deg": at_touchdown(td_roll / DEG),
            "touchdown_pitch_deg": at_touchdown(td_pitch / DEG),
        }
        return StepOutcome(reward, touchdown | loss | left, cost, metrics)

    # ------------------------------------------------------------------ observe
    def _observe(self) -> Any:
        mode = self.config.observation
        if mode is ObservationMode.STATE:
            return self._state.clone()
        image = self.frames.frames.clone()
        if mode is ObservationMode.IMAGE:
            return image
        s = self._state
        airspeed = s[:, 13] * 5.0 + 21.0
        proprio = torch.stack([airspeed / 25.0, s[:, 2]], -1)
        return {"image": image, "proprio": proprio}

    def _privileged_state(self) -> torch.Tensor:
        """``(N, 20)`` the true state vector (module docstring): ``info["state"]``."""
        return self._state.clone()


TASK = register(
    TaskSpec(
        name="runway-landing",
        env_id=ENV_ID,
        env_class=RunwayLandingEnv,
        compile_kernels=COMPILE_KERNELS,
        parse_config=parse_config,
        summary="a fixed-wing lands on a runway centreline from its camera images",
        line=3,
        baselines={
            "autoland": Baseline(
                "uavrl.controllers.autoland:AutolandPolicy.for_task",
                "autoland (ILS-like, true state)",
                env_kwargs={"observation": "state"},
            )
        },
        recipes={
            name: TrainRecipe(name, "image", {"camera_width": 32, "camera_height": 32})
            for name in ("ddpg", "td3", "sac")
        },
        options=(
            TaskOption(
                "--case",
                "case",
                "start case: 1, 2, 3 or random",
                {"train": None, "play": None, "record": None},
            ),
        ),
        play_policy="autoland",
        evaluation="uavrl.eval.runway_landing:PROTOCOL",
        viewer="uavrl.viewer.tasks:RunwayLandingTask",
        protocol_kwargs=("case", "compile_physics", "compile_camera"),
        reproduce=ReproduceRecipe(
            recipe="ddpg",
            shipped="ddpg-landing",
            num_envs=64,
            steps=1_000_000,
            config_overrides={
                "learning_starts": 50_000,
                "buffer_size": 200_000,
                "updates_per_step": 2.0,
                "noise_sigma": 0.1,
                "bc_weight": 4.0,
            },
            demonstrator="autoland",
            demonstrator_noise=0.1,
            command="uavrl train runway-landing --algo ddpg --steps 1200000 --num-envs 64 "
            "--seed 1 --demonstrator autoland --demonstrator-noise 0.1 --env-set "
            "compile_physics=true --env-set compile_camera=true --set learning_starts=50000 "
            "--set buffer_size=200000 --set updates_per_step=2 --set noise_sigma=0.1 "
            "--set bc_weight=4 (the 1.0M-step snapshot is shipped)",
            headline=tuple(
                item
                for case in "123"
                for item in (
                    Headline(f"cases/{case}/success_rate", f"success % case {case}", 100.0, 100.0),
                    Headline(
                        f"cases/{case}/lateral_error_m_median",
                        f"touchdown lateral error m, median, case {case}",
                        current=0.42,
                    ),
                )
            ),
            note="The shipped policy is the 1.0M-step snapshot of a 1.2M-step run, chosen on "
            "validation seeds; a reproduce trial trains 1.0M steps and scores its last "
            "checkpoint. Physics and camera compile under --compile auto's rule (64 envs: "
            "eager); the shipped run compiled both, which changes only the last float bits. "
            "The line's paper gives no success rate to compare with.",
        ),
    )
)
