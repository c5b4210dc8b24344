"""Fixed-wing 6-DOF model: parameters, hand-computed forces, actuators, integration."""

from __future__ import annotations

import math
import shutil

import pytest
import torch
import yaml

from uavrl.physics.fixed_wing import (
    DragModel,
    FixedWingParams,
    FixedWingState,
    actuator_step,
    air_data,
    derivatives,
    forces_and_moments,
    load_fixed_wing_params,
    propeller,
    rk4_step,
)
from uavrl.physics.trim import compute_trim
from uavrl.physics.wind import FT, TurbulenceLevel, dryden_reset, dryden_step, turbulence_to_ned

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture(scope="module")
def aero() -> FixedWingParams:
    return load_fixed_wing_params("aerosonde")


def _state(n=1, vel=(25.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), act=None):
    z = torch.zeros(n, dtype=F64)
    return FixedWingState.from_euler(
        torch.zeros(n, 3, dtype=F64),
        torch.tensor([vel], dtype=F64).expand(n, 3).clone(),
        z + euler[0],
        z + euler[1],
        z + euler[2],
        torch.tensor([rates], dtype=F64).expand(n, 3).clone(),
        None if act is None else torch.tensor([act], dtype=F64).expand(n, 4).clone(),
    )


# ------------------------------------------------------------------ parameters
def test_aerosonde_parameters_match_the_reference(aero):
    assert aero.mass == 11.0 and aero.Jxz == 0.1204 and aero.C_m_delta_e == -0.99
    assert aero.drag_model is DragModel.POLAR
    assert aero.KQ == pytest.approx(60.0 / (2 * math.pi * 145.0))
    assert aero.aspect_ratio == pytest.approx(2.8956**2 / 0.55)
    uav = load_fixed_wing_params("uav30")
    assert (uav.mass, uav.span, uav.wing_area, uav.chord) == (30.0, 3.0, 1.5, 0.469)
    scale = 30.0 / 11.0 * (3.0 / 2.8956) ** 2  # J ~ m b^2
    assert uav.Jx == pytest.approx(aero.Jx * scale, rel=1e-3)
    assert uav.Jxz == pytest.approx(aero.Jxz * scale, rel=1e-3)


def _yaml(tmp_path, **changes):
    from importlib import resources

    data = yaml.safe_load(
        (resources.files("uavrl") / "data" / "aircraft" / "aerosonde.yaml").read_text()
    )
    for k, v in changes.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    path = tmp_path / "plane.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_rejects_bad_parameter_files(tmp_path):
    with pytest.raises(ValueError, match="unknown aircraft 'zeppelin'"):
        load_fixed_wing_params("zeppelin")
    with pytest.raises(ValueError, match="C_m_alpha"):
        load_fixed_wing_params(_yaml(tmp_path, C_m_alpha=None))
    with pytest.raises(ValueError, match="mass must be > 0"):
        load_fixed_wing_params(_yaml(tmp_path, mass=-1.0))
    with pytest.raises(ValueError, match="positive definite"):
        load_fixed_wing_params(_yaml(tmp_path, Jxz=1.5))  # Jx Jz = 1.45 < Jxz^2
    with pytest.raises(ValueError, match="Jy"):
        load_fixed_wing_params(_yaml(tmp_path, Jy="heavy"))
    with pytest.raises(ValueError, match="drag_model"):
        load_fixed_wing_params(_yaml(tmp_path, drag_model="parabolic"))
    with pytest.raises(ValueError, match="unknown field"):
        load_fixed_wing_params(_yaml(tmp_path, C_X_wobble=1.0))
    with pytest.raises(ValueError, match="not found"):
        load_fixed_wing_params(tmp_path / "missing.yaml")


# ------------------------------------------------------------------ air data and forces
def test_air_data_with_wind_in_world_frame():
    # heading east (yaw 90 deg), ground speed 20 m/s forward, wind 5 m/s blowing towards west
    s = _state(vel=(20.0, 0.0, 0.0), euler=(0.0, 0.0, math.pi / 2))
    va, alpha, beta = air_data(s, torch.tensor([0.0, -5.0, 0.0], dtype=F64))
    assert float(va[0]) == pytest.approx(25.0)
    assert abs(float(alpha[0])) < 1e-12 and abs(float(beta[0])) < 1e-12
    s = _state(vel=(24.0, 3.0, 4.0))
    va, alpha, beta = air_data(s)
    assert float(va[0]) == pytest.approx(math.sqrt(24**2 + 9 + 16))
    assert float(alpha[0]) == pytest.approx(math.atan2(4.0, 24.0))
    assert float(beta[0]) == pytest.approx(math.asin(3.0 / float(va[0])))


