"""Trim, numeric linearisation and dynamic modes of the fixed-wing model.

Everything here runs in float64 on the same force model as the simulation
(:mod:`uavrl.physics.fixed_wing`), in still air at the airframe's ``rho``.

Trim (:func:`compute_trim`): at airspeed ``Va``, flight-path angle ``gamma`` (climb > 0)
and turn rate ``Omega = psi'`` (right turn > 0; ``Va cos(gamma) / R`` for a radius ``R``),
with zero sideslip (``beta = 0``, the coordination condition), find the unknowns
``z = (alpha, phi, theta, elevator, aileron, rudder, throttle)`` such that the body
accelerations ``(u', v', w')`` and angular accelerations ``(p', q', r')`` vanish and the
climb rate is ``h' = Va sin(gamma)``. The body rates follow from the Euler kinematics with
``phi' = theta' = 0``: ``(p, q, r) = Omega (-sin theta, sin phi cos theta, cos phi cos
theta)``. These are 7 equations in 7 unknowns, solved by damped Newton
(Levenberg-Marquardt) with a central-difference Jacobian, batched over trim conditions.
Throttle and deflections are not clamped to the actuator limits (check ``throttle`` in
[0, 1]). (The published trim of the reference minimises the same residuals with ``phi``
fixed at 0, so its aileron/rudder differ from ours in the last digits; straight-and-level
gives ``phi`` of order 1e-5 rad here.)

Linearisation (:func:`linearize`): central differences of the 12-state Euler-angle model
``x = (p_n, p_e, p_d, u, v, w, phi, theta, psi, p, q, r)``, inputs ``(elevator, aileron,
rudder, throttle)``, giving ``A (12, 12)`` and ``B (12, 4)``; the longitudinal and lateral
subsystems are then extracted in the ordering of Beard & McLain, ``x_lon = (u, w, q, theta,
h)`` (``h = -p_d``), ``u_lon = (elevator, throttle)``, ``x_lat = (v, p, r, phi, psi)``,
``u_lat = (aileron, rudder)``.

Modes (:func:`dynamic_modes`): eigenvalues of the ``(u, w, q, theta)`` and
``(v, p, r, phi)`` blocks (the ``h`` and ``psi`` columns are zero at constant density, so
they only add a zero eigenvalue each). Longitudinal: the faster pair is the short period,
the slower the phugoid. Lateral: the complex pair is the dutch roll, the fastest real root
the roll subsidence, the real root nearest zero the spiral. Each mode is reported by its
eigenvalue with ``imag >= 0``, the natural frequency ``|lambda|`` and the damping ratio
``-Re(lambda) / |lambda|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from uavrl.physics.fixed_wing import (
    FixedWingParams,
    FixedWingState,
    derivatives,
    load_fixed_wing_params,
)
from uavrl.physics.rotations import quat_from_euler

__all__ = [
    "LAT_INPUTS",
    "LAT_STATES",
    "LON_INPUTS",
    "LON_STATES",
    "STATE_NAMES",
    "Linearization",
    "Mode",
    "TrimResult",
    "compute_trim",
    "dynamic_modes",
    "euler_state_derivative",
    "linearize",
    "trim_limit_violations",
    "trim_report",
    "trimmable_airspeeds",
]

_F64 = torch.float64
STATE_NAMES = ("pn", "pe", "pd", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
"""The 12-state Euler-angle ordering used by :func:`linearize`."""
LON_STATES = ("u", "w", "q", "theta", "h")
LON_INPUTS = ("elevator", "throttle")
LAT_STATES = ("v", "p", "r", "phi", "psi")
LAT_INPUTS = ("aileron", "rudder")


def euler_state_derivative(
    x: torch.Tensor, u: torch.Tensor, params: FixedWingParams, rho: float | None = None
) -> torch.Tensor:
    """``x' = f(x, u)`` of the 12-state Euler-angle model (still air).

    Args:
        x: (M, 12) states in :data:`STATE_NAMES` order (m, m/s body FRD, rad, rad/s).
        u: (M, 4) actuator positions (elevator, aileron, rudder rad; throttle).
        params: airframe. rho: kg/m^3 (``params.rho`` if None).

    Returns:
        (M, 12) derivatives, same dtype as ``x``.
    """
    phi, theta, psi = x[:, 6], x[:, 7], x[:, 8]
    state = FixedWingState(
        x[:, 0:3], x[:, 3:6], quat_from_euler(phi, theta, psi), x[:, 9:12], u.to(x.dtype)
    )
    d = derivatives(state, params, None, rho)
    p, q, r = x[:, 9], x[:, 10], x[:, 11]
    sphi, cphi = torch.sin(phi), torch.cos(phi)
    ttheta, ctheta = torch.tan(theta), torch.cos(theta)
    qr = q * sphi + r * cphi
    euler_dot = torch.stack((p + qr * ttheta, q * cphi - r * sphi, qr / ctheta), dim=-1)
    return torch.cat((d.position, d.velocity, euler_dot, d.angular_velocity), dim=-1)


@dataclass
class TrimResult:
    """A batch of M trim solutions (float64 tensors of shape (M,) unless noted)."""

    airspeed: torch.Tensor
    """m/s."""
    gamma: torch.Tensor
    """rad, flight-path angle."""
    turn_rate: torch.Tensor
    """rad/s, heading rate (right > 0)."""
    alpha: torch.Tensor
    """rad."""
    beta: torch.Tensor
    """rad (0: coordinated)."""
    phi: torch.Tensor
    """rad, roll."""
    theta: torch.Tensor
    """rad, pitch."""
    controls: torch.Tensor
    """(M, 4) elevator, aileron, rudder (rad), throttle."""
    x: torch.Tensor
    """(M, 12) trim state in :data:`STATE_NAMES` order (position 0, psi 0)."""
    residual: torch.Tensor
    """(M,) max |residual| (m/s^2, rad/s^2) at the solution."""
    converged: torch.Tensor
    """(M,) bool, residual below 1e-9."""

    @property
    def elevator(self) -> torch.Tensor:
        return self.controls[:, 0]

    @property
    def aileron(self) -> torch.Tensor:
        return self.controls[:, 1]

    @property
    def rudder(self) -> torch.Tensor:
        return self.controls[:, 2]

    @property
    def throttle(self) -> torch.Tensor:
        return self.controls[:, 3]

    def state(self, dtype: torch.dtype = torch.float32) -> FixedWingState:
        """The trim as a :class:`FixedWingState` (M rows; position 0, heading north)."""
        x = self.x
        st = FixedWingState(
            x[:, 0:3],
            x[:, 3:6],
            quat_from_euler(x[:, 6], x[:, 7], x[:, 8]),
            x[:, 9:12],
            self.controls,
        )
        return st._map(lambda t: t.to(dtype))


def _trim_x(z: torch.Tensor, va, gamma, omega) -> tuple[torch.Tensor, torch.Tensor]:
    alpha, phi, theta = z[:, 0], z[:, 1], z[:, 2]
    zero = torch.zeros_like(alpha)
    u, w = va * torch.cos(alpha), va * torch.sin(alpha)
    p = -omega * torch.sin(theta)
    q = omega * torch.sin(phi) * torch.cos(theta)
    r = omega * torch.cos(phi) * torch.cos(theta)
    x = torch.stack((zero, zero, zero, u, zero, w, phi, theta, zero, p, q, r), dim=-1)
    return x, z[:, 3:7]


def _trim_residual(z, va, gamma, omega, params):
    x, u = _trim_x(z, va, gamma, omega)
    xd = euler_state_derivative(x, u, params)
    climb = (-xd[:, 2] - va * torch.sin(gamma)) / va.clamp_min(1e-9) * params.gravity
    return torch.cat((xd[:, 3:6], xd[:, 9:12], climb.unsqueeze(-1)), dim=-1)


def compute_trim(
    params: FixedWingParams | str,
    airspeed: float | torch.Tensor,
    gamma: float | torch.Tensor = 0.0,
    turn_rate: float | torch.Tensor | None = None,
    turn_radius: float | torch.Tensor | None = None,
    max_iterations: int = 60,
) -> TrimResult:
    """Trim for straight flight, steady climb/descent or a coordinated turn.

    Args:
        params: airframe or shipped aircraft name.
        airspeed: m/s, scalar or (M,).
        gamma: rad, flight-path angle (climb > 0), scalar or (M,).
        turn_rate: rad/s heading rate (right turn > 0); or give ``turn_radius`` (m, signed
            like the turn rate; ``turn_rate = Va cos(gamma) / R``). Neither: straight.
        max_iterations: Levenberg-Marquardt iterations.

    Returns:
        :class:`TrimResult` with M rows (M = 1 for scalar inputs).
    """
    if isinstance(params, str):
        params = load_fixed_wing_params(params)
    va = torch.as_tensor(airspeed, dtype=_F64).reshape(-1)
    gam = torch.as_tensor(gamma, dtype=_F64).reshape(-1)
    if turn_rate is not None and turn_radius is not None:
        raise ValueError("give turn_rate or turn_radius, not both")
    if turn_radius is not None:
        rad = torch.as_tensor(turn_radius, dtype=_F64).reshape(-1)
        if bool((rad == 0).any()):
            raise ValueError("turn_radius must be non-zero")
        om = va * torch.cos(gam) / rad
    else:
        om = torch.as_tensor(0.0 if turn_rate is None else turn_rate, dtype=_F64).reshape(-1)
    va, gam, om = torch.broadcast_tensors(va, gam, om)
    va, gam, om = va.contiguous(), gam.contiguous(), om.contiguous()
    if bool((va <= 0).any()):
        raise ValueError(f"airspeed must be > 0, got {va.tolist()}")
    m = va.shape[0]
    nz = 7
    # initial guess: level lift = weight, elevator from C_m = 0, half throttle
    qbar_s = 0.5 * params.rho * va**2 * params.wing_area
    alpha0 = (params.mass * params.gravity / qbar_s - params.C_L_0) / params.C_L_alpha
    alpha0 = alpha0.clamp(-0.2, 0.3)
    de0 = -(params.C_m_0 + params.C_m_alpha * alpha0) / params.C_m_delta_e
    phi0 = torch.atan(om * va / params.gravity)
    z = torch.stack(
        (alpha0, phi0, alpha0 + gam, de0, torch.zeros_like(va), torch.zeros_like(va),
         torch.full_like(va, 0.5)),
        dim=-1,
    )  # fmt: skip
    eye = torch.eye(nz, dtype=_F64)
    h = 1e-6
    lam = torch.full((m, 1, 1), 1e-3, dtype=_F64)

    def resid(zz, rep, times=1):
        return _trim_residual(
            zz, va.repeat_interleave(rep).repeat(times),
            gam.repeat_interleave(rep).repeat(times), om.repeat_interleave(rep).repeat(times),
            params,
        )  # fmt: skip

    r = resid(z, 1)
    cost = (r * r).sum(-1)
    for _ in range(max_iterations):
        if bool((r.abs().amax(-1) < 1e-12).all()):
            break
        zp = (z.unsqueeze(1) + h * eye).reshape(-1, nz)
        zm = (z.unsqueeze(1) - h * eye).reshape(-1, nz)
        rr = resid(torch.cat((zp, zm)), nz, 2)
        jac = ((rr[: m * nz] - rr[m * nz :]) / (2 * h)).reshape(m, nz, -1).transpose(1, 2)
        jtj = jac.transpose(1, 2) @ jac
        g = jac.transpose(1, 2) @ r.unsqueeze(-1)
        diag = torch.diag_embed(torch.diagonal(jtj, dim1=1, dim2=2)) + 1e-12 * eye
        step = torch.linalg.solve(jtj + lam * diag, -g).squeeze(-1)
        z_new = z + step
        r_new = resid(z_new, 1)
        cost_new = (r_new * r_new).sum(-1)
        better = cost_new < cost
        z = torch.where(better.unsqueeze(-1), z_new, z)
        r = torch.where(better.unsqueeze(-1), r_new, r)
        cost = torch.where(better, cost_new, cost)
        lam = torch.where(better.reshape(m, 1, 1), lam * 0.1, lam * 10.0).clamp(1e-12, 1e8)
    x, u = _trim_x(z, va, gam, om)
    res = r.abs().amax(-1)
    return TrimResult(
        airspeed=va, gamma=gam, turn_rate=om, alpha=z[:, 0], beta=torch.zeros_like(va),
        phi=z[:, 1], theta=z[:, 2], controls=u, x=x, residual=res, converged=res < 1e-9,
    )  # fmt: skip


@dataclass
class Linearization:
    """Jacobians at one trim point (float64)."""

    A: torch.Tensor
    """(12, 12) df/dx, :data:`STATE_NAMES` order."""
    B: torch.Tensor
    """(12, 4) df/du, inputs (elevator, aileron, rudder, throttle)."""
    A_lon: torch.Tensor
    """(5, 5) over :data:`LON_STATES` (u, w, q, theta, h)."""
    B_lon: torch.Tensor
    """(5, 2) over :data:`LON_INPUTS` (elevator, throttle)."""
    A_lat: torch.Tensor
    """(5, 5) over :data:`LAT_STATES` (v, p, r, phi, psi)."""
    B_lat: torch.Tensor
    """(5, 2) over :data:`LAT_INPUTS` (aileron, rudder)."""


def linearize(
    params: FixedWingParams, trim: TrimResult, index: int = 0, step: float = 1e-6
) -> Linearization:
    """Central-difference Jacobians of :func:`euler_state_derivative` at ``trim[index]``.

    ``step`` is the absolute perturbation of each state and input. The ``h`` row/column of
    ``A_lon`` is the ``p_d`` one with the sign flipped (``h = -p_d``).
    """
    x0 = trim.x[index]
    u0 = trim.controls[index]
    n, k = 12, 4
    eye_x = torch.eye(n, dtype=_F64) * step
    eye_u = torch.eye(k, dtype=_F64) * step
    xs = torch.cat((x0 + eye_x, x0 - eye_x, x0.expand(2 * k, n)))
    us = torch.cat((u0.expand(2 * n, k), u0 + eye_u, u0 - eye_u))
    f = euler_state_derivative(xs, us, params)
    a = ((f[:n] - f[n : 2 * n]) / (2 * step)).T
    b = ((f[2 * n : 2 * n + k] - f[2 * n + k :]) / (2 * step)).T
    # longitudinal: (u, w, q, theta, h = -pd)
    sign = torch.tensor((1.0, 1.0, 1.0, 1.0, -1.0), dtype=_F64)
    lon = [3, 5, 10, 7, 2]
    a_lon = a[lon][:, lon] * sign.unsqueeze(1) * sign.unsqueeze(0)
    b_lon = b[lon][:, [0, 3]] * sign.unsqueeze(1)
    lat = [4, 9, 11, 6, 8]
    return Linearization(a, b, a_lon, b_lon, a[lat][:, lat], b[lat][:, [1, 2]])


@dataclass(frozen=True)
class Mode:
    """One dynamic mode: its eigenvalue (imag >= 0), natural frequency and damping."""

    eigenvalue: complex
    """1/s."""

    @property
    def natural_frequency(self) -> float:
        """rad/s, ``|lambda|``."""
        return abs(self.eigenvalue)

    @property
    def damping(self) -> float:
        """``-Re(lambda) / |lambda|`` (1 for a stable real root, < 0 if divergent)."""
        w = abs(self.eigenvalue)
        return -self.eigenvalue.real / w if w > 0 else 1.0

    @property
    def time_constant(self) -> float:
        """s, ``-1 / Re(lambda)`` (negative if divergent; inf if neutral)."""
        re = self.eigenvalue.real
        return -1.0 / re if re != 0 else math.inf


def _upper(lam: complex) -> complex:
    return complex(lam.real, abs(lam.imag))


def dynamic_modes(lin: Linearization, complex_tol: float = 1e-8) -> dict[str, Mode]:
    """Name the modes of a linearisation (rules in the module docstring).

    Returns:
        ``{"short_period", "phugoid", "roll", "dutch_roll", "spiral"}`` -> :class:`Mode`.
        If a pair that is normally oscillatory has split into two real roots, the slower
        (larger real part) root represents it.
    """
    lon = [complex(v) for v in torch.linalg.eigvals(lin.A_lon[:4, :4]).tolist()]
    lat = [complex(v) for v in torch.linalg.eigvals(lin.A_lat[:4, :4]).tolist()]
    lon.sort(key=abs)
    slow, fast = lon[:2], lon[2:]

    def pair_rep(pair):
        return _upper(max(pair, key=lambda c: (c.real, abs(c.imag))))

    modes = {"short_period": Mode(pair_rep(fast)), "phugoid": Mode(pair_rep(slow))}
    cplx = [c for c in lat if abs(c.imag) > complex_tol]
    real = sorted((c for c in lat if abs(c.imag) <= complex_tol), key=lambda c: c.real)
    if len(cplx) == 2:
        modes["dutch_roll"] = Mode(_upper(cplx[0]))
        modes["roll"] = Mode(complex(real[0].real, 0.0))
        modes["spiral"] = Mode(complex(real[1].real, 0.0))
    else:  # all real (or two complex pairs): fastest = roll, slowest = spiral
        by_mag = sorted(lat, key=abs)
        modes["roll"] = Mode(_upper(by_mag[3]))
        modes["spiral"] = Mode(_upper(by_mag[0]))
        modes["dutch_roll"] = Mode(pair_rep(by_mag[1:3]))
    return {k: modes[k] for k in ("short_period", "phugoid", "roll", "dutch_roll", "spiral")}


@dataclass(frozen=True)
class TrimTable:
    """Trim of one airframe over an airspeed grid at a fixed flight-path angle (float64), for
    starting aircraft in equilibrium at any airspeed of a range (linear interpolation)."""

    speeds: torch.Tensor
    """(K,) m/s, evenly spaced."""
    theta: torch.Tensor
    """(K,) rad, trim pitch (= the angle of attack in level flight, up to the solver's
    tolerance)."""
    controls: torch.Tensor
    """(K, 4) elevator, aileron, rudder (rad), throttle."""
    phi: torch.Tensor
    """(K,) rad, trim roll (of order 1e-5)."""
    alpha: torch.Tensor
    """(K,) rad, trim angle of attack."""
    gamma: float = 0.0
    """rad, the flight-path angle of every entry (climb > 0)."""

    @classmethod
    def build(
        cls, params: FixedWingParams, lo: float, hi: float, step: float, gamma: float = 0.0
    ) -> TrimTable:
        """Trim at ``lo, lo + step, ...`` up to at least ``hi`` m/s; ``ValueError`` naming the
        airspeeds where there is none."""
        k = int(math.ceil((hi - lo) / step)) + 1
        speeds = lo + step * torch.arange(k, dtype=torch.float64)
        trim = compute_trim(params, speeds, gamma=gamma)
        if not bool(trim.converged.all()):
            bad = speeds[~trim.converged].tolist()
            kind = "straight-and-level" if gamma == 0.0 else f"gamma = {gamma:.4f} rad"
            raise ValueError(f"no {kind} trim at airspeeds {bad} m/s")
        return cls(
            speeds, trim.theta.clone(), trim.controls.clone(), trim.phi.clone(),
            trim.alpha.clone(), float(gamma),
        )  # fmt: skip

    def lookup(self, va: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Linear interpolation at ``va`` (M,): ``(theta, phi, controls (M, 4))``, float64."""
        theta, phi, controls, _ = self.interpolate(va)
        return theta, phi, controls

    def interpolate(self, va: torch.Tensor):
        """``(theta, phi, controls, alpha)`` at ``va`` (M,), linearly interpolated, float64."""
        x = va.to(torch.float64).cpu()
        s = self.speeds
        pos = ((x - s[0]) / (s[1] - s[0])).clamp(0.0, s.shape[0] - 1.000001)
        i = pos.floor().long()
        f = pos - i
        j = i + 1

        def lerp(t):
            if t.dim() == 1:
                return t[i] * (1 - f) + t[j] * f
            return t[i] * (1 - f)[:, None] + t[j] * f[:, None]

        return lerp(self.theta), lerp(self.phi), lerp(self.controls), lerp(self.alpha)


