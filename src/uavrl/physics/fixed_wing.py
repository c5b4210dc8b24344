"""Batched 6-DOF fixed-wing aircraft physics (Beard & McLain model, second-edition propeller).

Frames and units (DESIGN.md): world NED (x north, y east, z down; altitude = -z), body FRD
(x forward out of the nose, y out of the right wing, z down), SI units, radians inside.
``num_envs`` aircraft are simulated at once; every state tensor is ``(N, k)``. The functions
are dtype-agnostic (float32 for simulation, float64 for trim and linearisation): all
parameters are Python floats, so the computation follows the dtype of the state.

State (:class:`FixedWingState`): NED position, **body-frame** velocity ``(u, v, w)`` (the
ground velocity expressed in body FRD, as in Beard & McLain), the attitude quaternion (body
FRD -> world NED, scalar first, see :mod:`uavrl.physics.rotations`), body rates
``(p, q, r)`` and the actuator positions ``(elevator, aileron, rudder, throttle)``.

Model (:func:`forces_and_moments`), with ``Va, alpha, beta`` from the air-relative velocity
(:func:`air_data`: body velocity minus the wind rotated into the body frame), dynamic
pressure ``qbar = rho Va^2 / 2`` and nondimensional rates ``q c / (2 Va)``, ``p b / (2 Va)``,
``r b / (2 Va)``:

* Lift ``L = qbar S (C_L(alpha) + C_L_q q c/(2Va) + C_L_delta_e de)`` with the stall blend
  ``C_L(alpha) = (1 - s) (C_L_0 + C_L_alpha alpha) + s 2 sign(alpha) sin^2(alpha) cos(alpha)``,
  ``s = (1 + e^{-M (alpha - a0)} + e^{M (alpha + a0)}) /
  ((1 + e^{-M (alpha - a0)}) (1 + e^{M (alpha + a0)}))``.
* Drag ``D = qbar S (C_D(alpha) + C_D_q q c/(2Va) + C_D_delta_e de)``. With
  :attr:`DragModel.POLAR` (default; the form the published trim uses)
  ``C_D(alpha) = C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR)``, ``AR = b^2 / S``; with
  :attr:`DragModel.LINEAR` ``C_D(alpha) = C_D_0 + C_D_alpha alpha``.
* Lift and drag act in the stability frame: ``f_x = -D cos(alpha) + L sin(alpha)``,
  ``f_z = -D sin(alpha) - L cos(alpha)``.
* Side force, rolling, pitching and yawing moments: linear in ``beta``, the nondimensional
  rates and the control deflections (``C_Y_*``, ``C_ell_*``, ``C_m_*`` (with ``alpha``),
  ``C_n_*``), times ``qbar S``, ``qbar S b``, ``qbar S c``, ``qbar S b``.
  Sign conventions of Beard & McLain: a positive elevator gives a nose-down moment
  (``C_m_delta_e < 0``, so the trim elevator is negative); positive aileron rolls right.
* Propeller (second edition): the shaft speed ``Omega`` solves the motor/propeller torque
  balance ``KQ (V_in - KQ Omega) / R - KQ i0 = rho D^5 C_Q(J) Omega^2 / (4 pi^2)``,
  ``J = 2 pi Va / (Omega D)``, a quadratic in ``Omega`` (positive root; ``V_in = throttle *
  battery_voltage``); thrust ``rho D^4 C_T(J) Omega^2 / (4 pi^2)`` along body x and the
  propeller torque ``-Q`` about body x. The fits are expanded in ``Omega`` so there is no
  division by ``Omega``; ``Omega`` is clamped at >= 0 (a stopped propeller only drags).
* Gravity ``m g`` along world +z, rotated into the body frame.

Rigid body (:func:`derivatives`), with the Jxz cross inertia
(``J = [[Jx, 0, -Jxz], [0, Jy, 0], [-Jxz, 0, Jz]]``):
``p_ned' = R v``, ``v' = f / m - omega x v``, ``quat' = quat ⊗ (0, omega) / 2``,
``omega' = J^{-1} (M - omega x J omega)`` (the Gamma_1..8 form of Beard & McLain).

Actuators (inside :func:`rk4_step`): each command is clamped to its position limits; the
position follows a first-order lag with time constant ``tau`` (discretised exactly over the
step, ``tau = 0`` means no lag), and its change per step is bounded by the rate limit. The
new actuator positions are then held over the RK4 step of the rigid body (zero-order hold).

Limitations: no ground contact (tasks handle it), no propeller gyroscopic or slipstream
effects, aerodynamic reference point at the centre of mass, coefficients independent of
Mach and Reynolds numbers.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from uavrl.core.validation import finite_float
from uavrl.physics.batched_state import BatchedRows, components_contiguous, stack_components
from uavrl.physics.parameter_files import load_parameters
from uavrl.physics.rotations import (
    quat_from_euler,
    quat_mul,
    quat_to_rotation_matrix,
    quat_to_rotation_rows,
)

__all__ = [
    "ACTUATORS",
    "DragModel",
    "FixedWingParams",
    "FixedWingState",
    "actuator_step",
    "air_data",
    "derivatives",
    "forces_and_moments",
    "load_fixed_wing_params",
    "propeller",
    "rk4_step",
]

ACTUATORS = ("elevator", "aileron", "rudder", "throttle")
"""Order of the actuator columns in states and commands."""


class DragModel(enum.Enum):
    """Form of the drag coefficient's dependence on the angle of attack."""

    POLAR = "polar"
    """``C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR)`` (the published trim's form)."""
    LINEAR = "linear"
    """``C_D_0 + C_D_alpha alpha`` (the linear model's coefficients)."""