def _prop_by_hand(p, va, throttle, rho):
    d, kq, r = p.prop_diameter, p.KQ, p.motor_resistance
    a = rho * d**5 * p.C_Q0 / (4 * math.pi**2)
    b = rho * d**4 * p.C_Q1 * va / (2 * math.pi) + kq**2 / r
    c = (
        rho * d**3 * p.C_Q2 * va**2
        - kq * throttle * p.battery_voltage / r
        + kq * p.motor_no_load_current
    )
    omega = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    j = 2 * math.pi * va / (omega * d)
    ct = p.C_T2 * j**2 + p.C_T1 * j + p.C_T0
    cq = p.C_Q2 * j**2 + p.C_Q1 * j + p.C_Q0
    return (
        rho * d**4 * ct * omega**2 / (4 * math.pi**2),
        rho * d**5 * cq * omega**2 / (4 * math.pi**2),
        omega,
    )


def test_propeller_matches_the_page_formulas(aero):
    for va, thr in ((25.0, 0.676752), (15.0, 1.0), (30.0, 0.3)):
        t, q, om = propeller(
            torch.tensor([va], dtype=F64), torch.tensor([thr], dtype=F64), aero, 1.2682
        )
        t_ref, q_ref, om_ref = _prop_by_hand(aero, va, thr, 1.2682)
        assert float(om[0]) == pytest.approx(om_ref, rel=1e-9)
        assert float(t[0]) == pytest.approx(t_ref, rel=1e-9)
        assert float(q[0]) == pytest.approx(q_ref, rel=1e-9)


def test_forces_and_moments_by_hand(aero):
    p = aero
    u, w, q_rate, de = 24.0, 1.5, 0.2, -0.1
    s = _state(vel=(u, 0.0, w), rates=(0.0, q_rate, 0.0), act=(de, 0.0, 0.0, 0.0))
    force, moment = forces_and_moments(s, p)
    va, alpha = math.hypot(u, w), math.atan2(w, u)
    qbar_s = 0.5 * p.rho * va**2 * p.wing_area
    qn = q_rate * p.chord / (2 * va)
    cl = p.C_L_0 + p.C_L_alpha * alpha + p.C_L_q * qn + p.C_L_delta_e * de
    cd = (p.C_L_0 + p.C_L_alpha * alpha) ** 2 / (math.pi * p.oswald * p.aspect_ratio)
    cd += p.C_D_delta_e * de
    lift, drag = qbar_s * cl, qbar_s * cd
    thrust, torque, _ = _prop_by_hand(p, va, 0.0, p.rho)
    fx = -drag * math.cos(alpha) + lift * math.sin(alpha) + thrust
    fz = -drag * math.sin(alpha) - lift * math.cos(alpha) + p.mass * p.gravity
    m = qbar_s * p.chord * (p.C_m_0 + p.C_m_alpha * alpha + p.C_m_q * qn + p.C_m_delta_e * de)
    # rel 1e-7: the stall blend's weight at alpha = 0.06 is ~1e-9 (not modelled by hand)
    assert float(force[0, 0]) == pytest.approx(fx, rel=1e-7)
    assert float(force[0, 2]) == pytest.approx(fz, rel=1e-7)
    assert float(moment[0, 1]) == pytest.approx(m, rel=1e-9)
    assert float(moment[0, 0]) == pytest.approx(-torque, rel=1e-9)
    # positive elevator pitches the nose down (Beard & McLain convention)
    s_up = _state(vel=(u, 0.0, w), rates=(0.0, q_rate, 0.0), act=(de + 0.1, 0.0, 0.0, 0.0))
    assert float(forces_and_moments(s_up, p)[1][0, 1]) < m