def trim_limit_violations(params: FixedWingParams, trim: TrimResult, index: int = 0) -> list[str]:
    """What makes ``trim[index]`` unflyable, one phrase each (empty: within the limits).

    The limits: the angle of attack within the aero model's stall angle ``stall_alpha0``
    (past it the stall blend is an extrapolation, not a flight condition), each control
    surface within its deflection limit (``elevator_limit``, ``aileron_limit``,
    ``rudder_limit``; :attr:`FixedWingParams.actuator_limits`) and the throttle in [0, 1].
    """
    out = []
    alpha = float(trim.alpha[index])
    if abs(alpha) > params.stall_alpha0:
        out.append(
            f"alpha {math.degrees(alpha):.1f} deg beyond the stall angle "
            f"+/-{math.degrees(params.stall_alpha0):.1f} deg"
        )
    names = ("elevator", "aileron", "rudder", "throttle")
    for name, value, (lo, hi) in zip(
        names, trim.controls[index].tolist(), params.actuator_limits, strict=True
    ):
        if lo <= value <= hi:
            continue
        if name == "throttle":
            out.append(f"throttle {value:.3f} outside [0, 1]")
        else:
            out.append(
                f"{name} {math.degrees(value):.1f} deg beyond its limit "
                f"+/-{math.degrees(hi):.1f} deg"
            )
    return out


