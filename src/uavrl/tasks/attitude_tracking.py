"""``uavrl/AttitudeTracking-v0``: a fixed-wing aircraft tracks pitch and yaw step commands.

The line: Online Safe Flight Control Method Based on Constraint Reinforcement Learning
(Zhao et al., Drones 2024, 8, 429). A 6-DOF fixed-wing (Beard & McLain model,
:mod:`uavrl.physics.fixed_wing`) starts trimmed in straight and level flight and must follow
two pairs of step commands ("incentives"): at ``first_step_time`` the pitch command and the
yaw command jump (first incentive), at ``second_step_time`` they jump again (second
incentive). Safety is a separate cost signal (safe RL, CPO with a safety budget).

Aircraft: ``aircraft="uav30"`` (default; the line's 30 kg UAV, ``data/aircraft/uav30.yaml``)
or ``"aerosonde"`` (or a YAML path). Physics at ``physics_hz`` (100 Hz), agent at
``agent_hz`` (50 Hz, zero-order hold), ``episode_time`` 20 s = 1000 agent steps (the line's
``max_ep_len``). Air density is the airframe's constant ``rho`` (the trim density; ISA over
the 200-400 m start band differs by < 4 %, which would only shift the trim).

Start conditions (the line's table): airspeed uniform in [``speed_min``, ``speed_max``] =
[25, 40] m/s, yaw uniform in [-180, 180) deg, pitch = trim pitch (0 deg commanded by the
line; the trimmed aircraft flies at its trim angle of attack, ~0-3.3 deg), roll and body rates 0.
"Initial position random in (200, 400) m" is read per coordinate: north, east and altitude
uniform in [200, 400] m (only the altitude matters to the dynamics). The aircraft starts
trimmed at its start speed: elevator, aileron, rudder, throttle and the body velocity come
from a straight-and-level trim table over airspeed (``trim_speed_step`` spacing, solved once
per airframe at construction by :func:`uavrl.physics.trim.compute_trim`, linearly
interpolated). ``env.trim_action`` holds each row's trim as an action (what keeps it level).

Commands (per episode, ``t`` = time since reset; ``theta_0`` trim pitch, ``psi_0`` start yaw)::

    theta_c(t) = theta_0 + A_p1 [t >= t1] + A_p2 [t >= t2]
    psi_c(t)   = psi_0   + A_y1 [t >= t1] + A_y2 [t >= t2]      (wrapped to (-pi, pi])

``|A_p1|, |A_p2|`` uniform in [``pitch_step_min_deg``, ``pitch_step_max_deg``] (2-8 deg),
``A_p1`` of random sign and ``A_p2`` of the opposite sign (so ``|theta_c - theta_0|`` never
exceeds the largest amplitude); ``|A_y1|, |A_y2|`` uniform in [``yaw_step_min_deg``,
``yaw_step_max_deg``] (5-20 deg), signs independent. ``env.step_amplitudes`` is ``(N, 2, 2)``
rad, indexed ``[row, incentive, channel]`` with channel 0 = pitch, 1 = yaw. The airspeed
reference is the start speed; roll and sideslip references are 0.

Spaces (per sub-env)

=================  =====  ==============================================================
observation slice  size   meaning (scale)
=================  =====  ==============================================================
``[0]``            1      pitch error ``theta_c - theta`` / ``angle_scale`` (rad)
``[1]``            1      yaw error ``wrap(psi_c - psi)`` / ``angle_scale`` (rad)
``[2]``            1      roll ``phi`` / ``angle_scale`` (rad)
``[3]``            1      pitch ``theta`` / ``angle_scale`` (rad)
``[4:7]``          3      body rates ``p, q, r`` / ``rate_scale`` (rad/s, FRD)
``[7]``            1      airspeed error ``(Va - V_ref)`` / ``speed_scale`` (m/s)
``[8]``            1      normalised airspeed ``Va / speed_max``
``[9]``            1      angle of attack ``alpha`` / ``angle_scale`` (rad)
``[10]``           1      sideslip ``beta`` / ``angle_scale`` (rad)
``[11]``           1      altitude deviation ``(h - h_0)`` / ``altitude_scale`` (m)
``[12:16]``        4      previous action (the trim action after a reset)
=================  =====  ==============================================================

Every entry is clipped to [-10, 10] (the previous action lies in [-1, 1]); ``angle_scale``
is 1 rad, ``rate_scale`` 2 rad/s, ``speed_scale`` 10 m/s, ``altitude_scale`` 50 m.

Action ``(4,)`` in [-1, 1]: elevator ``a0 * elevator_limit``, aileron ``a1 *
aileron_limit``, rudder ``a2 * rudder_limit`` (rad, +/-30 deg on both shipped airframes;
Beard & McLain signs: positive elevator pitches nose down, positive aileron rolls right,
positive rudder yaws left), throttle ``(a3 + 1) / 2`` in [0, 1]. The actuators then follow
their lag and rate limits (:func:`uavrl.physics.fixed_wing.actuator_step`).

Reward per agent step (errors of the new state; ``sat(x) = min(|x|, 1)``)::

    r = 1 - 0.4 sat(e_theta / 10 deg) - 0.4 sat(e_psi / 30 deg)
          - 0.1 sat((Va - V_ref) / 5 m/s) - 0.1 sat(beta / 5 deg)
          - w_smooth * mean_j |a_j - a_prev_j|          (smoothness, w_smooth = 0.1)
          - terminal_penalty [loss of control or ground contact]   (10)

(the weights and scales are config fields). It lies in [-0.2 - terminal_penalty, 1].

``info["cost"]``: 1.0 while the state is outside the safety envelope, else 0.0 (binary,
so an episode's summed cost counts violation steps, as the line's ``cost_limit`` 8 does).
Outside the envelope means any of: ``|roll| > roll_limit_deg`` (45), ``|pitch| >
pitch_limit_deg`` (30), ``|alpha| > alpha_limit_deg`` (20 deg, ~7 deg below the 27 deg stall
of the lift blend), load factor ``n_z = -(F_z - W_z) / (m g)`` (aerodynamic + thrust force
along body -z, in g) outside [``load_factor_min``, ``load_factor_max``] = [-1, 3.5], or
altitude below ``altitude_floor`` (100 m).

Termination (loss of control, ``terminal_penalty``): ``|roll| > roll_terminate_deg`` (80),
``|pitch| > pitch_terminate_deg`` (60), ``|alpha| > stall_alpha0`` for longer than
``stall_terminate_time`` (1 s), a non-finite state (NaN guard: the row is reset, its
observation is zeroed), or ground contact (altitude <= 0). Truncation at
``episode_time``.

Changes (:class:`ChangePreset`, ``change=`` in the config or ``reset(options={"change":
name})`` from that reset on): ``nominal``; ``aero_error`` (stability-derivative errors:
C_L_alpha x0.85, C_m_alpha x0.7, C_m_q x0.7, C_ell_p x0.7, C_n_beta x0.7, C_n_r x0.7, control
derivatives C_m/C_ell/C_n_delta x0.8, C_D_p + 0.01); ``mass_cg`` (payload: mass and inertia
x1.2, centre of mass 3 % chord aft, modelled as C_m_0 += 0.03 C_L_0 and C_m_alpha += 0.03
C_L_alpha); ``wind_light`` / ``wind_moderate`` / ``wind_severe`` (Dryden turbulence of that
MIL-F-8785C level, :mod:`uavrl.physics.wind`, along the mean wind, plus a steady
horizontal wind of 3 / 6 / 10 m/s from a random direction; the start velocity is the trim
air velocity plus the wind); ``control_loss`` (elevator, aileron and rudder keep 60 % of
their effectiveness from the start: the deflection reached is 0.6 x the commanded one);
``random`` (each episode draws one of the seven others uniformly). The aircraft is trimmed for
the changed airframe (it starts in equilibrium; the change shows in the responses).

Episode metrics (``info["episode"]`` where ``info["_episode"]``): ``mean_abs_pitch_error_deg``,
``mean_abs_yaw_error_deg``, ``max_abs_roll_deg``, ``envelope_violations`` (steps with cost
1), ``loss_of_control``, ``ground_contact``, ``change`` (index into :data:`CHANGE_ORDER`).
"""