def test_stall_blends_to_flat_plate_lift(aero):
    p = aero.replace(C_D_delta_e=0.0)
    for alpha in (0.8, -0.8):
        va = 20.0
        s = _state(vel=(va * math.cos(alpha), 0.0, va * math.sin(alpha)))
        force, _ = forces_and_moments(s, p, rho=torch.tensor([1.0], dtype=F64))
        thrust = _prop_by_hand(p, va, 0.0, 1.0)[0]
        fx, fz = float(force[0, 0]) - thrust, float(force[0, 2]) - p.mass * p.gravity
        lift = fx * math.sin(alpha) - fz * math.cos(alpha)  # rotate back to the wind frame
        cl = lift / (0.5 * va**2 * p.wing_area)
        flat = 2 * math.copysign(1, alpha) * math.sin(alpha) ** 2 * math.cos(alpha)
        assert cl == pytest.approx(flat, abs=1e-6)


def test_free_fall_at_rest(aero):
    d = derivatives(_state(vel=(0.0, 0.0, 0.0)), aero)
    assert torch.allclose(d.velocity, torch.tensor([[0.0, 0.0, 9.81]], dtype=F64))
    assert torch.allclose(d.angular_velocity, torch.zeros(1, 3, dtype=F64))


# ------------------------------------------------------------------ actuators and stepping
def test_actuator_limits_rates_and_lag(aero):
    act = torch.zeros(1, 4, dtype=F64)
    cmd = torch.tensor([[0.5, 2.0, -0.01, -1.0]], dtype=F64)
    new = actuator_step(act, cmd, aero, 0.01)
    rate = aero.surface_rate_limit * 0.01
    lag = -math.expm1(-0.01 / aero.surface_time_constant)
    expected = [rate, rate, -0.01 * lag, 0.0]
    assert new[0].tolist() == pytest.approx(expected)
    for _ in range(200):
        act = actuator_step(act, cmd, aero, 0.01)
    assert act[0].tolist() == pytest.approx([0.5, aero.aileron_limit, -0.01, 0.0], abs=1e-9)


def test_throttle_zero_glide_loses_energy_monotonically(aero):
    trim = compute_trim(aero, 25.0)
    s = trim.state(F64)
    s.actuators[:, 3] = 0.0
    cmd = s.actuators.clone()
    p = aero

    def energy(st):
        return 0.5 * p.mass * (st.velocity**2).sum(-1) - p.mass * p.gravity * st.position[:, 2]

    e = [float(energy(s))]
    for _ in range(400):  # 4 s
        s = rk4_step(s, cmd, p, 0.01)
        e.append(float(energy(s)))
    de = torch.diff(torch.tensor(e))
    assert bool((de < 0).all())
    assert e[-1] < e[0] - 10.0


def test_no_nan_with_random_commands_and_turbulence(aero):
    n, steps = 1024, 100
    g = torch.Generator().manual_seed(0)
    trim = compute_trim(aero, 25.0)
    s = trim.state(torch.float32).index(torch.zeros(n, dtype=torch.long))
    s.position[:, 2] = -100.0
    lo = torch.tensor([-0.5236, -0.5236, -0.5236, 0.0])
    hi = torch.tensor([0.5236, 0.5236, 0.5236, 1.0])
    turb = dryden_reset(n, g)
    steady = torch.tensor([3.0, -2.0, 0.0])
    for _ in range(steps):
        cmd = lo + (hi - lo) * torch.rand(n, 4, generator=g)
        va, _, _ = air_data(s)
        turb, gust = dryden_step(turb, va, -s.position[:, 2], TurbulenceLevel.SEVERE, 0.01, g)
        s = rk4_step(s, cmd, aero, 0.01, wind=steady + turbulence_to_ned(gust, 0.0))
    for t in (s.position, s.velocity, s.quaternion, s.angular_velocity, s.actuators):
        assert bool(torch.isfinite(t).all())
    assert torch.allclose(s.quaternion.norm(dim=-1), torch.ones(n), atol=1e-5)


def _trajectory(seed, n=8, steps=50):
    params = load_fixed_wing_params("aerosonde")
    g = torch.Generator().manual_seed(seed)
    s = compute_trim(params, 25.0).state(torch.float32).index(torch.zeros(n, dtype=torch.long))
    turb = dryden_reset(n, g)
    for _ in range(steps):
        turb, gust = dryden_step(
            turb, torch.full((n,), 25.0), torch.full((n,), 300 * FT), TurbulenceLevel.MODERATE,
            0.01, g,
        )  # fmt: skip
        s = rk4_step(s, s.actuators, params, 0.01, wind=turbulence_to_ned(gust, 0.3))
    return torch.cat((s.position, s.velocity, s.quaternion, s.angular_velocity), dim=-1)