# ====================================================================== parameters
@dataclass(frozen=True)
class FixedWingParams:
    """Parameters of one airframe (shared by all envs). Every field is a float (SI, rad).

    Coefficient names follow Beard & McLain (``C_ell_*`` is the rolling moment). Rate
    derivatives are per unit nondimensional rate (``q c / (2 Va)``, ``p b / (2 Va)``, ...),
    angle derivatives per radian. Constructing validates every value (``ValueError`` naming
    the field) and precomputes the inertia constants ``Gamma_1..8``.
    """

    # ---- physical
    mass: float
    """kg, > 0."""
    Jx: float
    """kg m^2, roll inertia about body x."""
    Jy: float
    """kg m^2, pitch inertia about body y."""
    Jz: float
    """kg m^2, yaw inertia about body z."""
    Jxz: float
    """kg m^2, product of inertia (the tensor's (x, z) entry is ``-Jxz``)."""
    wing_area: float
    """m^2, reference area S, > 0."""
    span: float
    """m, wingspan b, > 0."""
    chord: float
    """m, mean aerodynamic chord c, > 0."""
    rho: float
    """kg/m^3, default air density (used when none is passed, and for trim), > 0."""
    oswald: float
    """Oswald efficiency e in (0, 1]."""
    gravity: float
    """m/s^2, >= 0."""
    # ---- longitudinal
    C_L_0: float
    C_L_alpha: float
    C_L_q: float
    C_L_delta_e: float
    C_D_0: float
    C_D_alpha: float
    C_D_p: float
    C_D_q: float
    C_D_delta_e: float
    C_m_0: float
    C_m_alpha: float
    C_m_q: float
    C_m_delta_e: float
    stall_M: float
    """Sharpness of the stall blend (1/rad), > 0."""
    stall_alpha0: float
    """rad, stall angle of the blend, > 0."""
    # ---- lateral
    C_Y_0: float
    C_Y_beta: float
    C_Y_p: float
    C_Y_r: float
    C_Y_delta_a: float
    C_Y_delta_r: float
    C_ell_0: float
    C_ell_beta: float
    C_ell_p: float
    C_ell_r: float
    C_ell_delta_a: float
    C_ell_delta_r: float
    C_n_0: float
    C_n_beta: float
    C_n_p: float
    C_n_r: float
    C_n_delta_a: float
    C_n_delta_r: float
    # ---- propulsion
    prop_diameter: float
    """m, > 0."""
    motor_KV: float
    """rpm/V, > 0 (``KQ = 60 / (2 pi KV)`` V s/rad)."""
    motor_resistance: float
    """ohm, > 0."""
    motor_no_load_current: float
    """A, >= 0."""
    battery_voltage: float
    """V at full throttle (cells x cell voltage), > 0."""
    C_Q2: float
    C_Q1: float
    C_Q0: float
    """Propeller torque fit ``C_Q(J) = C_Q2 J^2 + C_Q1 J + C_Q0``; ``C_Q0 > 0``."""
    C_T2: float
    C_T1: float
    C_T0: float
    """Propeller thrust fit ``C_T(J) = C_T2 J^2 + C_T1 J + C_T0``."""
    # ---- actuators
    elevator_limit: float
    """rad, |elevator| <= this, > 0."""
    aileron_limit: float
    """rad, > 0."""
    rudder_limit: float
    """rad, > 0."""
    surface_rate_limit: float
    """rad/s, bound on each control surface's rate, > 0."""
    surface_time_constant: float
    """s, first-order lag of the control surfaces, >= 0 (0: no lag)."""
    throttle_rate_limit: float
    """1/s, bound on the throttle's rate, > 0."""
    throttle_time_constant: float
    """s, first-order lag of the throttle, >= 0."""
    drag_model: DragModel = DragModel.POLAR
    """How ``C_D`` depends on ``alpha`` (a :class:`DragModel` or its value string)."""

    # ---- derived
    aspect_ratio: float = field(init=False, repr=False)
    """b^2 / S."""
    KQ: float = field(init=False, repr=False)
    """V s/rad (= N m/A), motor torque and back-EMF constant."""
    gammas: tuple[float, ...] = field(init=False, repr=False)
    """(Gamma_1, ..., Gamma_8) of Beard & McLain (eq. 3.13)."""

    def __post_init__(self) -> None:
        s = object.__setattr__
        for f in dataclasses.fields(self):
            if f.init and f.name != "drag_model":
                s(self, f.name, finite_float(f.name, getattr(self, f.name)))
        try:
            s(self, "drag_model", DragModel(self.drag_model))
        except ValueError as exc:
            choices = [m.value for m in DragModel]
            raise ValueError(
                f"drag_model must be one of {choices}, got {self.drag_model!r}"
            ) from exc
        positive = (
            "mass", "wing_area", "span", "chord", "rho", "stall_M", "stall_alpha0",
            "prop_diameter", "motor_KV", "motor_resistance", "battery_voltage", "C_Q0",
            "elevator_limit", "aileron_limit", "rudder_limit", "surface_rate_limit",
            "throttle_rate_limit",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("gravity", "motor_no_load_current", "C_D_p", "surface_time_constant",
                     "throttle_time_constant"):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.oswald <= 1:
            raise ValueError(f"oswald must be in (0, 1], got {self.oswald}")
        inertia = torch.tensor(
            [[self.Jx, 0.0, -self.Jxz], [0.0, self.Jy, 0.0], [-self.Jxz, 0.0, self.Jz]],
            dtype=torch.float64,
        )
        eig = torch.linalg.eigvalsh(inertia)
        if not bool((eig > 0).all()):
            raise ValueError(
                "inertia (Jx, Jy, Jz, Jxz) must be positive definite: the 3x3 tensor "
                f"[[Jx, 0, -Jxz], [0, Jy, 0], [-Jxz, 0, Jz]] has eigenvalues {eig.tolist()} "
                f"(Jx={self.Jx}, Jy={self.Jy}, Jz={self.Jz}, Jxz={self.Jxz})"
            )
        jx, jy, jz, jxz = self.Jx, self.Jy, self.Jz, self.Jxz
        g = jx * jz - jxz**2
        gammas = (
            jxz * (jx - jy + jz) / g,
            (jz * (jz - jy) + jxz**2) / g,
            jz / g,
            jxz / g,
            (jz - jx) / jy,
            jxz / jy,
            ((jx - jy) * jx + jxz**2) / g,
            jx / g,
        )
        s(self, "gammas", gammas)
        s(self, "aspect_ratio", self.span**2 / self.wing_area)
        s(self, "KQ", 60.0 / (2.0 * math.pi * self.motor_KV))

    @property
    def inertia(self) -> torch.Tensor:
        """(3, 3) float64 kg m^2, the inertia tensor about body FRD axes."""
        return torch.tensor(
            [[self.Jx, 0.0, -self.Jxz], [0.0, self.Jy, 0.0], [-self.Jxz, 0.0, self.Jz]],
            dtype=torch.float64,
        )

    @property
    def actuator_limits(self) -> tuple[tuple[float, float], ...]:
        """((lo, hi) per actuator in :data:`ACTUATORS` order): rad, rad, rad, throttle."""
        return (
            (-self.elevator_limit, self.elevator_limit),
            (-self.aileron_limit, self.aileron_limit),
            (-self.rudder_limit, self.rudder_limit),
            (0.0, 1.0),
        )

    def replace(self, **changes: Any) -> FixedWingParams:
        """A validated copy with some fields changed (e.g. ``mass=12.0``)."""
        return dataclasses.replace(self, **changes)


def load_fixed_wing_params(name_or_path: str | Path = "aerosonde") -> FixedWingParams:
    """Load a :class:`FixedWingParams` from YAML.

    Args:
        name_or_path: a shipped aircraft name (``uavrl/data/aircraft/<name>.yaml``:
            ``"aerosonde"``, ``"uav30"``) or a path to a YAML file.

    The YAML is a mapping holding every field of :class:`FixedWingParams` (all required
    except ``drag_model``) plus optional metadata keys (``name``, ``description``,
    ``source``, ``assumptions``, ``notes``, ``center_of_mass``).

    Raises:
        ValueError: unknown aircraft, missing or unknown field, invalid value (the message
            names the field).
    """
    return load_parameters(
        FixedWingParams,
        name_or_path,
        "aircraft",
        "aircraft",
        optional=("drag_model",),
        metadata=("center_of_mass",),
    )


# ====================================================================== state
@dataclass
class FixedWingState(BatchedRows):
    """Batched aircraft state; every field has leading dim ``num_envs``, one dtype."""

    position: torch.Tensor
    """(N, 3) m, CoM position in world NED (altitude = -z)."""
    velocity: torch.Tensor
    """(N, 3) m/s, CoM velocity relative to the ground, in body FRD: (u, v, w)."""
    quaternion: torch.Tensor
    """(N, 4) unit quaternion (w, x, y, z), body FRD -> world NED."""
    angular_velocity: torch.Tensor
    """(N, 3) rad/s, body rates (p, q, r) in body FRD."""
    actuators: torch.Tensor
    """(N, 4) actuator positions (elevator rad, aileron rad, rudder rad, throttle in [0, 1])."""

    @classmethod
    def from_euler(
        cls,
        position: torch.Tensor,
        velocity: torch.Tensor,
        roll: torch.Tensor,
        pitch: torch.Tensor,
        yaw: torch.Tensor,
        angular_velocity: torch.Tensor | None = None,
        actuators: torch.Tensor | None = None,
    ) -> FixedWingState:
        """Build a state from ZYX Euler angles.

        Args:
            position: (N, 3) m NED; velocity: (N, 3) m/s body FRD; roll, pitch, yaw: (N,)
            rad; angular_velocity: (N, 3) rad/s (zeros if None); actuators: (N, 4) (zeros
            if None). The dtype and device are those of ``position``.
        """
        n, dt, dev = position.shape[0], position.dtype, position.device
        quat = quat_from_euler(roll.to(dt), pitch.to(dt), yaw.to(dt)).to(dev)
        if angular_velocity is None:
            angular_velocity = torch.zeros(n, 3, dtype=dt, device=dev)
        if actuators is None:
            actuators = torch.zeros(n, 4, dtype=dt, device=dev)
        return cls(position, velocity.to(dt), quat, angular_velocity.to(dt), actuators.to(dt))


# ====================================================================== model
def _as_rows(x: torch.Tensor | float | None, ref: torch.Tensor, k: int) -> torch.Tensor | None:
    """``x`` as ``(N, k)`` or broadcastable ``(1, k)``/``(N, 1)`` tensor of ref's dtype."""
    if x is None:
        return None
    t = torch.as_tensor(x, dtype=ref.dtype, device=ref.device)
    if t.dim() == 0:
        return t.reshape(1, 1)
    if t.dim() == 1:
        return t.reshape(1, k) if t.shape[0] == k and k > 1 else t.reshape(-1, 1)
    return t


def air_data(
    state: FixedWingState,
    wind: torch.Tensor | None = None,
    rot: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Airspeed and aerodynamic angles.

    Args:
        state: N rows.
        wind: ``(N, 3)`` or ``(3,)`` m/s, velocity of the air in world NED (None: still air).
        rot: optional ``(N, 3, 3)`` ``R(state.quaternion)`` if already computed.

    Returns:
        ``(Va, alpha, beta)``, each ``(N,)``: airspeed m/s, angle of attack
        ``atan2(w_r, u_r)`` rad, sideslip ``asin(v_r / Va)`` rad (computed as
        ``atan2(v_r, sqrt(u_r^2 + w_r^2))``, finite at ``Va = 0``), with ``(u_r, v_r, w_r)``
        the air-relative velocity in body FRD.
    """
    vr = _relative_velocity(state, wind, rot)
    return _air_data(vr)


def _relative_velocity(state, wind, rot):
    v = state.velocity
    if wind is None:
        return v
    if rot is None:
        rot = quat_to_rotation_matrix(state.quaternion)
    w = _as_rows(wind, v, 3).expand_as(v)
    return v - torch.einsum("nji,nj->ni", rot.expand(v.shape[0], 3, 3), w)


def _air_data(vr: torch.Tensor):
    return _air_data_columns(*vr.unbind(-1))


def _air_data_columns(ur: torch.Tensor, vv: torch.Tensor, wr: torch.Tensor):
    uw2 = ur * ur + wr * wr
    va = torch.sqrt(uw2 + vv * vv)
    alpha = torch.atan2(wr, ur)
    beta = torch.atan2(vv, torch.sqrt(uw2))
    return va, alpha, beta


def lift_drag_coefficients(alpha: torch.Tensor, p: FixedWingParams):
    """Static ``C_L(alpha)`` (stall-blended) and ``C_D(alpha)``, each like ``alpha``."""
    m, a0 = p.stall_M, p.stall_alpha0
    # sigma = (1 + e1 + e2) / ((1 + e1)(1 + e2)) = 1/(1+e1) + 1/(1+e2) - 1/((1+e1)(1+e2)),
    # e1 = exp(-M (a - a0)), e2 = exp(M (a + a0)): written with sigmoids (no overflow).
    s1 = torch.sigmoid(m * (alpha - a0))  # 1 / (1 + e1)
    s2 = torch.sigmoid(-m * (alpha + a0))  # 1 / (1 + e2)
    sigma = s1 + s2 - s1 * s2
    linear = p.C_L_0 + p.C_L_alpha * alpha
    sa = torch.sin(alpha)
    flat = 2.0 * torch.sign(alpha) * sa * sa * torch.cos(alpha)
    c_l = torch.lerp(linear, flat, sigma)
    if p.drag_model is DragModel.POLAR:
        c_d = p.C_D_p + linear * linear / (math.pi * p.oswald * p.aspect_ratio)
    else:
        c_d = p.C_D_0 + p.C_D_alpha * alpha
    return c_l, c_d


def propeller(
    airspeed: torch.Tensor, throttle: torch.Tensor, params: FixedWingParams, rho
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Propeller thrust, torque and shaft speed (second-edition model of Beard & McLain).

    Args:
        airspeed: (N,) m/s. throttle: (N,) in [0, 1] (scales the battery voltage).
        params: airframe. rho: kg/m^3, float or (N,).

    Returns:
        ``(thrust N, torque N m, Omega rad/s)``, each (N,). Torque is the propeller's
        aerodynamic torque (it acts on the airframe as ``-torque`` about body x).
    """
    p = params
    d = p.prop_diameter
    two_pi = 2.0 * math.pi
    va = airspeed
    v_in = p.battery_voltage * throttle
    a = p.C_Q0 * d**5 / two_pi**2 * rho
    b = p.C_Q1 * d**4 / two_pi * rho * va + p.KQ**2 / p.motor_resistance
    c = (
        p.C_Q2 * d**3 * rho * va * va
        - (p.KQ / p.motor_resistance) * v_in
        + p.KQ * p.motor_no_load_current
    )
    disc = (b * b - 4.0 * a * c).clamp_min(0.0)
    omega = ((torch.sqrt(disc) - b) / (2.0 * a)).clamp_min(0.0)
    # rho D^4 C_T(J) Omega^2 / (4 pi^2) with J = 2 pi Va / (Omega D), expanded in Omega.
    thrust = rho * (
        p.C_T0 * d**4 / two_pi**2 * omega * omega
        + p.C_T1 * d**3 / two_pi * va * omega
        + p.C_T2 * d**2 * va * va
    )
    torque = rho * (
        p.C_Q0 * d**5 / two_pi**2 * omega * omega
        + p.C_Q1 * d**4 / two_pi * va * omega
        + p.C_Q2 * d**3 * va * va
    )
    return thrust, torque, omega


def _forces_moments(
    state: FixedWingState,
    rot: torch.Tensor,
    actuators: torch.Tensor,
    params: FixedWingParams,
    wind,
    rho,
):
    vr = _relative_velocity(state, wind, rot)
    force, moment = _forces_moments_columns(
        vr.unbind(-1),
        state.angular_velocity.unbind(-1),
        actuators.unbind(-1),
        rot[..., 2, :].unbind(-1),
        params,
        _rho_rows(rho, params, vr.dtype),
    )
    return torch.stack(force, dim=-1), torch.stack(moment, dim=-1)


def _rho_rows(rho, params: FixedWingParams, dtype: torch.dtype):
    """Density as a float or an ``(N,)`` tensor of ``dtype`` (``params.rho`` if None)."""
    if rho is None:
        return params.rho
    if isinstance(rho, torch.Tensor):
        return rho.to(dtype).reshape(-1)
    return rho


def _forces_moments_columns(vr, omega, actuators, down_body, params: FixedWingParams, rho):
    """Force and moment per component (the model of the module docstring).

    Args: ``vr = (u_r, v_r, w_r)`` air-relative velocity, body FRD, m/s; ``omega = (p, q, r)``
    rad/s; ``actuators = (de, da, dr, throttle)``; ``down_body`` the third row of ``R``
    (world down in body axes); each component ``(N,)``; ``rho`` float or ``(N,)`` kg/m^3.

    Returns: ``(force, moment)``, each 3 components ``(N,)``, body FRD, N and N m.
    """
    p = params
    va, alpha, beta = _air_data_columns(*vr)
    de, da, dr, dt = actuators
    pr, qr, rr = omega
    qbar_s = 0.5 * rho * p.wing_area * va * va  # qbar S, N
    # qbar S * (c / (2 Va)) = rho S c Va / 4: no division by Va.
    rate_c = 0.25 * rho * p.wing_area * p.chord * va * qr  # qbar S (q c / 2Va)
    rate_bp = 0.25 * rho * p.wing_area * p.span * va * pr
    rate_br = 0.25 * rho * p.wing_area * p.span * va * rr

    c_l, c_d = lift_drag_coefficients(alpha, p)
    lift = qbar_s * (c_l + p.C_L_delta_e * de) + p.C_L_q * rate_c
    drag = qbar_s * (c_d + p.C_D_delta_e * de) + p.C_D_q * rate_c
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    fx = -drag * ca + lift * sa
    fz = -drag * sa - lift * ca
    fy = (
        qbar_s * (p.C_Y_0 + p.C_Y_beta * beta + p.C_Y_delta_a * da + p.C_Y_delta_r * dr)
        + p.C_Y_p * rate_bp
        + p.C_Y_r * rate_br
    )
    ell = p.span * (
        qbar_s * (p.C_ell_0 + p.C_ell_beta * beta + p.C_ell_delta_a * da + p.C_ell_delta_r * dr)
        + p.C_ell_p * rate_bp
        + p.C_ell_r * rate_br
    )
    m = p.chord * (qbar_s * (p.C_m_0 + p.C_m_alpha * alpha + p.C_m_delta_e * de) + p.C_m_q * rate_c)
    n = p.span * (
        qbar_s * (p.C_n_0 + p.C_n_beta * beta + p.C_n_delta_a * da + p.C_n_delta_r * dr)
        + p.C_n_p * rate_bp
        + p.C_n_r * rate_br
    )
    thrust, torque, _ = propeller(va, dt, p, rho)
    mg = p.mass * p.gravity  # gravity R^T (0, 0, m g): the third row of R times m g
    force = (fx + thrust + down_body[0] * mg, fy + down_body[1] * mg, fz + down_body[2] * mg)
    return force, (ell - torque, m, n)


def forces_and_moments(
    state: FixedWingState,
    params: FixedWingParams,
    wind: torch.Tensor | None = None,
    rho: torch.Tensor | float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Total force and moment on each aircraft at the current actuator positions.

    Args:
        state: N rows (uses ``state.actuators`` as the control deflections and throttle).
        params: the airframe.
        wind: ``(N, 3)`` or ``(3,)`` m/s, air velocity in world NED; None for still air.
        rho: kg/m^3, a float or ``(N,)`` (e.g. from :func:`uavrl.physics.atmosphere.isa`);
            ``params.rho`` if None.

    Returns:
        ``(force, moment)``: ``(N, 3)`` N and ``(N, 3)`` N m in body FRD about the CoM;
        the force includes gravity, aerodynamics and thrust; the moment includes the
        aerodynamic moments and the propeller torque reaction.
    """
    rot = quat_to_rotation_matrix(state.quaternion)
    return _forces_moments(state, rot, state.actuators, params, wind, rho)


def _rigid_body_derivatives(state, rot, force, moment, params):
    p = params
    v = state.velocity
    omega = state.angular_velocity
    pr, qr, rr = omega.unbind(-1)
    ell, m, n = moment.unbind(-1)
    pos_dot = torch.einsum("nij,nj->ni", rot, v)
    vel_dot = force / p.mass - torch.linalg.cross(omega, v)
    zero = torch.zeros_like(pr)
    quat_dot = 0.5 * quat_mul(state.quaternion, torch.stack((zero, pr, qr, rr), dim=-1))
    omega_dot = torch.stack(_angular_acceleration((pr, qr, rr), (ell, m, n), p), dim=-1)
    return pos_dot, vel_dot, quat_dot, omega_dot


def _angular_acceleration(omega, moment, p: FixedWingParams):
    """``J^{-1} (M - omega x J omega)`` per component (Gamma form of Beard & McLain)."""
    g1, g2, g3, g4, g5, g6, g7, g8 = p.gammas
    pr, qr, rr = omega
    ell, m, n = moment
    p_dot = g1 * pr * qr - g2 * qr * rr + g3 * ell + g4 * n
    q_dot = g5 * pr * rr - g6 * (pr * pr - rr * rr) + m / p.Jy
    r_dot = g7 * pr * qr - g1 * qr * rr + g4 * ell + g8 * n
    return p_dot, q_dot, r_dot


def derivatives(
    state: FixedWingState,
    params: FixedWingParams,
    wind: torch.Tensor | None = None,
    rho: torch.Tensor | float | None = None,
) -> FixedWingState:
    """Time derivative of the state at the current actuator positions.

    Args: as :func:`forces_and_moments`.

    Returns:
        A :class:`FixedWingState` of derivatives: position (N, 3) m/s NED, velocity (N, 3)
        m/s^2 (of the body-frame components), quaternion (N, 4) 1/s, angular velocity
        (N, 3) rad/s^2, actuators zeros (their dynamics are discrete, see :func:`rk4_step`).
    """
    rot = quat_to_rotation_matrix(state.quaternion)
    force, moment = _forces_moments(state, rot, state.actuators, params, wind, rho)
    pos_d, vel_d, quat_d, om_d = _rigid_body_derivatives(state, rot, force, moment, params)
    return FixedWingState(pos_d, vel_d, quat_d, om_d, torch.zeros_like(state.actuators))


def _limits_tensor(params: FixedWingParams, ref: torch.Tensor):
    lims = torch.tensor(params.actuator_limits, dtype=ref.dtype, device=ref.device)
    return lims[:, 0], lims[:, 1]


def actuator_step(
    actuators: torch.Tensor, command: torch.Tensor, params: FixedWingParams, dt: float
) -> torch.Tensor:
    """Advance the actuators by ``dt``: clamp, first-order lag (exact), rate limit.

    Args:
        actuators: (N, 4) current positions (elevator, aileron, rudder rad; throttle).
        command: (N, 4) commanded positions, same order and units.
        params: airframe (limits, rates, time constants). dt: s.

    Returns:
        (N, 4) new positions, within the position limits.
    """
    lo, hi = _limits_tensor(params, actuators)
    cmd = torch.maximum(torch.minimum(command.to(actuators.dtype), hi), lo)

    def gain(tau: float) -> float:
        return 1.0 if tau <= 0 else -math.expm1(-dt / tau)

    gs, gt = gain(params.surface_time_constant), gain(params.throttle_time_constant)
    rs, rt = params.surface_rate_limit * dt, params.throttle_rate_limit * dt
    g = torch.tensor((gs, gs, gs, gt), dtype=actuators.dtype, device=actuators.device)
    rate = torch.tensor((rs, rs, rs, rt), dtype=actuators.dtype, device=actuators.device)
    delta = torch.maximum(torch.minimum((cmd - actuators) * g, rate), -rate)
    return torch.maximum(torch.minimum(actuators + delta, hi), lo)


def rk4_step(
    state: FixedWingState,
    command: torch.Tensor,
    params: FixedWingParams,
    dt: float = 0.01,
    wind: torch.Tensor | None = None,
    rho: torch.Tensor | float | None = None,
) -> FixedWingState:
    """Advance by one step of ``dt`` seconds (100 Hz by default).

    The actuators move first (:func:`actuator_step`), then the rigid body is integrated by
    classical RK4 with the new actuator positions, the wind and the density held over the
    step; the quaternion is renormalised at the end.

    Args:
        state: N rows. command: (N, 4) (elevator, aileron, rudder rad; throttle in [0, 1]).
        params: airframe. dt: s. wind: (N, 3) or (3,) m/s world NED, or None.
        rho: kg/m^3, float or (N,), or None for ``params.rho``.

    Returns:
        The new state (fresh tensors).
    """
    act = actuator_step(state.actuators, command, params, dt)

    def f(s: FixedWingState):
        rot = quat_to_rotation_matrix(s.quaternion)
        force, moment = _forces_moments(s, rot, act, params, wind, rho)
        return _rigid_body_derivatives(s, rot, force, moment, params)

    def shifted(k, h):
        return FixedWingState(
            state.position + h * k[0],
            state.velocity + h * k[1],
            state.quaternion + h * k[2],
            state.angular_velocity + h * k[3],
            act,
        )

    k1 = f(state)
    k2 = f(shifted(k1, 0.5 * dt))
    k3 = f(shifted(k2, 0.5 * dt))
    k4 = f(shifted(k3, dt))
    inc = [
        (a + 2.0 * b + 2.0 * c + d) * (dt / 6.0) for a, b, c, d in zip(k1, k2, k3, k4, strict=True)
    ]
    quat = state.quaternion + inc[2]
    quat = quat / torch.linalg.vector_norm(quat, dim=-1, keepdim=True)
    return FixedWingState(
        state.position + inc[0],
        state.velocity + inc[1],
        quat,
        state.angular_velocity + inc[3],
        act,
    )


def _derivatives_columns(v, q, omega, actuators, params: FixedWingParams, wind, rho):
    """:func:`derivatives` per component: ``v (3), q (4), omega (3), actuators (4)`` tuples of
    ``(N,)``; ``wind`` None or 3 world-NED components. Returns the derivatives of position,
    velocity, quaternion and body rates, as tuples of components."""
    rot = quat_to_rotation_rows(q)
    if wind is None:
        vr = v
    else:  # v - R^T wind
        vr = tuple(
            v[i] - (rot[0][i] * wind[0] + rot[1][i] * wind[1] + rot[2][i] * wind[2])
            for i in range(3)
        )
    force, moment = _forces_moments_columns(vr, omega, actuators, rot[2], params, rho)
    pr, qr, rr = omega
    pos_dot = tuple(rot[i][0] * v[0] + rot[i][1] * v[1] + rot[i][2] * v[2] for i in range(3))
    omega_x_v = (qr * v[2] - rr * v[1], rr * v[0] - pr * v[2], pr * v[1] - qr * v[0])
    vel_dot = tuple(force[i] / params.mass - omega_x_v[i] for i in range(3))
    qw, qx, qy, qz = q  # q (x) (0, omega) / 2
    quat_dot = (
        0.5 * (-qx * pr - qy * qr - qz * rr),
        0.5 * (qw * pr + qy * rr - qz * qr),
        0.5 * (qw * qr - qx * rr + qz * pr),
        0.5 * (qw * rr + qx * qr - qy * pr),
    )
    return pos_dot, vel_dot, quat_dot, _angular_acceleration(omega, moment, params)


def _rk4_step_columns(
    state: FixedWingState,
    command: torch.Tensor,
    params: FixedWingParams,
    dt: float = 0.01,
    wind: torch.Tensor | None = None,
    rho: torch.Tensor | float | None = None,
) -> FixedWingState:
    """:func:`rk4_step` in the per-component form (what :func:`compiled_rk4_step` compiles).

    Same scheme and arguments; equal to :func:`rk4_step` to float rounding; the results are
    stored as ``state.position`` is (:func:`stack_components`). Eager, it is slower than
    :func:`rk4_step` at small batches (more, smaller kernels)."""
    act = actuator_step(state.actuators, command, params, dt)
    act_cols = act.unbind(-1)
    rho = _rho_rows(rho, params, state.velocity.dtype)
    air = None
    if wind is not None:
        air = _as_rows(wind, state.velocity, 3).expand_as(state.velocity).unbind(-1)
    y0 = tuple(
        t.unbind(-1)
        for t in (state.position, state.velocity, state.quaternion, state.angular_velocity)
    )

    def f(y):
        return _derivatives_columns(y[1], y[2], y[3], act_cols, params, air, rho)

    def shifted(k, h):
        return tuple(
            tuple(a + h * b for a, b in zip(ya, ka, strict=True))
            for ya, ka in zip(y0, k, strict=True)
        )

    k1 = f(y0)
    k2 = f(shifted(k1, 0.5 * dt))
    k3 = f(shifted(k2, 0.5 * dt))
    k4 = f(shifted(k3, dt))
    position, velocity, quat, omega = (
        tuple(
            y + (a + 2.0 * b + 2.0 * c + d) * (dt / 6.0)
            for y, a, b, c, d in zip(*parts, strict=True)
        )
        for parts in zip(y0, k1, k2, k3, k4, strict=True)
    )
    inv_norm = torch.rsqrt(sum(c * c for c in quat))
    rows = functools.partial(stack_components, like=state.position)
    return FixedWingState(
        rows(position),
        rows(velocity),
        rows(tuple(c * inv_norm for c in quat)),
        rows(omega),
        rows(act_cols),
    )


@functools.cache
def compiled_rk4_step():
    """:func:`rk4_step` compiled by ``torch.compile`` (inductor; vectorised loops over N).

    Same arguments and results as :func:`rk4_step` (to float rounding). What is compiled is
    the per-component form (:func:`_rk4_step_columns`), from inputs stored component by
    component (:func:`~uavrl.physics.batched_state.components_contiguous`), so that inductor
    vectorises it over the aircraft; the returned tensors are stored that way too
    (column-major ``(N, k)`` views: feeding them back costs no copy; ``.contiguous()`` gives
    row-major ones). Measured at 4096 aircraft on this project's CPU, one
    thread: about 11x :func:`rk4_step` (``benchmarks/bench_fixed_wing.py``). The first call
    for a new shape, dtype or airframe compiles (5-30 s; inductor needs a C++ compiler on the
    CPU). Returned once per process (cached).
    """
    core = torch.compile(_rk4_step_columns, dynamic=False)

    def run(
        state: FixedWingState,
        command: torch.Tensor,
        params: FixedWingParams,
        dt: float = 0.01,
        wind: torch.Tensor | None = None,
        rho: torch.Tensor | float | None = None,
    ) -> FixedWingState:
        if isinstance(wind, torch.Tensor) and wind.dim() == 2:
            wind = components_contiguous(wind)
        return core(
            state._map(components_contiguous),
            components_contiguous(command),
            params,
            dt,
            wind,
            rho,
        )

    return run
