"""Quadrotor physics and cascaded controller against hand-computed numbers (Iris airframe)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
import yaml

from uavrl.physics.quadrotor import (
    ControllerGains,
    ControllerState,
    ControlMode,
    QuadrotorParams,
    QuadrotorState,
    cascaded_control,
    dynamics_step,
    hover_state,
    load_quadrotor_params,
    mixer,
    simulate,
)
from uavrl.physics.rotations import quat_from_euler, quat_to_euler

DT = 1.0 / 240.0
KF = 5.84e-06  # N/(rad/s)^2, iris.sdf motorConstant
MASS, G = 1.5, 9.81
IXX, IYY, IZZ = 0.029125, 0.029125, 0.055225


pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture(scope="module")
def iris() -> QuadrotorParams:
    return load_quadrotor_params("iris")


@pytest.fixture(scope="module")
def gains() -> ControllerGains:
    return ControllerGains()


def _state_with_rotors(params: QuadrotorParams, speeds: list[float]) -> QuadrotorState:
    s = hover_state(1, params)
    s.rotor_speed = torch.tensor([speeds])
    return s


# ------------------------------------------------------------------ parameters
def test_iris_parameters_match_the_sdf(iris):
    assert iris.mass == MASS and iris.gravity == 9.81
    torch.testing.assert_close(iris.inertia, torch.tensor([IXX, IYY, IZZ]))
    assert iris.thrust_coefficient == KF and iris.torque_coefficient == 0.06
    assert iris.motor_time_constant_up == 0.0125 and iris.motor_time_constant_down == 0.025
    assert iris.max_rotor_speed == 1100.0
    # FLU (sdf) -> FRD: rotor_0 front-right, rotor_1 back-left, rotor_2 front-left, 3 back-right
    pos = iris.rotor_positions
    torch.testing.assert_close(
        pos[:, :2], torch.tensor([[0.13, 0.22], [-0.13, -0.20], [0.13, -0.22], [-0.13, 0.20]])
    )
    # ccw, ccw, cw, cw -> reaction torque about z-down +, +, -, -
    assert iris.rotor_directions.tolist() == [1.0, 1.0, -1.0, -1.0]


def test_hover_rotor_speed_gives_weight(iris):
    # symmetric in x, so all four equal: sqrt(m g / (4 kf)) = sqrt(14.715 / 2.336e-5) = 793.677
    torch.testing.assert_close(iris.hover_rotor_speed, torch.full((4,), 793.677), atol=1e-2, rtol=0)
    thrust = float((KF * iris.hover_rotor_speed.double() ** 2).sum())
    assert abs(thrust - MASS * G) / (MASS * G) < 0.005
    # max total thrust 4 kf 1100^2 = 28.2656 N
    assert abs(iris.max_total_thrust - 28.2656) < 1e-3


def test_hover_is_held_open_loop(iris):
    state = hover_state(4, iris, position=torch.tensor([0.0, 0.0, -10.0]))
    cmd = iris.hover_rotor_speed.expand(4, 4)
    for _ in range(480):  # 2 s
        state = dynamics_step(state, cmd, iris, DT)
    assert float((state.position[:, 2] + 10.0).abs().max()) < 0.03
    assert float(state.position[:, :2].abs().max()) < 1e-3
    assert float(state.angular_velocity.abs().max()) < 1e-3


def test_free_fall_matches_half_g_t_squared(iris):
    params = iris.replace(drag_linear=0.0, drag_quadratic=0.0, min_rotor_speed=0.0)
    state = hover_state(1, params)
    state.rotor_speed.zero_()
    cmd = torch.zeros(1, 4)
    for step in range(1, 481):
        state = dynamics_step(state, cmd, params, DT)
        if step in (240, 480):
            t = step * DT
            z = float(state.position[0, 2])
            assert abs(z - 0.5 * G * t * t) / (0.5 * G * t * t) < 1e-3
            assert abs(float(state.velocity[0, 2]) - G * t) / (G * t) < 1e-3
    assert float(state.position[0, :2].abs().max()) == 0.0


def test_motor_lag_exact_first_order_up_and_down(iris):
    state = _state_with_rotors(iris, [500.0, 500.0, 900.0, 900.0])
    cmd = torch.tensor([[900.0, 900.0, 500.0, 500.0]])
    out = dynamics_step(state, cmd, iris, DT)
    up = 900.0 + (500.0 - 900.0) * math.exp(-DT / 0.0125)  # spinning up: tau_up
    down = 500.0 + (900.0 - 500.0) * math.exp(-DT / 0.025)  # spinning down: tau_down
    torch.testing.assert_close(out.rotor_speed, torch.tensor([[up, up, down, down]]))
    # commands outside the range are clamped to [0, 1100]
    out = dynamics_step(state, torch.tensor([[5000.0, -10.0, 900.0, 900.0]]), iris, DT)
    expected_0 = 1100.0 + (500.0 - 1100.0) * math.exp(-DT / 0.0125)
    expected_1 = 0.0 + (500.0 - 0.0) * math.exp(-DT / 0.025)
    torch.testing.assert_close(out.rotor_speed[0, :2], torch.tensor([expected_0, expected_1]))


def test_yaw_torque_gives_tau_over_j(iris):
    # ccw pair (0, 1) at 800 rad/s, cw pair (2, 3) at 700 rad/s, held (command = state).
    speeds = [800.0, 800.0, 700.0, 700.0]
    state = _state_with_rotors(iris, speeds)
    out = dynamics_step(state, torch.tensor([speeds]), iris, DT)
    f_fast, f_slow = KF * 800.0**2, KF * 700.0**2  # 3.7376 N, 2.8616 N
    tau_z = 0.06 * (2 * f_fast - 2 * f_slow)  # 0.10512 N m
    # the Iris' arms differ (0.22 m front, 0.20 m back): a roll torque appears too
    tau_x = -(0.22 * f_fast - 0.20 * f_fast - 0.22 * f_slow + 0.20 * f_slow)  # -0.01752 N m
    alpha = out.angular_velocity[0] / DT
    expected = torch.tensor([tau_x / IXX, 0.0, tau_z / IZZ])  # (-0.60155, 0, 1.90348) rad/s^2
    torch.testing.assert_close(alpha, expected, atol=1e-4, rtol=1e-4)


def test_pure_roll_torque_gives_tau_over_j(iris):
    # right-side rotors (0 front-right, 3 back-right) faster: the right side lifts, roll left
    speeds = [800.0, 700.0, 700.0, 800.0]
    state = _state_with_rotors(iris, speeds)
    out = dynamics_step(state, torch.tensor([speeds]), iris, DT)
    tau_x = -(0.22 + 0.20) * KF * (800.0**2 - 700.0**2)  # -0.36792 N m
    alpha = out.angular_velocity[0] / DT
    torch.testing.assert_close(alpha, torch.tensor([tau_x / IXX, 0.0, 0.0]), atol=1e-4, rtol=1e-4)
    assert float(alpha[0]) < 0


def test_gyroscopic_coupling_matches_euler_equations(iris):
    # no torque, omega = (p, 0, r): Iyy q' = (Izz - Ixx) r p
    state = hover_state(1, iris)
    state.angular_velocity = torch.tensor([[1.0, 0.0, 2.0]])
    out = dynamics_step(state, iris.hover_rotor_speed.expand(1, 4), iris, DT)
    q_dot = float(out.angular_velocity[0, 1]) / DT
    assert abs(q_dot - (IZZ - IXX) * 2.0 * 1.0 / IYY) < 1e-3  # 1.79227 rad/s^2


def test_body_drag_hand_value(iris):
    # level, 5 m/s north, hover rotors: a_x = -(0.35 * 5 + 0.01 * 25) / 1.5 = -1.3333 m/s^2
    state = hover_state(1, iris)
    state.velocity = torch.tensor([[5.0, 0.0, 0.0]])
    out = dynamics_step(state, iris.hover_rotor_speed.expand(1, 4), iris, DT)
    a_x = (float(out.velocity[0, 0]) - 5.0) / DT
    assert abs(a_x + 2.0 / 1.5) < 1e-3
    # same air-relative speed through wind: 5 m/s tailwind cancels the drag
    out = dynamics_step(
        state, iris.hover_rotor_speed.expand(1, 4), iris, DT, wind=torch.tensor([5.0, 0.0, 0.0])
    )
    assert abs(float(out.velocity[0, 0]) - 5.0) < 1e-6


def test_mixer_inverts_allocation_and_saturates(iris):
    thrust = torch.tensor([MASS * G, 12.0, 20.0])
    torque = torch.tensor([[0.0, 0.0, 0.0], [0.1, -0.05, 0.02], [0.0, 0.2, -0.1]])
    w = mixer(iris, thrust, torque)
    torch.testing.assert_close(w[0], iris.hover_rotor_speed)
    wrench = (w.double() ** 2) @ iris.wrench_matrix.double()
    torch.testing.assert_close(wrench[:, 0].float(), thrust, atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(wrench[:, 1:].float(), torque, atol=1e-4, rtol=1e-4)
    # above max thrust: rotors capped at 1100 rad/s; collective is given up, roll torque kept
    w = mixer(iris, torch.tensor([40.0]), torch.tensor([[0.3, 0.0, 0.0]]))
    assert float(w.max()) <= 1100.0 + 1e-3
    tau = (w.double() ** 2) @ iris.wrench_matrix.double()
    assert abs(float(tau[0, 1]) - 0.3) < 1e-3
    assert float(mixer(iris, torch.tensor([-5.0]), torch.zeros(1, 3)).max()) == 0.0


# ------------------------------------------------------------------ controller
def _fly(params, gains, command, seconds, mode=ControlMode.VELOCITY, num_envs=1):
    state = hover_state(num_envs, params)
    ctrl = ControllerState.zeros(num_envs)
    cmd = torch.as_tensor(command, dtype=torch.float32).expand(num_envs, 4)
    history = []
    for _ in range(int(round(seconds * 30))):
        state, ctrl = simulate(state, ctrl, cmd, mode, params, gains)
        history.append(state.clone())
    return history


def _settling_time(values: list[float], target: float, tol: float) -> float:
    """Time (s, agent steps of 1/30 s) after which |value - target| <= tol for good."""
    last_bad = -1
    for i, v in enumerate(values):
        if abs(v - target) > tol:
            last_bad = i
    return (last_bad + 1) / 30.0


def test_velocity_step_north_settles_and_holds_altitude(iris, gains):
    hist = _fly(iris, gains, [3.0, 0.0, 0.0, 0.0], 5.0)
    vn = [float(s.velocity[0, 0]) for s in hist]
    assert _settling_time(vn, 3.0, 0.15) < 3.0
    assert max(abs(float(s.position[0, 2])) for s in hist) < 0.5
    assert max(abs(float(s.velocity[0, 1])) for s in hist) < 0.05
    # steady state: drag 0.35*3 + 0.01*9 = 1.14 N needs tilt atan(1.14 / 14.715) = 4.43 deg
    _, pitch, _ = quat_to_euler(hist[-1].quaternion)
    assert abs(math.degrees(float(pitch)) + 4.43) < 0.3  # nose down


def test_vertical_step_settles(iris, gains):
    hist = _fly(iris, gains, [0.0, 0.0, -2.0, 0.0], 5.0)  # climb at 2 m/s
    vd = [float(s.velocity[0, 2]) for s in hist]
    assert _settling_time(vd, -2.0, 0.1) < 3.0
    assert max(float(s.position[0, :2].abs().max()) for s in hist) < 0.05


def test_yaw_setpoint_is_reached(iris, gains):
    hist = _fly(iris, gains, [0.0, 0.0, 0.0, 1.0], 3.0)
    _, _, yaw = quat_to_euler(hist[-1].quaternion)
    assert abs(float(yaw) - 1.0) < 0.02
    assert abs(float(hist[-1].position[0, 2])) < 0.1


def test_raw_mode_tracks_body_rate_and_thrust(iris, gains):
    # hover thrust and a 0.5 rad/s yaw rate: yaw(t) ~ 0.5 t, altitude held
    hist = _fly(iris, gains, [MASS * G, 0.0, 0.0, 0.5], 2.0, mode=ControlMode.RAW)
    assert abs(float(hist[-1].angular_velocity[0, 2]) - 0.5) < 0.025
    assert abs(float(hist[-1].position[0, 2])) < 0.2
    # a roll-rate step of 1 rad/s is tracked within 5 % after 0.3 s
    hist = _fly(iris, gains, [MASS * G, 1.0, 0.0, 0.0], 0.3, mode=ControlMode.RAW)
    assert abs(float(hist[-1].angular_velocity[0, 0]) - 1.0) < 0.05


def test_controller_at_hover_commands_hover_rotor_speeds(iris, gains):
    # at rest, level, zero setpoints: t = -g e_z, T = m g, q_des = q, no rate error, no torque
    state, ctrl = hover_state(2, iris), ControllerState.zeros(2)
    for mode, command in (
        (ControlMode.VELOCITY, [0.0, 0.0, 0.0, 0.0]),
        (ControlMode.RAW, [MASS * G, 0.0, 0.0, 0.0]),
    ):
        cmd = torch.tensor([command] * 2)
        rotor_cmd, out = cascaded_control(state, ctrl, cmd, mode, iris, gains, DT)
        torch.testing.assert_close(rotor_cmd, iris.hover_rotor_speed.expand(2, 4))
        assert float(out.velocity_integral.abs().max()) == 0.0


def test_yaw_rate_demand_is_torque_limited(iris, gains):
    # RAW, at rest: yaw-rate setpoint 3 rad/s is clamped to max_rate 1.5 rad/s; the torque
    # J_z rate_p_z 1.5 = 0.055225 * 8 * 1.5 = 0.6627 N m is clamped to 0.25 N m; the rotors
    # stay in range at hover thrust, so the mixer realises (m g, 0, 0, 0.25) exactly.
    state, ctrl = hover_state(1, iris), ControllerState.zeros(1)
    cmd = torch.tensor([[MASS * G, 0.0, 0.0, 3.0]])
    rotor_cmd, _ = cascaded_control(state, ctrl, cmd, ControlMode.RAW, iris, gains, DT)
    wrench = (rotor_cmd.double() ** 2) @ iris.wrench_matrix.double()
    expected = torch.tensor([[MASS * G, 0.0, 0.0, 0.25]], dtype=torch.float64)
    torch.testing.assert_close(wrench, expected, atol=1e-4, rtol=1e-5)


def test_rows_are_independent(iris, gains):
    cmd = torch.tensor([[2.0, -1.0, 0.5, 0.7], [0.0, 0.0, 0.0, 0.0]])
    s2, _ = simulate(
        hover_state(2, iris), ControllerState.zeros(2), cmd, ControlMode.VELOCITY, iris, gains
    )
    s1, _ = simulate(
        hover_state(1, iris), ControllerState.zeros(1), cmd[:1], ControlMode.VELOCITY, iris, gains
    )
    torch.testing.assert_close(s2.velocity[:1], s1.velocity, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("mode", [ControlMode.VELOCITY, ControlMode.RAW])
def test_smoke_random_commands_stay_finite_and_unit_quaternion(iris, gains, mode):
    n = 1024
    g = torch.Generator().manual_seed(0)
    state = hover_state(n, iris, position=torch.tensor([0.0, 0.0, -50.0]))
    ctrl = ControllerState.zeros(n)
    if mode is ControlMode.VELOCITY:
        low = torch.tensor([-15.0, -15.0, -8.0, -math.pi])
        high = torch.tensor([15.0, 15.0, 8.0, math.pi])
    else:
        low = torch.tensor([0.0, -6.0, -6.0, -3.0])
        high = torch.tensor([iris.max_total_thrust, 6.0, 6.0, 3.0])
    for _ in range(100):  # 100 agent steps x 1024 envs
        cmd = low + (high - low) * torch.rand(n, 4, generator=g)
        state, ctrl = simulate(state, ctrl, cmd, mode, iris, gains)
    for name in ("position", "velocity", "quaternion", "angular_velocity", "rotor_speed"):
        assert bool(torch.isfinite(getattr(state, name)).all()), name
    assert float((state.quaternion.norm(dim=-1) - 1).abs().max()) < 1e-5
    assert float(state.rotor_speed.min()) >= 0.0 and float(state.rotor_speed.max()) <= 1100.0
    if mode is ControlMode.VELOCITY:  # the controller keeps it upright within the tilt limit
        roll, pitch, _ = quat_to_euler(state.quaternion)
        tilt = torch.acos((torch.cos(roll) * torch.cos(pitch)).clamp(-1, 1))
        assert float(tilt.max()) < gains.max_tilt + 0.35


# ------------------------------------------------------------------ state helpers
def test_state_row_helpers(iris):
    a = hover_state(4, iris)
    b = hover_state(4, iris, position=torch.tensor([1.0, 2.0, -3.0]))
    mask = torch.tensor([True, False, True, False])
    c = a.where(mask, b)
    assert c.position[:, 0].tolist() == [1.0, 0.0, 1.0, 0.0]
    sub = b.index(mask)
    assert sub.num_envs == 2 and sub.position[0].tolist() == [1.0, 2.0, -3.0]
    d = a.clone()
    d.assign(torch.tensor([3]), b.index(torch.tensor([0])))
    assert d.position[:, 2].tolist() == [0.0, 0.0, 0.0, -3.0]
    assert a.position[3, 2] == 0.0  # clone is deep
    z = ControllerState.zeros(5)
    assert z.velocity_integral.shape == (5, 3) and float(z.rate_integral.abs().sum()) == 0.0


def test_hover_state_is_level_and_at_rest(iris):
    s = hover_state(3, iris, position=torch.tensor([[0.0, 0.0, -1.0]] * 3))
    assert s.quaternion.tolist() == [[1.0, 0.0, 0.0, 0.0]] * 3
    assert float(s.velocity.abs().sum()) == 0.0 and s.position[:, 2].tolist() == [-1.0] * 3
    q = quat_from_euler(0.0, 0.0, 0.0)
    assert q.tolist() == [1.0, 0.0, 0.0, 0.0]


# ------------------------------------------------------------------ validation
def _iris_dict() -> dict:
    path = Path(__file__).parents[2] / "src" / "uavrl" / "data" / "vehicles" / "iris.yaml"
    return yaml.safe_load(path.read_text())


def test_load_from_path_equals_shipped(tmp_path):
    path = tmp_path / "copy.yaml"
    path.write_text(yaml.safe_dump(_iris_dict()))
    p = load_quadrotor_params(path)
    torch.testing.assert_close(p.mixer_matrix, load_quadrotor_params("iris").mixer_matrix)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass", -1.5),
        ("mass", 0.0),
        ("inertia", [0.029, 0.0, 0.055]),
        ("inertia", [0.029, 0.055]),
        ("thrust_coefficient", -1e-6),
        ("motor_time_constant_up", 0.0),
        ("rotor_directions", [1, 1, 0.5, -1]),
        ("drag_linear", [-0.1, 0.0, 0.0]),
        ("max_rotor_speed", 100.0),  # cannot hover
        ("mass", "heavy"),
        ("mass", True),  # a bool is never a number
        ("gravity", float("inf")),
        ("inertia", [0.029, float("nan"), 0.055]),
        ("rotor_directions", [True, True, False, False]),
    ],
)
def test_bad_parameter_values_raise_naming_the_field(tmp_path, field, value):
    data = _iris_dict()
    data[field] = value
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=field):
        load_quadrotor_params(path)


def test_missing_and_unknown_fields_raise(tmp_path):
    data = _iris_dict()
    del data["torque_coefficient"]
    path = tmp_path / "missing.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="torque_coefficient"):
        load_quadrotor_params(path)
    data = _iris_dict()
    data["masss"] = 1.0
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="masss"):
        load_quadrotor_params(path)
    with pytest.raises(ValueError, match="no_such_vehicle"):
        load_quadrotor_params("no_such_vehicle")


def test_constructor_validates_and_gains_validate(iris):
    with pytest.raises(ValueError, match="mass"):
        iris.replace(mass=-2.0)
    with pytest.raises(ValueError, match="max_tilt"):
        ControllerGains(max_tilt=2.0)
    with pytest.raises(ValueError, match="velocity_p"):
        ControllerGains(velocity_p=(1.0, -1.0, 1.0))
    # zero minimum thrust: a fast descent commands a zero thrust vector, whose direction (the
    # attitude setpoint) is undefined and turned the whole state into NaN
    with pytest.raises(ValueError, match="0 < thrust_min_fraction"):
        ControllerGains(thrust_min_fraction=0.0)


def test_rate_integrator_variant_still_settles(iris):
    gains = ControllerGains(rate_i=(4.0, 4.0, 2.0))
    state, ctrl = hover_state(1, iris), ControllerState.zeros(1)
    ve = []
    for _ in range(120):  # 4 s, 3 m/s east
        cmd = torch.tensor([[0.0, 3.0, 0.0, 0.0]])
        state, ctrl = simulate(state, ctrl, cmd, ControlMode.VELOCITY, iris, gains)
        ve.append(float(state.velocity[0, 1]))
    assert _settling_time(ve, 3.0, 0.15) < 3.0
    assert float(ctrl.rate_integral.abs().max()) > 0.0  # the integrator is in use


def test_smoke_to_device_round_trip(iris, gains):
    p = iris.to("cpu")
    g = gains.to("cpu")
    torch.testing.assert_close(p.mixer_matrix, iris.mixer_matrix)
    state = hover_state(2, p).to("cpu")
    out, _ = simulate(
        state, ControllerState.zeros(2), torch.zeros(2, 4), ControlMode.VELOCITY, p, g
    )
    assert out.position.shape == (2, 3)


def test_rotor_layout_with_com_outside_is_rejected(iris):
    shifted = iris.rotor_positions.clone()
    shifted[:, 0] += 0.5  # all rotors 0.5 m ahead of the CoM
    with pytest.raises(ValueError, match="rotor_positions"):
        iris.replace(rotor_positions=shifted)