def test_same_seed_same_trajectory():
    a, b, c = _trajectory(11), _trajectory(11), _trajectory(12)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_rk4_converges_at_fourth_order(aero):
    s0 = _state(vel=(22.0, 1.0, 2.0), euler=(0.3, 0.1, 0.0), rates=(0.5, -0.2, 0.1),
                act=(-0.1, 0.05, 0.02, 0.5))  # fmt: skip

    def run(dt):
        s = s0
        for _ in range(int(round(1.0 / dt))):
            s = rk4_step(s, s0.actuators, aero, dt)
        return torch.cat((s.position, s.velocity, s.angular_velocity), -1)

    ref = run(0.0025)
    e1 = float((run(0.02) - ref).abs().max())
    e2 = float((run(0.01) - ref).abs().max())
    assert e2 < e1 / 10  # ~16 for 4th order


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_column_form_matches_rk4_step(dtype):
    """The per-component RK4 that compiled_rk4_step compiles, run eagerly, equals rk4_step to
    rounding: 512 aircraft in random attitudes, sideslip and rates (stall included), random
    surfaces and throttle, per-aircraft wind and density, 20 steps."""
    from uavrl.physics.fixed_wing import _rk4_step_columns

    params = load_fixed_wing_params("aerosonde")
    gen = torch.Generator().manual_seed(3)
    n = 512

    def uniform(*shape, scale=1.0):
        return ((torch.rand(*shape, generator=gen, dtype=F64) * 2 - 1) * scale).to(dtype)

    velocity = torch.tensor([22.0, 0.0, 0.0], dtype=dtype) + uniform(n, 3, scale=8.0)
    state = FixedWingState.from_euler(
        uniform(n, 3, scale=100.0),
        velocity,
        uniform(n, scale=1.0),
        uniform(n, scale=0.6),
        uniform(n, scale=math.pi),
        angular_velocity=uniform(n, 3, scale=1.0),
        actuators=torch.cat([uniform(n, 3, scale=0.3), 0.5 + uniform(n, 1, scale=0.5)], dim=1),
    )
    wind = uniform(n, 3, scale=6.0)
    rho = 1.0 + uniform(n, scale=0.2)
    table, columns = state, state
    for _ in range(20):
        command = torch.cat([uniform(n, 3, scale=0.4), 0.5 + uniform(n, 1, scale=0.6)], dim=1)
        table = rk4_step(table, command, params, 0.01, wind=wind, rho=rho)
        columns = _rk4_step_columns(columns, command, params, 0.01, wind=wind, rho=rho)
    alpha = air_data(table, wind)[1]
    assert float(alpha.abs().max()) > params.stall_alpha0  # some aircraft are past the stall
    tol = 1e-9 if dtype == torch.float64 else 2e-4
    for name in ("position", "velocity", "quaternion", "angular_velocity", "actuators"):
        torch.testing.assert_close(getattr(columns, name), getattr(table, name), rtol=tol, atol=tol)


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
@pytest.mark.slow
def test_compiled_rk4_step_matches_eager():
    """The torch.compile version (what the throughput benchmark uses) flies the same flight."""
    from uavrl.physics.fixed_wing import compiled_rk4_step

    params = load_fixed_wing_params("aerosonde")
    trim = compute_trim(params, 25.0)
    eager = trim.state(torch.float32)._map(lambda t: t.expand(8, -1).clone())
    compiled = eager
    gen = torch.Generator().manual_seed(0)
    step = compiled_rk4_step()
    for _ in range(50):
        command = trim.controls.float() + (torch.rand(8, 4, generator=gen) - 0.5) * 0.04
        eager = rk4_step(eager, command, params, 0.01)
        compiled = step(compiled, command, params, 0.01)
    for name in ("position", "velocity", "quaternion", "angular_velocity", "actuators"):
        torch.testing.assert_close(
            getattr(compiled, name), getattr(eager, name), rtol=1e-5, atol=1e-5
        )
