"""The quadrotor's three forms against an independent float64 reference (quadrotor_reference.py).

Forms under test (``uavrl.physics.quadrotor``): the fast eager form (:func:`simulate`), the
reference form (``_simulate_columns``, run eagerly; what :func:`dynamics_step`,
:func:`cascaded_control` and :func:`mixer` use) and, once, :func:`compiled_simulate`.

Per agent step (8 substeps of 1/240 s) from the same start states. The start states are
sampled along seeded random-command trajectories (32 vehicles, 2 s, a fresh uniform command
every agent step, every 2nd state kept: 960 per case) that saturate everything: VELOCITY mode
with up to 15 m/s horizontal and 8 m/s vertical setpoints and any heading, RAW mode with 0 to
max thrust and +-6 rad/s rates; each with and without per-vehicle wind and a rate integrator.
In the float64 reference over 99 % of the start states hit some limit (rotor clamp, mixer
shift, tilt, thrust, rate, yaw torque or integrator bound) within the step. Whole
trajectories are not compared in these cases: the limits switch on rounding-level differences
and correct float32 implementations then part ways for good. Three decisions are even
discontinuous within a step (whether a velocity-integrator axis integrates, at the tilt limit
and at the thrust clamp, and the shorter-way-round sign of the attitude error); start states
where the reference comes within 1e-4 of such a switch (under 0.1 % of them) are left out.

One gentle trajectory (6 vehicles, 2 s, smooth velocity and heading setpoints of at most
1 m/s and 0.3 rad, constant wind, rate integrator on) in which no limit is ever reached is
compared step by step over its whole length.

Tolerances (absolute, per state field) are set from the float32 noise measured on the
development machine (AMD EPYC, AVX2; torch 2.13 CPU; 1 thread): ``python
tests/physics/test_quadrotor_reference.py`` prints the measurement. Per field, the noise is
the larger of (a) how far the fast form's result moves when every float32 input (state,
integrators, command, wind) is moved by one ulp either way (max over 4 draws), and (b) how
far the reference itself lands from its float64 result when run in float32. "forms" is the
largest error of the forms under test against the float64 reference. Max over all samples and
cases; per agent step / over the gentle trajectory:

==========================  =======  =======  =======  ======  =======  =======  =======  ======
field                       noise    forms    tol      margin  noise    forms    tol      margin
==========================  =======  =======  =======  ======  =======  =======  =======  ======
position m                  1.1e-05  1.1e-05  1e-04    9x      5.3e-05  5.3e-05  4e-04    7.5x
velocity m/s                1.4e-05  1.6e-05  1e-04    6x      9.9e-07  1.5e-06  1e-05    7x
quaternion                  1.4e-06  1.7e-06  1e-05    6x      4.9e-07  3.2e-07  4e-06    8x
angular velocity rad/s      1.5e-04  1.6e-04  1e-03    6x      3.7e-06  4.1e-06  3e-05    7x
rotor speed rad/s           2.0e-01  2.4e-01  1.5      6x      3.7e-04  3.9e-04  3e-03    7.5x
... no rotor stopped        2.0e-03  3.7e-04  1e-02    5x
velocity integral m         1.8e-07  2.1e-07  1.5e-06  7x      7.4e-07  8.0e-07  6e-06    7.5x
rate integral rad           2.5e-06  2.7e-06  2e-05    7.5x    3.3e-07  3.0e-07  3e-06    9x
==========================  =======  =======  =======  ======  =======  =======  =======  ======

(margin: tolerance over the larger of noise and forms.) The per-step rotor-speed noise is large
because of the mixer's ``sqrt`` at 0 rad/s: a rotor it stops gets the root of a ``w^2`` that
is zero up to the rounding of terms of order 1e6 rad^2/s^2, i.e. up to ~0.25 rad/s (about 80 %
of the saturating start states stop a rotor within the step). Where no rotor is stopped
("... no rotor stopped") the forms are within 3.7e-4 rad/s, and that is checked separately.

Other x86-64 CPUs (AVX-512 vs AVX2 kernels, FMA contraction) and thread counts change which
roundings happen, not how large they are: rerun with ATen's scalar kernels
(``ATEN_CPU_CAPABILITY=default``) or 2 threads, every number above stays within 1.2x.
:func:`test_tolerances_leave_a_margin_over_float32_noise` re-measures the per-step noise on
the machine that runs the tests (2 ulp draws) and requires a 3x margin there.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from functools import cache

import numpy as np
import pytest
import quadrotor_reference as ref
import torch

from uavrl.physics import quadrotor as quad
from uavrl.physics.quadrotor import (
    ControllerGains,
    ControllerState,
    ControlMode,
    QuadrotorState,
    hover_state,
    load_quadrotor_params,
    simulate,
)

DT = 1.0 / 240.0
SUBSTEPS = 8
FIELDS = ref.State.FIELDS
STEP_TOLERANCE = {
    "position": 1e-4,
    "velocity": 1e-4,
    "quaternion": 1e-5,
    "angular_velocity": 1e-3,
    "rotor_speed": 1.5,
    "velocity_integral": 1.5e-6,
    "rate_integral": 2e-5,
    "rotor_speed_running": 1e-2,  # rotor speed where the mixer stopped no rotor in the step
}
TRAJECTORY_TOLERANCE = {
    "position": 4e-4,
    "velocity": 1e-5,
    "quaternion": 4e-6,
    "angular_velocity": 3e-5,
    "rotor_speed": 3e-3,
    "velocity_integral": 6e-6,
    "rate_integral": 3e-6,
}
CASES = {  # name -> (mode, ControllerGains kwargs, per-vehicle wind)
    "velocity": (ControlMode.VELOCITY, {}, False),
    "velocity_wind_rate_i": (ControlMode.VELOCITY, {"rate_i": (2.0, 2.0, 1.0)}, True),
    "raw": (ControlMode.RAW, {}, False),
    "raw_wind_rate_i": (ControlMode.RAW, {"rate_i": (2.0, 2.0, 1.0)}, True),
}


pytestmark = pytest.mark.usefixtures("single_torch_thread")


@cache
def _iris():
    return load_quadrotor_params("iris")


@dataclasses.dataclass
class Samples:
    """Start states of one case and everything needed to step them."""

    state: QuadrotorState
    ctrl: ControllerState
    command: torch.Tensor  # (M, 4), the command of the agent step that follows each state
    wind: torch.Tensor | None  # (M, 3) m/s
    mode: ControlMode
    gains: ControllerGains


def _random_command(u: torch.Tensor, mode: ControlMode) -> torch.Tensor:
    """Uniform ``u`` in [-1, 1) -> a saturating command."""
    if mode is ControlMode.VELOCITY:  # m/s north, east, down; heading rad
        return u * torch.tensor([15.0, 15.0, 8.0, math.pi])
    thrust = _iris().max_total_thrust * (u[:, :1] + 1.0) / 2.0  # 0 .. max N
    return torch.cat([thrust, 6.0 * u[:, 1:]], dim=1)  # beyond the 3.5 / 1.5 rad/s limits


@cache
def _samples(case: str, n: int = 32, steps: int = 60, every: int = 2) -> Samples:
    mode, gain_kwargs, with_wind = CASES[case]
    gains = ControllerGains(**gain_kwargs)
    gen = torch.Generator().manual_seed(1)
    wind = None
    if with_wind:
        wind = (torch.rand(n, 3, generator=gen) * 2 - 1) * torch.tensor([5.0, 5.0, 1.0])
    state = hover_state(n, _iris(), position=torch.tensor([0.0, 0.0, -50.0]))
    ctrl = ControllerState.zeros(n)
    kept: list[tuple[QuadrotorState, ControllerState, torch.Tensor]] = []
    for step in range(steps):
        command = _random_command(torch.rand(n, 4, generator=gen) * 2 - 1, mode)
        if step % every == 0:
            kept.append((state, ctrl, command))
        state, ctrl = simulate(state, ctrl, command, mode, _iris(), gains, wind=wind)

    def cat(items):
        return type(items[0])(
            *(torch.cat(parts) for parts in zip(*map(_fields, items), strict=True))
        )

    return Samples(
        cat([s for s, _, _ in kept]),
        cat([c for _, c, _ in kept]),
        torch.cat([c for _, _, c in kept]),
        None if wind is None else wind.repeat(len(kept), 1),
        mode,
        gains,
    )


def _fields(batched) -> list[torch.Tensor]:
    return [getattr(batched, f.name) for f in dataclasses.fields(batched)]


def _numpy(t: torch.Tensor | None, dtype=np.float64) -> np.ndarray | None:
    return None if t is None else t.double().numpy().astype(dtype)


def _reference_step(s: Samples, dtype=np.float64) -> tuple[ref.State, ref.Margins]:
    """The reference's agent step from the samples (``dtype``: float64, or float32 to measure
    float32 noise)."""
    return ref.simulate(
        ref.State.of(s.state, s.ctrl, dtype),
        _numpy(s.command, dtype),
        s.mode.value,
        ref.Airframe.of(_iris(), dtype),
        ref.Gains.of(s.gains, dtype),
        dtype(DT),
        SUBSTEPS,
        _numpy(s.wind, dtype),
    )


@cache
def _reference(case: str) -> tuple[ref.State, ref.Margins]:
    return _reference_step(_samples(case))


def _errors(got: ref.State, expected: ref.State, rows: np.ndarray) -> dict[str, float]:
    """Per field, the largest absolute difference over the selected rows."""
    return {
        f: float(np.abs(getattr(got, f)[rows] - getattr(expected, f)[rows]).max()) for f in FIELDS
    }


def _step_errors(got: ref.State, expected: ref.State, margins: ref.Margins) -> dict[str, float]:
    """Per-step errors over the start states away from a switch (:data:`STEP_TOLERANCE`)."""
    rows = ~margins.near_switch()
    errors = _errors(got, expected, rows)
    running = rows & ~margins.stopped_rotor
    errors["rotor_speed_running"] = _errors(got, expected, running)["rotor_speed"]
    return errors


def _within(errors: dict[str, float], tolerance: dict[str, float]) -> dict[str, tuple]:
    """The fields whose error exceeds the tolerance: ``{field: (error, tolerance)}``."""
    return {f: (e, tolerance[f]) for f, e in errors.items() if not e <= tolerance[f]}


def _form_step(form: str, s: Samples) -> ref.State:
    iris = _iris()
    if form == "fast":
        out = simulate(s.state, s.ctrl, s.command, s.mode, iris, s.gains, DT, SUBSTEPS, s.wind)
    elif form == "reference":
        body = quad._body_constants(iris, DT)
        control = quad._control_constants(iris, s.gains, DT)
        out = quad._simulate_columns(
            s.state, s.ctrl, s.command, s.mode, SUBSTEPS, s.wind, body, control
        )
    else:  # the controller-then-physics loop of the public single-step functions
        state, ctrl = s.state, s.ctrl
        for _ in range(SUBSTEPS):
            rotor_cmd, ctrl = quad.cascaded_control(
                state, ctrl, s.command, s.mode, iris, s.gains, DT
            )
            state = quad.dynamics_step(state, rotor_cmd, iris, DT, s.wind)
        out = (state, ctrl)
    return ref.State.of(*out)


def _one_ulp(t: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """``t`` with every entry moved by one float32 ulp, up or down at random."""
    up = torch.randint(0, 2, t.shape, generator=gen).bool()
    return torch.where(
        up,
        torch.nextafter(t, torch.full_like(t, math.inf)),
        torch.nextafter(t, torch.full_like(t, -math.inf)),
    )


def _step_noise(case: str, draws: int) -> dict[str, float]:
    """Float32 noise of one agent step (module docstring): per :data:`STEP_TOLERANCE` key, the
    larger of the fast form's one-ulp spread and the float32 reference's error."""
    expected, margins = _reference(case)
    float32_run, _ = _reference_step(_samples(case), np.float32)
    assert float32_run.rotor_speed.dtype == np.float32
    noise = _step_errors(float32_run, expected, margins)
    base = _form_step("fast", _samples(case))
    spread = _ulp_spread(_samples(case), draws)
    moved = ref.State(**{f: getattr(base, f) + getattr(spread, f) for f in FIELDS})
    for key, e in _step_errors(moved, base, margins).items():
        noise[key] = max(noise[key], e)
    return noise


def _ulp_spread(s: Samples, draws: int, seed: int = 2) -> ref.State:
    """Per field and row, the largest change of the fast form's step over ``draws`` one-ulp
    perturbations of every input (as a ``ref.State`` of absolute differences)."""
    gen = torch.Generator().manual_seed(seed)
    base = _form_step("fast", s)
    spread = {f: np.zeros_like(getattr(base, f)) for f in FIELDS}
    for _ in range(draws):
        moved = dataclasses.replace(
            s,
            state=s.state._map(lambda t: _one_ulp(t, gen)),
            ctrl=s.ctrl._map(lambda t: _one_ulp(t, gen)),
            command=_one_ulp(s.command, gen),
            wind=None if s.wind is None else _one_ulp(s.wind, gen),
        )
        out = _form_step("fast", moved)
        for f in FIELDS:
            spread[f] = np.maximum(spread[f], np.abs(getattr(out, f) - getattr(base, f)))
    return ref.State(**spread)


# ------------------------------------------------------------------ per agent step
@pytest.mark.parametrize("case", list(CASES))
def test_samples_saturate_and_few_are_near_a_switch(case):
    s = _samples(case)
    _, margins = _reference(case)
    assert float(margins.limited.mean()) > 0.95  # nearly all meet some limit within the step
    assert float(margins.near_switch().mean()) < 0.01
    w = s.state.rotor_speed
    assert float(w.max()) > 1099.0 and float(w.min()) < 50.0  # rotors near both ends
    if s.mode is ControlMode.VELOCITY:
        assert float(margins.tilt.min()) < 0.5 and bool((margins.thrust < 1.0).any())


@pytest.mark.parametrize("form", ["fast", "reference", "single_steps"])
@pytest.mark.parametrize("case", list(CASES))
def test_one_agent_step_matches_reference(case, form):
    expected, margins = _reference(case)
    got = _form_step(form, _samples(case))
    assert not _within(_step_errors(got, expected, margins), STEP_TOLERANCE)


@pytest.mark.parametrize("case", list(CASES))
def test_fast_form_matches_the_reference_form(case):
    """The eager optimisation against the src reference form directly, same tolerances."""
    _, margins = _reference(case)
    fast, columns = _form_step("fast", _samples(case)), _form_step("reference", _samples(case))
    assert not _within(_step_errors(fast, columns, margins), STEP_TOLERANCE)


@pytest.mark.parametrize("case", list(CASES))
def test_reference_form_equals_its_single_step_functions_bit_for_bit(case):
    """:func:`dynamics_step` and :func:`cascaded_control` are the reference form, one substep
    each: looping them reproduces ``_simulate_columns`` exactly."""
    s = _samples(case)
    loop, columns = _form_step("single_steps", s), _form_step("reference", s)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(loop, f), getattr(columns, f), err_msg=f)


@pytest.mark.parametrize("case", list(CASES))
def test_tolerances_leave_a_margin_over_float32_noise(case):
    """Re-measure the float32 noise here (the reference run in float32; the fast form moved by
    one ulp, 2 draws) and require the tolerances to be at least 3x it."""
    noise = _step_noise(case, draws=2)
    assert not _within({f: 3 * e for f, e in noise.items()}, STEP_TOLERANCE)


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
def test_compiled_simulate_matches_reference():
    """One compile: RAW mode with wind and the rate integrator (VELOCITY mode is compiled in
    the urban-pursuit tests)."""
    case = "raw_wind_rate_i"
    s = _samples(case)
    expected, margins = _reference(case)
    out = quad.compiled_simulate()(
        s.state, s.ctrl, s.command, s.mode, _iris(), s.gains, DT, SUBSTEPS, s.wind
    )
    got = ref.State.of(*out)
    assert not _within(_step_errors(got, expected, margins), STEP_TOLERANCE)


# ------------------------------------------------------------------ gentle trajectory
GENTLE_STEPS, GENTLE_ENVS = 60, 6
GENTLE_GAINS = {"rate_i": (2.0, 2.0, 1.0)}
GENTLE_WIND = (2.0, -1.0, 0.0)  # m/s, NED


def _gentle_commands() -> list[torch.Tensor]:
    """Smooth setpoints: per vehicle and axis ``A (sin(2 pi 0.5 t + phi) - sin(phi))``, with
    ``A`` up to 1 m/s (north, east), 0.5 m/s (down) and 0.3 rad (heading); zero at t = 0."""
    gen = torch.Generator().manual_seed(4)
    amplitude = (torch.rand(GENTLE_ENVS, 4, generator=gen) * 2 - 1) * torch.tensor(
        [1.0, 1.0, 0.5, 0.3]
    )
    phase = torch.rand(GENTLE_ENVS, 4, generator=gen) * 2 * math.pi
    return [
        amplitude * (torch.sin(math.pi * step / 30.0 + phase) - torch.sin(phase))
        for step in range(GENTLE_STEPS)
    ]


def _gentle_start() -> tuple[QuadrotorState, ControllerState]:
    position = torch.tensor([0.0, 0.0, -50.0])
    return hover_state(GENTLE_ENVS, _iris(), position=position), ControllerState.zeros(GENTLE_ENVS)


def _gentle_reference(dtype=np.float64) -> tuple[list[ref.State], np.ndarray]:
    state, ctrl = _gentle_start()
    s = ref.State.of(state, ctrl, dtype)
    airframe = ref.Airframe.of(_iris(), dtype)
    gains = ref.Gains.of(ControllerGains(**GENTLE_GAINS), dtype)
    wind = np.array(GENTLE_WIND, dtype=dtype)
    limited = np.zeros(GENTLE_ENVS, dtype=bool)
    out = []
    for command in _gentle_commands():
        s, margins = ref.simulate(
            s, _numpy(command, dtype), "velocity", airframe, gains, dtype(DT), SUBSTEPS, wind
        )
        limited |= margins.limited
        out.append(s)
    return out, limited


def _gentle_form(form: str, commands=None, start=None) -> list[ref.State]:
    iris, gains = _iris(), ControllerGains(**GENTLE_GAINS)
    state, ctrl = start or _gentle_start()
    wind = torch.tensor(GENTLE_WIND)
    out = []
    for command in commands or _gentle_commands():
        if form == "fast":
            state, ctrl = simulate(
                state, ctrl, command, ControlMode.VELOCITY, iris, gains, wind=wind
            )
        else:
            body = quad._body_constants(iris, DT)
            control = quad._control_constants(iris, gains, DT)
            state, ctrl = quad._simulate_columns(
                state, ctrl, command, ControlMode.VELOCITY, SUBSTEPS, wind, body, control
            )
        out.append(ref.State.of(state, ctrl))
    return out


def _trajectory_errors(got: list[ref.State], expected: list[ref.State]) -> dict[str, float]:
    rows = np.ones(GENTLE_ENVS, dtype=bool)
    per_step = [_errors(g, e, rows) for g, e in zip(got, expected, strict=True)]
    return {f: max(e[f] for e in per_step) for f in FIELDS}


def test_gentle_trajectory_reaches_no_limit_and_moves():
    expected, limited = _gentle_reference()
    assert not limited.any()
    assert max(float(np.abs(s.velocity).max()) for s in expected) > 0.5
    assert max(float(np.abs(s.angular_velocity[:, 2]).max()) for s in expected) > 0.2
    assert max(float(np.abs(s.rate_integral).max()) for s in expected) > 1e-3


@pytest.mark.parametrize("form", ["fast", "reference"])
def test_gentle_trajectory_matches_reference(form):
    expected, _ = _gentle_reference()
    got = _gentle_form(form)
    assert not _within(_trajectory_errors(got, expected), TRAJECTORY_TOLERANCE)


# ------------------------------------------------------------------ measurement
def _measure() -> None:  # pragma: no cover - prints the numbers of the module docstring
    torch.set_num_threads(1)
    keys = list(STEP_TOLERANCE)
    step_noise = {f: 0.0 for f in keys}
    form_error = {f: 0.0 for f in keys}
    for case in CASES:
        expected, margins = _reference(case)
        near, stopped = margins.near_switch(), margins.stopped_rotor
        print(
            f"{case}: {int(near.sum())} of {near.size} start states near a switch, "
            f"{int(stopped.sum())} with a rotor stopped"
        )
        for f, e in _step_noise(case, draws=4).items():
            step_noise[f] = max(step_noise[f], e)
        for form in ("fast", "reference", "single_steps"):
            for f, e in _step_errors(_form_step(form, _samples(case)), expected, margins).items():
                form_error[f] = max(form_error[f], e)
    expected, _ = _gentle_reference()
    float32_run, _ = _gentle_reference(np.float32)
    traj_noise = _trajectory_errors(float32_run, expected)
    gen = torch.Generator().manual_seed(3)
    base = _gentle_form("fast")
    for _ in range(4):
        start = tuple(x._map(lambda t: _one_ulp(t, gen)) for x in _gentle_start())
        moved = _gentle_form("fast", [_one_ulp(c, gen) for c in _gentle_commands()], start)
        for f, e in _trajectory_errors(moved, base).items():
            traj_noise[f] = max(traj_noise[f], e)
    traj_error = {f: 0.0 for f in FIELDS}
    for form in ("fast", "reference"):
        for f, e in _trajectory_errors(_gentle_form(form), expected).items():
            traj_error[f] = max(traj_error[f], e)
    print(f"{'':19s} {'per agent step':^26s} | {'gentle trajectory':^26s}")
    print(f"{'field':19s} {'noise':>8s} {'forms':>8s} {'tol':>8s} | {'noise':>8s} {'forms':>8s}")
    for f in keys:
        row = f"{f:19s} {step_noise[f]:8.2e} {form_error[f]:8.2e} {STEP_TOLERANCE[f]:8.1e}"
        if f in TRAJECTORY_TOLERANCE:
            row += f" | {traj_noise[f]:8.2e} {traj_error[f]:8.2e} {TRAJECTORY_TOLERANCE[f]:8.1e}"
        print(row)


if __name__ == "__main__":
    _measure()