def trimmable_airspeeds(
    params: FixedWingParams, lo: float = 1.0, hi: float = 100.0, step: float = 1.0
) -> tuple[float, float] | None:
    """``(slowest, fastest)`` airspeed (m/s) of the grid ``lo, lo + step, ..., hi`` at which
    straight-and-level trim converges within the limits of :func:`trim_limit_violations`;
    None if none does."""
    speeds = torch.arange(lo, hi + step / 2, step, dtype=_F64)
    limits = torch.tensor(params.actuator_limits, dtype=_F64)
    oks = []
    for chunk in speeds.split(25):  # batches of 25 solve faster than one large batch
        trim = compute_trim(params, chunk)
        oks.append(
            trim.converged
            & (trim.alpha.abs() <= params.stall_alpha0)
            & ((trim.controls >= limits[:, 0]) & (trim.controls <= limits[:, 1])).all(-1)
        )
    ok = torch.cat(oks)
    if not bool(ok.any()):
        return None
    good = speeds[ok]
    return float(good.min()), float(good.max())


_TRIMMABLE: dict[str, tuple[float, float] | None] = {}


def _trimmable_text(aircraft: str, params: FixedWingParams) -> str:
    if aircraft not in _TRIMMABLE:
        _TRIMMABLE[aircraft] = trimmable_airspeeds(params)
    span = _TRIMMABLE[aircraft]
    if span is None:
        return f"{aircraft!r} trims within its limits at no airspeed of 1-100 m/s"
    return f"{aircraft!r} trims within its limits from about {span[0]:g} to {span[1]:g} m/s"