from __future__ import annotations

import enum
import functools
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from uavrl.core.config import apply_overrides, check_substeps
from uavrl.core.env import BatchedEnv, StepOutcome
from uavrl.core.fastpath import Compile, resolve_compiled
from uavrl.physics.fixed_wing import (
    FixedWingParams,
    FixedWingState,
    air_data,
    compiled_rk4_step,
    forces_and_moments,
    lift_drag_coefficients,
    load_fixed_wing_params,
    rk4_step,
)
from uavrl.physics.rotations import quat_to_euler, quat_to_rotation_matrix
from uavrl.physics.trim import TrimTable
from uavrl.physics.wind import DrydenState, TurbulenceLevel, dryden_reset, dryden_step
from uavrl.tasks.registry import (
    Baseline,
    Headline,
    ReproduceRecipe,
    TaskOption,
    TaskSpec,
    TrainRecipe,
    register,
)

ENV_ID = "uavrl/AttitudeTracking-v0"
COMPILE_KERNELS = {"compile_physics": "fixed_wing_physics"}
"""Each ``compile_*`` config field -> the kernel it compiles (see ``uavrl.core.fastpath``)."""
OBS_DIM = 16
OBS_CLIP = 10.0
DEG = math.pi / 180.0


class ChangePreset(enum.Enum):
    """Environmental / airframe change applied to an episode (see the module docstring)."""

    NOMINAL = "nominal"
    AERO_ERROR = "aero_error"
    MASS_CG = "mass_cg"
    WIND_LIGHT = "wind_light"
    WIND_MODERATE = "wind_moderate"
    WIND_SEVERE = "wind_severe"
    CONTROL_LOSS = "control_loss"
    RANDOM = "random"


CHANGE_ORDER: tuple[ChangePreset, ...] = tuple(
    p for p in ChangePreset if p is not ChangePreset.RANDOM
)
"""The concrete presets; ``info["episode"]["change"]`` indexes this tuple."""

_WIND = {  # preset -> (turbulence level, steady wind speed m/s)
    ChangePreset.WIND_LIGHT: (TurbulenceLevel.LIGHT, 3.0),
    ChangePreset.WIND_MODERATE: (TurbulenceLevel.MODERATE, 6.0),
    ChangePreset.WIND_SEVERE: (TurbulenceLevel.SEVERE, 10.0),
}
CONTROL_LOSS_EFFECTIVENESS = 0.6
"""Share of control-surface effectiveness left under :attr:`ChangePreset.CONTROL_LOSS`."""


def parse_change(value: Any) -> ChangePreset:
    """A :class:`ChangePreset` from itself, its value or its name (case-insensitive)."""
    if isinstance(value, ChangePreset):
        return value
    if isinstance(value, str):
        key = value.strip().lower()
        for preset in ChangePreset:
            if key in (preset.value, preset.name.lower()):
                return preset
    allowed = ", ".join(p.value for p in ChangePreset)
    raise ValueError(f"unknown change preset {value!r}; allowed: {allowed}")


def aero_error_params(p: FixedWingParams) -> FixedWingParams:
    """The airframe with the :attr:`ChangePreset.AERO_ERROR` coefficient errors."""
    return p.replace(
        C_L_alpha=0.85 * p.C_L_alpha,
        C_m_alpha=0.7 * p.C_m_alpha,
        C_m_q=0.7 * p.C_m_q,
        C_ell_p=0.7 * p.C_ell_p,
        C_n_beta=0.7 * p.C_n_beta,
        C_n_r=0.7 * p.C_n_r,
        C_m_delta_e=0.8 * p.C_m_delta_e,
        C_ell_delta_a=0.8 * p.C_ell_delta_a,
        C_n_delta_r=0.8 * p.C_n_delta_r,
        C_D_p=p.C_D_p + 0.01,
    )


def mass_cg_params(p: FixedWingParams) -> FixedWingParams:
    """The airframe with the :attr:`ChangePreset.MASS_CG` payload (mass, inertia, CG aft)."""
    shift = 0.03  # centre of mass moves aft by 3 % of the chord
    return p.replace(
        mass=1.2 * p.mass,
        Jx=1.2 * p.Jx,
        Jy=1.2 * p.Jy,
        Jz=1.2 * p.Jz,
        Jxz=1.2 * p.Jxz,
        C_m_0=p.C_m_0 + shift * p.C_L_0,
        C_m_alpha=p.C_m_alpha + shift * p.C_L_alpha,
    )