def trim_report(aircraft: str, airspeed: float) -> dict:
    """Straight-and-level trim and modes of a shipped aircraft (name) or YAML path.

    Returns:
        ``{"alpha", "elevator", "aileron", "rudder", "throttle"}`` (rad; throttle in [0, 1])
        as floats, and ``"modes"``: ``{"short_period", "phugoid", "roll", "dutch_roll",
        "spiral"}`` -> ``{"real": .., "imag": ..}`` (1/s, imag >= 0).

    Raises:
        ValueError: unknown aircraft, invalid airspeed, no trim found, or a trim outside the
        aircraft's limits (:func:`trim_limit_violations`); the last two name the airspeed
        range that trims (:func:`trimmable_airspeeds`, on a 1 m/s grid).
    """
    params = load_fixed_wing_params(aircraft)
    if not (
        isinstance(airspeed, (int, float))
        and not isinstance(airspeed, bool)
        and math.isfinite(airspeed)
        and airspeed > 0
    ):
        raise ValueError(f"airspeed must be a finite number > 0 m/s, got {airspeed!r}")
    trim = compute_trim(params, float(airspeed))
    if not bool(trim.converged[0]):
        raise ValueError(
            f"airspeed {airspeed:g} m/s: no trim found for {aircraft!r} "
            f"(residual {float(trim.residual[0]):.3g}); {_trimmable_text(aircraft, params)}"
        )
    violations = trim_limit_violations(params, trim)
    if violations:
        raise ValueError(
            f"airspeed {airspeed:g} m/s: {aircraft!r} cannot fly straight and level there, the "
            f"trim solution has {'; '.join(violations)}; {_trimmable_text(aircraft, params)}"
        )
    modes = dynamic_modes(linearize(params, trim))
    c = trim.controls[0].tolist()
    return {
        "alpha": float(trim.alpha[0]),
        "elevator": c[0],
        "aileron": c[1],
        "rudder": c[2],
        "throttle": c[3],
        "modes": {
            k: {"real": m.eigenvalue.real, "imag": m.eigenvalue.imag} for k, m in modes.items()
        },
    }