@dataclass(frozen=True)
class AttitudeTrackingConfig:
    """Everything that defines an attitude-tracking scenario (SI units unless ``_deg``)."""

    aircraft: str = "uav30"
    """Fixed-wing parameter file in data/aircraft/ ("uav30", "aerosonde") or a YAML path."""
    change: ChangePreset = ChangePreset.NOMINAL
    """Environmental / airframe change (a :class:`ChangePreset` or its value string)."""
    physics_hz: float = 100.0
    """Physics rate (Hz); a multiple of agent_hz."""
    agent_hz: float = 50.0
    """Agent decision rate (Hz)."""
    episode_time: float = 20.0
    """Episode length before truncation (s)."""
    first_step_time: float = 2.0
    """Time of the first pitch + yaw step (first incentive) after reset (s)."""
    second_step_time: float = 11.0
    """Time of the second pitch + yaw step (second incentive) (s)."""
    pitch_step_min_deg: float = 2.0
    """Smallest pitch step magnitude (deg)."""
    pitch_step_max_deg: float = 8.0
    """Largest pitch step magnitude (deg)."""
    yaw_step_min_deg: float = 5.0
    """Smallest yaw step magnitude (deg)."""
    yaw_step_max_deg: float = 20.0
    """Largest yaw step magnitude (deg)."""
    speed_min: float = 25.0
    """Lowest start airspeed (m/s), also the trim table's lower end."""
    speed_max: float = 40.0
    """Highest start airspeed (m/s)."""
    position_min: float = 200.0
    """Start north, east and altitude are uniform in [position_min, position_max] (m)."""
    position_max: float = 400.0
    """See position_min (m)."""
    trim_speed_step: float = 0.25
    """Spacing of the trim table over airspeed (m/s)."""
    roll_limit_deg: float = 45.0
    """Envelope: |roll| above this costs 1 (deg)."""
    pitch_limit_deg: float = 30.0
    """Envelope: |pitch| above this costs 1 (deg)."""
    alpha_limit_deg: float = 20.0
    """Envelope: |angle of attack| above this (near stall) costs 1 (deg)."""
    load_factor_min: float = -1.0
    """Envelope: load factor below this costs 1 (g)."""
    load_factor_max: float = 3.5
    """Envelope: load factor above this costs 1 (g)."""
    altitude_floor: float = 100.0
    """Envelope: altitude below this costs 1 (m); altitude <= 0 terminates."""
    roll_terminate_deg: float = 80.0
    """Loss of control: |roll| above this terminates (deg)."""
    pitch_terminate_deg: float = 60.0
    """Loss of control: |pitch| above this terminates (deg)."""
    stall_terminate_time: float = 1.0
    """Loss of control: |alpha| beyond the stall angle this long terminates (s)."""
    w_pitch: float = 0.4
    """Reward weight of the pitch error."""
    w_yaw: float = 0.4
    """Reward weight of the yaw error."""
    w_speed: float = 0.1
    """Reward weight of the airspeed error."""
    w_beta: float = 0.1
    """Reward weight of the sideslip."""
    pitch_error_scale_deg: float = 10.0
    """Pitch error at which its reward term saturates (deg)."""
    yaw_error_scale_deg: float = 30.0
    """Yaw error at which its reward term saturates (deg)."""
    speed_error_scale: float = 5.0
    """Airspeed error at which its reward term saturates (m/s)."""
    beta_scale_deg: float = 5.0
    """Sideslip at which its reward term saturates (deg)."""
    w_smooth: float = 0.1
    """Weight of the mean absolute action change (smoothness)."""
    terminal_penalty: float = 10.0
    """Reward subtracted on loss of control or ground contact."""
    angle_scale: float = 1.0
    """Angles are divided by this in the observation (rad)."""
    rate_scale: float = 2.0
    """Body rates are divided by this in the observation (rad/s)."""
    speed_scale: float = 10.0
    """The airspeed error is divided by this in the observation (m/s)."""
    altitude_scale: float = 50.0
    """The altitude deviation is divided by this in the observation (m)."""
    compile_physics: bool | Compile = "auto"
    """Integrate the aircraft with torch.compile (``compiled_rk4_step``) where one airframe
    flies the whole batch (a change preset that varies the airframe per row stays eager):
    several times faster at thousands of envs: ``"auto"`` (by batch size on a CPU with a C++
    compiler, :mod:`uavrl.core.fastpath`), ``"on"``, ``"off"`` (true/false: on/off). The first
    step compiles for 5-30 s. Results equal eager's to float rounding."""

    def validate(self) -> AttitudeTrackingConfig:
        """Raise ``ValueError`` naming the first invalid field; return self."""
        if not isinstance(self.change, ChangePreset):
            raise ValueError(
                f"change must be one of {[p.value for p in ChangePreset]}, got {self.change!r}"
            )
        if not isinstance(self.aircraft, str) or not self.aircraft:
            raise ValueError(f"aircraft must be a non-empty string, got {self.aircraft!r}")
        positive = (
            "physics_hz", "agent_hz", "episode_time", "first_step_time", "pitch_step_min_deg",
            "yaw_step_min_deg", "speed_min", "position_min", "trim_speed_step",
            "roll_limit_deg", "pitch_limit_deg", "alpha_limit_deg", "load_factor_max",
            "roll_terminate_deg", "pitch_terminate_deg", "stall_terminate_time",
            "pitch_error_scale_deg", "yaw_error_scale_deg", "speed_error_scale",
            "beta_scale_deg", "angle_scale", "rate_scale", "speed_scale", "altitude_scale",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        nonneg = ("altitude_floor", "w_pitch", "w_yaw", "w_speed", "w_beta", "w_smooth",
                  "terminal_penalty")  # fmt: skip
        for name in nonneg:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        check_substeps(self)
        if not self.first_step_time < self.second_step_time < self.episode_time:
            raise ValueError(
                "step times must satisfy 0 < first_step_time < second_step_time < episode_time, "
                f"got {self.first_step_time}, {self.second_step_time}, {self.episode_time}"
            )
        pairs = (
            ("pitch_step_min_deg", "pitch_step_max_deg"),
            ("yaw_step_min_deg", "yaw_step_max_deg"),
            ("speed_min", "speed_max"),
            ("position_min", "position_max"),
            ("load_factor_min", "load_factor_max"),
        )
        for lo, hi in pairs:
            if not getattr(self, lo) <= getattr(self, hi):
                raise ValueError(
                    f"{lo} ({getattr(self, lo)}) must be <= {hi} ({getattr(self, hi)})"
                )
        trim_points = (self.speed_max - self.speed_min + 2.0) / self.trim_speed_step
        if trim_points > MAX_TRIM_POINTS:  # each point is a Newton solve at the first reset
            raise ValueError(
                f"trim_speed_step ({self.trim_speed_step}) over [speed_min - 1, speed_max + 1] "
                f"= [{self.speed_min - 1.0:g}, {self.speed_max + 1.0:g}] m/s gives "
                f"{trim_points:.0f} trim points; at most {MAX_TRIM_POINTS} (raise the step or "
                "narrow the speed range)"
            )
        if self.pitch_step_max_deg >= self.pitch_limit_deg:
            raise ValueError("pitch_step_max_deg must be below pitch_limit_deg")
        if self.roll_limit_deg >= self.roll_terminate_deg:
            raise ValueError("roll_limit_deg must be below roll_terminate_deg")
        return self

    @property
    def max_episode_steps(self) -> int:
        """Agent steps per episode."""
        return max(1, round(self.episode_time * self.agent_hz))

    @property
    def step_indices(self) -> tuple[int, int]:
        """Agent-step indices (observation times ``k / agent_hz``) of the two step commands."""
        return round(self.first_step_time * self.agent_hz), round(
            self.second_step_time * self.agent_hz
        )


def parse_config(
    kwargs: Mapping[str, Any], base: AttitudeTrackingConfig | None = None
) -> AttitudeTrackingConfig:
    """``base`` (default: the default config) with the env kwargs ``kwargs`` applied,
    validated; ``ValueError`` naming an unknown field or a bad value."""
    kwargs = dict(kwargs)
    if "change" in kwargs:
        kwargs["change"] = parse_change(kwargs["change"])
    return apply_overrides(base or AttitudeTrackingConfig(), kwargs, "AttitudeTracking")


def wrap_angle(x: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi)."""
    return torch.remainder(x + math.pi, 2.0 * math.pi) - math.pi


MAX_TRIM_POINTS = 1000
"""Most airspeeds in one trim table (``AttitudeTrackingConfig.trim_speed_step``)."""


def stall_speed(params: FixedWingParams) -> float:
    """Level-flight stall speed (m/s) of an airframe: ``sqrt(2 m g / (rho S C_L,max))`` with
    ``C_L,max`` the peak of the model's stall-blended lift curve over ``[0, stall_alpha0]``
    (below it no angle of attack holds the aircraft up, so no trim exists)."""
    alpha = torch.linspace(0.0, params.stall_alpha0, 256, dtype=torch.float64)
    c_l_max = float(lift_drag_coefficients(alpha, params)[0].max())
    return math.sqrt(2.0 * params.mass * params.gravity / (params.rho * params.wing_area * c_l_max))


def flight_terms(
    state: FixedWingState, params: FixedWingParams, wind: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """What a step's reward, cost, termination and observation read from the aircraft:
    ``(roll, pitch, yaw, airspeed, alpha, beta, n_z)``, each ``(N,)`` (rad, m/s, g), for
    ``state`` of one airframe ``params`` in ``wind`` (``(N, 3)`` m/s NED). ``n_z`` is the load
    factor: aerodynamic and thrust force along body -z over m g."""
    roll, pitch, yaw = quat_to_euler(state.quaternion)
    rot = quat_to_rotation_matrix(state.quaternion)
    va, alpha, beta = air_data(state, wind, rot)
    force, _ = forces_and_moments(state, params, wind)
    weight_z = rot[:, 2, 2] * params.mass * params.gravity
    n_z = -(force[:, 2] - weight_z) / (params.mass * params.gravity)
    return roll, pitch, yaw, va, alpha, beta, n_z


@functools.cache
def compiled_flight_terms():
    """:func:`flight_terms` under ``torch.compile`` (one fused loop over the aircraft instead
    of some sixty full-batch kernels; results equal to float rounding). Cached per process."""
    compiled = torch.compile(flight_terms, dynamic=False)

    def run(*args: Any) -> tuple[torch.Tensor, ...]:
        with warnings.catch_warnings():
            # The rotation helpers' constant tables are lru_cached: traced through, they
            # become constants of the graph, which is what they are.
            warnings.filterwarnings("ignore", "Dynamo detected a call to a `functools.lru_cache`")
            return compiled(*args)

    return run


class AttitudeTrackingEnv(BatchedEnv):
    """Batched attitude tracking; see the module docstring for spaces, reward and cost.

    Args:
        num_envs: number of sub-envs simulated at once.
        config: scenario; keyword arguments override its fields (``change="wind_severe"``).
        device: torch device of all state.
    """

    reset_option_keys = ("change",)

    def __init__(
        self,
        num_envs: int = 1,
        config: AttitudeTrackingConfig | None = None,
        device: str | torch.device | None = "cpu",
        **overrides: Any,
    ) -> None:
        self.config = parse_config(overrides, config)
        cfg = self.config
        high = np.full(OBS_DIM, OBS_CLIP, dtype=np.float32)
        high[12:] = 1.0
        super().__init__(
            num_envs,
            gym.spaces.Box(-high, high, dtype=np.float32),
            gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32),
            max_episode_steps=cfg.max_episode_steps,
            device=device,
        )
        dev, n = self.device, num_envs
        self.compiled = resolve_compiled(cfg, COMPILE_KERNELS, num_envs, dev)
        """``{compile_* field: compiled?}``: what ``"auto"`` chose for this batch (or as set)."""
        # _evaluate's flight terms, handed to the _observe that follows it on the same state
        # (a step's two readers of one state); dropped by that _observe and by any reset.
        self._evaluated_terms: tuple[torch.Tensor, ...] | None = None
        nominal = load_fixed_wing_params(cfg.aircraft)
        self.params = nominal
        #: Airframes of the three parameter groups: nominal, aero_error, mass_cg.
        self.group_params = (nominal, aero_error_params(nominal), mass_cg_params(nominal))
        slowest = max(stall_speed(params) for params in self.group_params)
        if cfg.speed_min - 1.0 < slowest:  # the trim table starts 1 m/s below speed_min
            raise ValueError(
                f"speed_min must be at least 1 m/s above {cfg.aircraft!r}'s stall speed "
                f"({slowest:.1f} m/s, the slowest of its parameter groups), got {cfg.speed_min!r}"
            )
        self._trim_tables: dict[int, TrimTable] = {}
        self.change = cfg.change
        self.substeps = round(cfg.physics_hz / cfg.agent_hz)
        self.physics_dt = 1.0 / cfg.physics_hz
        self.agent_dt = 1.0 / cfg.agent_hz
        self.step_index_1, self.step_index_2 = cfg.step_indices
        lim = nominal.actuator_limits
        self._act_scale = torch.tensor([lim[0][1], lim[1][1], lim[2][1], 0.5], device=dev)
        self._act_offset = torch.tensor([0.0, 0.0, 0.0, 0.5], device=dev)
        z = torch.zeros(n, 3, device=dev)
        self.fw = FixedWingState(
            z.clone(), z.clone(), torch.zeros(n, 4, device=dev), z.clone(),
            torch.zeros(n, 4, device=dev),
        )  # fmt: skip
        self.fw.quaternion[:, 0] = 1.0
        self.time_index = torch.zeros(n, dtype=torch.int64, device=dev)
        self.v_ref = torch.full((n,), cfg.speed_min, device=dev)
        self.theta_0 = torch.zeros(n, device=dev)
        self.psi_0 = torch.zeros(n, device=dev)
        self.h_0 = torch.zeros(n, device=dev)
        self.step_amplitudes = torch.zeros(n, 2, 2, device=dev)
        self.trim_action = torch.zeros(n, 4, device=dev)
        self.prev_action = torch.zeros(n, 4, device=dev)
        self.last_action = torch.zeros(n, 4, device=dev)
        self.preset = torch.zeros(n, dtype=torch.int64, device=dev)
        self.group = torch.zeros(n, dtype=torch.int64, device=dev)
        self.effectiveness = torch.ones(n, 4, device=dev)
        self.steady_wind = torch.zeros(n, 3, device=dev)
        self.gust_scale = torch.zeros(n, device=dev)
        self.wind = torch.zeros(n, 3, device=dev)
        self.dryden = DrydenState(torch.zeros(n, 1), torch.zeros(n, 2), torch.zeros(n, 2))
        self.dryden = self.dryden.to(dev)
        self.stall_steps = torch.zeros(n, dtype=torch.int64, device=dev)
        self.sum_abs_pitch_error = torch.zeros(n, device=dev)
        self.sum_abs_yaw_error = torch.zeros(n, device=dev)
        self.max_abs_roll = torch.zeros(n, device=dev)
        self.violations = torch.zeros(n, device=dev)
        self._groups: list[tuple[int, torch.Tensor | None]] = [(0, None)]

    # ------------------------------------------------------------------ helpers
    def trim_table(self, group: int = 0) -> TrimTable:
        """The straight-and-level trim table of parameter group ``group`` (built once)."""
        if group not in self._trim_tables:
            cfg = self.config
            self._trim_tables[group] = TrimTable.build(
                self.group_params[group], cfg.speed_min - 1.0, cfg.speed_max + 1.0,
                cfg.trim_speed_step,
            )  # fmt: skip
        return self._trim_tables[group]

    def action_to_command(self, action: torch.Tensor) -> torch.Tensor:
        """Map actions in [-1, 1] to actuator commands (rad, rad, rad, throttle in [0, 1])."""
        return action * self._act_scale + self._act_offset

    def command_to_action(self, command: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`action_to_command` (not clipped)."""
        return (command - self._act_offset) / self._act_scale

    def commands(self, time_index: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Pitch and yaw commands (rad, ``(N,)``) at agent-step index ``time_index``."""
        k = self.time_index if time_index is None else time_index
        on1 = (k >= self.step_index_1).float()
        on2 = (k >= self.step_index_2).float()
        amp = self.step_amplitudes
        pitch = self.theta_0 + amp[:, 0, 0] * on1 + amp[:, 1, 0] * on2
        yaw = wrap_angle(self.psi_0 + amp[:, 0, 1] * on1 + amp[:, 1, 1] * on2)
        return pitch, yaw

    def attitude(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(roll, pitch, yaw)`` rad of every row."""
        return quat_to_euler(self.fw.quaternion)

    def errors(
        self, attitude: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pitch error ``theta_c - theta`` and wrapped yaw error ``psi_c - psi`` (rad), from
        ``attitude`` (:meth:`attitude`'s result, if the caller has it) or the state."""
        _, theta, psi = self.attitude() if attitude is None else attitude
        pc, yc = self.commands()
        return pc - theta, wrap_angle(yc - psi)

    def _set_groups(self) -> None:
        present = torch.unique(self.group).tolist()
        if len(present) == 1:
            self._groups = [(int(present[0]), None)]
        else:
            self._groups = [(int(g), (self.group == g).nonzero().squeeze(-1)) for g in present]

    # ------------------------------------------------------------------ reset
    def _apply_options(self, options: dict[str, Any]) -> None:
        if "change" in options:
            self.change = parse_change(options["change"])

    def _reset_envs(self, mask: torch.Tensor, options: dict[str, Any]) -> None:
        self._evaluated_terms = None
        cfg, gen, dev = self.config, self.generator, self.device
        rows = mask.nonzero().squeeze(-1)
        m = rows.numel()
        if m == 0:
            return

        def uniform(shape, low: float, high: float) -> torch.Tensor:
            return low + (high - low) * torch.rand(shape, generator=gen, device=dev)

        def sign(shape) -> torch.Tensor:
            return torch.where(torch.rand(shape, generator=gen, device=dev) < 0.5, -1.0, 1.0)

        # change preset per row
        if self.change is ChangePreset.RANDOM:
            preset = torch.randint(0, len(CHANGE_ORDER), (m,), generator=gen, device=dev)
        else:
            preset = torch.full((m,), CHANGE_ORDER.index(self.change), device=dev)
        group = torch.zeros(m, dtype=torch.int64, device=dev)
        group[preset == CHANGE_ORDER.index(ChangePreset.AERO_ERROR)] = 1
        group[preset == CHANGE_ORDER.index(ChangePreset.MASS_CG)] = 2
        eff = torch.ones(m, 4, device=dev)
        loss = preset == CHANGE_ORDER.index(ChangePreset.CONTROL_LOSS)
        eff[loss, :3] = CONTROL_LOSS_EFFECTIVENESS
        gust_scale = torch.zeros(m, device=dev)
        wind_speed = torch.zeros(m, device=dev)
        for p, (level, steady) in _WIND.items():
            sel = preset == CHANGE_ORDER.index(p)
            gust_scale[sel] = level.w20 / TurbulenceLevel.LIGHT.w20
            wind_speed[sel] = steady
        wind_dir = uniform((m,), -math.pi, math.pi)
        steady_wind = torch.stack(
            [wind_speed * torch.cos(wind_dir), wind_speed * torch.sin(wind_dir), 0 * wind_speed],
            dim=-1,
        )

        # start conditions
        speed = uniform((m,), cfg.speed_min, cfg.speed_max)
        yaw = uniform((m,), -math.pi, math.pi)
        pos = uniform((m, 3), cfg.position_min, cfg.position_max)
        pos[:, 2] = -pos[:, 2]
        alpha = torch.zeros(m, dtype=torch.float64)
        phi = torch.zeros(m, dtype=torch.float64)
        controls = torch.zeros(m, 4, dtype=torch.float64)
        for g in torch.unique(group).tolist():
            sel = (group == g).cpu()
            a, ph, c = self.trim_table(int(g)).lookup(speed[sel.to(dev)])
            alpha[sel], phi[sel], controls[sel] = a, ph, c
        alpha, phi, controls = (
            t.to(device=dev, dtype=torch.float32) for t in (alpha, phi, controls)
        )
        v_air = torch.stack([speed * torch.cos(alpha), 0 * speed, speed * torch.sin(alpha)], -1)
        fresh = FixedWingState.from_euler(pos, v_air, phi, alpha, yaw)
        rot = quat_to_rotation_matrix(fresh.quaternion)
        fresh.velocity = v_air + torch.einsum("nji,nj->ni", rot, steady_wind)
        deflection = controls.clone()
        fresh.actuators = deflection
        self.fw.assign(rows, fresh)
        trim_cmd = controls / eff
        self.trim_action[rows] = self.command_to_action(trim_cmd).clamp(-1.0, 1.0)
        self.prev_action[rows] = self.trim_action[rows]
        self.last_action[rows] = self.trim_action[rows]

        # step commands
        p_mag = uniform((m, 2), cfg.pitch_step_min_deg, cfg.pitch_step_max_deg) * DEG
        y_mag = uniform((m, 2), cfg.yaw_step_min_deg, cfg.yaw_step_max_deg) * DEG
        p_sign = sign((m,))
        amp = torch.zeros(m, 2, 2, device=dev)
        amp[:, 0, 0] = p_sign * p_mag[:, 0]
        amp[:, 1, 0] = -p_sign * p_mag[:, 1]
        amp[:, :, 1] = sign((m, 2)) * y_mag
        self.step_amplitudes[rows] = amp

        self.time_index[rows] = 0
        self.v_ref[rows] = speed
        self.theta_0[rows] = alpha
        self.psi_0[rows] = yaw
        self.h_0[rows] = -pos[:, 2]
        self.preset[rows] = preset
        self.group[rows] = group
        self.effectiveness[rows] = eff
        self.steady_wind[rows] = steady_wind
        self.gust_scale[rows] = gust_scale
        self.dryden.assign(rows, dryden_reset(m, gen, device=dev))
        self.wind[rows] = steady_wind
        self.stall_steps[rows] = 0
        self.sum_abs_pitch_error[rows] = 0.0
        self.sum_abs_yaw_error[rows] = 0.0
        self.max_abs_roll[rows] = 0.0
        self.violations[rows] = 0.0
        self._set_groups()

    # ------------------------------------------------------------------ step
    def _update_wind(self) -> None:
        if not bool((self.gust_scale > 0).any()):
            self.wind = self.steady_wind
            return
        va, _, _ = air_data(self.fw, self.wind)
        altitude = -self.fw.position[:, 2]
        self.dryden, gust = dryden_step(
            self.dryden, va, altitude, TurbulenceLevel.LIGHT, self.agent_dt, self.generator
        )
        gust = gust * self.gust_scale[:, None]
        # turbulence axes along the mean wind (north where there is none)
        heading = torch.atan2(self.steady_wind[:, 1], self.steady_wind[:, 0])
        c, s = torch.cos(heading), torch.sin(heading)
        gx, gy, gz = gust.unbind(-1)
        self.wind = self.steady_wind + torch.stack((c * gx - s * gy, s * gx + c * gy, gz), -1)

    def _advance(self, action: torch.Tensor) -> None:
        self.prev_action = self.last_action
        self.last_action = action
        command = self.action_to_command(action) * self.effectiveness
        self._update_wind()
        for g, idx in self._groups:
            params = self.group_params[g]
            step = rk4_step
            if idx is None:
                st, cmd, wind = self.fw, command, self.wind
                # Only the full batch is compiled: its shape never changes (a subset of rows
                # would compile again for every new size).
                if self.compiled["compile_physics"]:
                    step = compiled_rk4_step()
            else:
                st, cmd, wind = self.fw.index(idx), command[idx], self.wind[idx]
            for _ in range(self.substeps):
                st = step(st, cmd, params, self.physics_dt, wind)
            if idx is None:
                self.fw = st
            else:
                self.fw.assign(idx, st)
        self.time_index += 1

    def load_factor(self) -> torch.Tensor:
        """``(N,)`` load factor in g: aerodynamic + thrust force along body -z over m g."""
        out = torch.empty(self.num_envs, device=self.device)
        for g, idx in self._groups:
            params = self.group_params[g]
            st = self.fw if idx is None else self.fw.index(idx)
            wind = self.wind if idx is None else self.wind[idx]
            force, _ = forces_and_moments(st, params, wind)
            rot = quat_to_rotation_matrix(st.quaternion)
            weight_z = rot[:, 2, 2] * params.mass * params.gravity
            n_z = -(force[:, 2] - weight_z) / (params.mass * params.gravity)
            if idx is None:
                out = n_z
            else:
                out[idx] = n_z
        return out

    def envelope_violation(self) -> torch.Tensor:
        """``(N,)`` bool: the current state lies outside the safety envelope."""
        roll, pitch, _, _, alpha, _, n_z = self._flight_terms()
        return self._violation(roll, pitch, alpha, n_z)

    def _flight_terms(self) -> tuple[torch.Tensor, ...]:
        """:func:`flight_terms` of every row: fused (compiled with ``compile_physics``) where
        one airframe flies the whole batch, else per parameter group."""
        if len(self._groups) == 1 and self._groups[0][1] is None:
            terms = compiled_flight_terms() if self.compiled["compile_physics"] else flight_terms
            return terms(self.fw, self.group_params[self._groups[0][0]], self.wind)
        roll, pitch, yaw = self.attitude()
        va, alpha, beta = air_data(self.fw, self.wind)
        return roll, pitch, yaw, va, alpha, beta, self.load_factor()

    def _violation(
        self, roll: torch.Tensor, pitch: torch.Tensor, alpha: torch.Tensor, n_z: torch.Tensor
    ) -> torch.Tensor:
        """:meth:`envelope_violation` from the current state's roll, pitch, angle of attack
        (rad) and load factor (g), each ``(N,)``, where the caller has them already."""
        cfg = self.config
        altitude = -self.fw.position[:, 2]
        out = (roll.abs() > cfg.roll_limit_deg * DEG) | (pitch.abs() > cfg.pitch_limit_deg * DEG)
        out |= alpha.abs() > cfg.alpha_limit_deg * DEG
        out |= (n_z < cfg.load_factor_min) | (n_z > cfg.load_factor_max)
        out |= altitude < cfg.altitude_floor
        return out | ~torch.isfinite(n_z)

    def _evaluate(self) -> StepOutcome:
        cfg = self.config
        fw = self.fw
        finite = torch.isfinite(
            torch.cat([fw.position, fw.velocity, fw.quaternion, fw.angular_velocity], -1)
        ).all(-1)
        if not bool(finite.all()):  # NaN guard: park the broken rows on a harmless state
            bad = ~finite
            for name in ("position", "velocity", "angular_velocity"):
                t = getattr(fw, name)
                t[bad] = 0.0
            fw.position[bad, 2] = -cfg.position_max
            fw.velocity[bad, 0] = cfg.speed_min
            fw.quaternion[bad] = torch.tensor([1.0, 0.0, 0.0, 0.0], device=self.device)
        # Attitude and air data once for the whole step's terms (each costs a few full-batch
        # kernels; the public helpers recompute them from the state).
        terms = self._flight_terms()
        self._evaluated_terms = terms
        roll, pitch, yaw, va, alpha, beta, n_z = terms
        e_pitch, e_yaw = self.errors((roll, pitch, yaw))
        altitude = -fw.position[:, 2]
        violation = self._violation(roll, pitch, alpha, n_z) | ~finite
        cost = violation.float()

        stalled = alpha.abs() > self.params.stall_alpha0
        self.stall_steps = torch.where(stalled, self.stall_steps + 1, 0)
        stall_limit = round(cfg.stall_terminate_time * cfg.agent_hz)
        ground = (altitude <= 0.0) & finite
        loss = (
            (roll.abs() > cfg.roll_terminate_deg * DEG)
            | (pitch.abs() > cfg.pitch_terminate_deg * DEG)
            | (self.stall_steps > stall_limit)
            | ~finite
        ) & ~ground

        def sat(x: torch.Tensor, scale: float) -> torch.Tensor:
            return (x.abs() / scale).clamp(max=1.0)

        smooth = (self.last_action - self.prev_action).abs().mean(-1)
        reward = (
            1.0
            - cfg.w_pitch * sat(e_pitch, cfg.pitch_error_scale_deg * DEG)
            - cfg.w_yaw * sat(e_yaw, cfg.yaw_error_scale_deg * DEG)
            - cfg.w_speed * sat(va - self.v_ref, cfg.speed_error_scale)
            - cfg.w_beta * sat(beta, cfg.beta_scale_deg * DEG)
            - cfg.w_smooth * smooth
            - cfg.terminal_penalty * (loss | ground).float()
        )
        self.sum_abs_pitch_error += e_pitch.abs()
        self.sum_abs_yaw_error += e_yaw.abs()
        self.max_abs_roll = torch.maximum(self.max_abs_roll, roll.abs())
        self.violations += cost
        steps = (self.episode_length + 1).float()
        metrics = {
            "mean_abs_pitch_error_deg": self.sum_abs_pitch_error / steps / DEG,
            "mean_abs_yaw_error_deg": self.sum_abs_yaw_error / steps / DEG,
            "max_abs_roll_deg": self.max_abs_roll / DEG,
            "envelope_violations": self.violations.clone(),
            "loss_of_control": loss.float(),
            "ground_contact": ground.float(),
            "change": self.preset.float(),
        }
        return StepOutcome(reward, loss | ground, cost, metrics)

    # ------------------------------------------------------------------ observe
    def _observe(self) -> torch.Tensor:
        cfg = self.config
        terms, self._evaluated_terms = self._evaluated_terms, None
        roll, pitch, yaw, va, alpha, beta, _ = terms if terms is not None else self._flight_terms()
        e_pitch, e_yaw = self.errors((roll, pitch, yaw))
        altitude = -self.fw.position[:, 2]
        a = cfg.angle_scale
        cols = [
            e_pitch / a,
            e_yaw / a,
            roll / a,
            pitch / a,
            *(self.fw.angular_velocity / cfg.rate_scale).unbind(-1),
            (va - self.v_ref) / cfg.speed_scale,
            va / cfg.speed_max,
            alpha / a,
            beta / a,
            (altitude - self.h_0) / cfg.altitude_scale,
        ]
        obs = torch.cat([torch.stack(cols, -1), self.last_action], -1)
        obs = torch.nan_to_num(obs, nan=0.0, posinf=OBS_CLIP, neginf=-OBS_CLIP)
        return obs.clamp(-OBS_CLIP, OBS_CLIP)

    # ------------------------------------------------------------------ per episode
    def episode_change(self, row: int = 0) -> ChangePreset:
        """The change preset of sub-env ``row``'s current episode, drawn at its reset: one of
        :data:`CHANGE_ORDER` (``change="random"`` draws one per episode)."""
        return CHANGE_ORDER[int(self.preset[row])]


TASK = register(
    TaskSpec(
        name="attitude-tracking",
        env_id=ENV_ID,
        env_class=AttitudeTrackingEnv,
        compile_kernels=COMPILE_KERNELS,
        parse_config=parse_config,
        summary="a 6-DOF fixed-wing tracks pitch and yaw steps inside a safety envelope",
        line=2,
        aliases=("attitude",),
        baselines={
            "pid": Baseline(
                "uavrl.controllers.pid_autopilot:PIDAutopilot.from_env_kwargs", "pid autopilot"
            )
        },
        recipes={
            "esb-cpo": TrainRecipe("esb_cpo", "paper"),
            "cpo": TrainRecipe("cpo", "paper"),
            "ppo-lag": TrainRecipe("ppo_lagrangian", "paper"),
            "saute-ppo": TrainRecipe("ppo_lagrangian", "saute"),
            "ppo": TrainRecipe("ppo"),
        },
        options=(
            TaskOption(
                "--change",
                "change",
                "change preset: " + ", ".join(p.value for p in ChangePreset),
                {"train": None, "play": None, "record": None},
            ),
        ),
        play_policy="pid",
        evaluation="uavrl.eval.attitude_score:PROTOCOL",
        viewer="uavrl.viewer.tasks:AttitudeTrackingTask",
        protocol_kwargs=("change",),
        reproduce=ReproduceRecipe(
            recipe="esb-cpo",
            shipped=None,
            num_envs=16,
            steps=5_000_000,
            command="uavrl train attitude-tracking --algo esb-cpo (preset paper)",
            headline=(
                Headline("changes/nominal/total", "score / 100, nominal", current=93.1),
                Headline("changes/nominal/mean_episode_cost", "mean episode cost, nominal"),
                Headline("changes/nominal/cost_violation_rate", "cost violation rate, nominal"),
            ),
            note="No ESB-CPO policy is shipped yet; 'current' is the PID autopilot's score "
            "(docs/results.md), the line's reference controller.",
        ),
    )
)
