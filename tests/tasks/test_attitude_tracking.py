"""Behaviour of uavrl/AttitudeTracking-v0 against hand-checkable numbers and the env contract."""

from __future__ import annotations

import math
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import uavrl  # noqa: F401  (registers the ids)
from uavrl.physics.rotations import quat_from_euler
from uavrl.tasks.attitude_tracking import (
    CHANGE_ORDER,
    AttitudeTrackingEnv,
    ChangePreset,
    parse_change,
)

DEG = math.pi / 180.0


def test_check_env_passes_for_registered_id():
    env = gym.make("uavrl/AttitudeTracking-v0")
    check_env(env.unwrapped, skip_render_check=True)
    assert uavrl.get_task("attitude-tracking").env_id == "uavrl/AttitudeTracking-v0"


def test_make_vec_gives_native_batched_env_with_aerosonde():
    env = gym.make_vec(
        "uavrl/AttitudeTracking-v0",
        num_envs=3,
        vectorization_mode="vector_entry_point",
        aircraft="aerosonde",
    )
    assert isinstance(env, AttitudeTrackingEnv)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (3, 16) and env.params.mass == 11.0


def test_start_conditions_follow_the_line():
    env = AttitudeTrackingEnv(256)
    obs, _ = env.reset(seed=2)
    roll, pitch, yaw = env.attitude()
    assert float(env.v_ref.min()) >= 25.0 and float(env.v_ref.max()) <= 40.0
    assert float(yaw.min()) < -2.5 and float(yaw.max()) > 2.5  # spread over +/-180 deg
    alt = -env.fw.position[:, 2]
    assert float(alt.min()) >= 200.0 and float(alt.max()) <= 400.0
    assert float(roll.abs().max()) < 1e-3 and float(env.fw.angular_velocity.abs().max()) == 0
    # trimmed: pitch equals the trim angle of attack (level flight), airspeed equals V_ref
    va = env.fw.velocity.norm(dim=-1)
    torch.testing.assert_close(va, env.v_ref, atol=1e-3, rtol=0)
    torch.testing.assert_close(pitch, env.theta_0, atol=1e-5, rtol=0)
    # observation starts with zero errors and the trim action as previous action
    assert float(obs[:, :2].abs().max()) < 1e-5
    torch.testing.assert_close(obs[:, 12:], env.trim_action)


def test_same_seed_same_trajectory_bit_for_bit():
    a, b = AttitudeTrackingEnv(4, change="random"), AttitudeTrackingEnv(4, change="random")
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    gen = torch.Generator().manual_seed(0)
    for _ in range(60):
        act = (a.trim_action + 0.05 * torch.randn(4, 4, generator=gen)).clamp(-1, 1)
        oa, ra, ta, _, ia = a.step(act)
        ob, rb, tb, _, ib = b.step(act)
        assert torch.equal(oa, ob) and torch.equal(ra, rb) and torch.equal(ta, tb)
        assert torch.equal(ia["cost"], ib["cost"])


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
@pytest.mark.slow
def test_compiled_physics_flies_the_same_trajectory():
    """compile_physics=True (compiled_rk4_step on the full batch) matches eager to rounding,
    in moderate turbulence (wind changes every step)."""
    kwargs = {"change": "wind_moderate"}
    plain = AttitudeTrackingEnv(3, **kwargs)
    fast = AttitudeTrackingEnv(3, compile_physics=True, **kwargs)
    plain.reset(seed=5)
    fast.reset(seed=5)
    gen = torch.Generator().manual_seed(1)
    for _ in range(50):  # 1 s
        act = (plain.trim_action + 0.1 * torch.randn(3, 4, generator=gen)).clamp(-1, 1)
        plain.step(act)
        fast.step(act)
    assert float(plain.wind.norm(dim=-1).min()) > 1.0  # the wind really blew
    for name in ("position", "velocity", "quaternion", "angular_velocity", "actuators"):
        torch.testing.assert_close(
            getattr(fast.fw, name), getattr(plain.fw, name), rtol=1e-4, atol=1e-4
        )


def _separate_terms(env):
    """The step's flight terms from the env's public helpers, one at a time."""
    from uavrl.physics.fixed_wing import air_data

    roll, pitch, yaw = env.attitude()
    va, alpha, beta = air_data(env.fw, env.wind)
    return roll, pitch, yaw, va, alpha, beta, env.load_factor()


def test_the_fused_flight_terms_are_the_separate_ones_bit_for_bit():
    """``flight_terms`` (what a step reads once) equals attitude(), air_data() and
    load_factor() computed separately, exactly, in turbulence and off trim."""
    env = AttitudeTrackingEnv(16, change="wind_moderate")
    env.reset(seed=2)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        env.step((env.trim_action + 0.3 * torch.randn(16, 4, generator=gen)).clamp(-1, 1))
    fused = env._flight_terms()
    for a, b in zip(fused, _separate_terms(env), strict=True):
        assert torch.equal(a, b)


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
@pytest.mark.slow
def test_compiled_flight_terms_match_eager_to_rounding():
    """compile_physics also fuses the step's flight terms (one loop over the batch): equal to
    the separate eager terms to float32 rounding."""
    env = AttitudeTrackingEnv(16, change="wind_moderate", compile_physics="on")
    env.reset(seed=2)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        env.step((env.trim_action + 0.3 * torch.randn(16, 4, generator=gen)).clamp(-1, 1))
    for a, b in zip(env._flight_terms(), _separate_terms(env), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_trimmed_start_holds_attitude_with_the_trim_action():
    env = AttitudeTrackingEnv(8, aircraft="uav30")
    env.reset(seed=3)
    _, pitch0, yaw0 = env.attitude()
    for _ in range(150):  # 3 s, before the first step at 2 s matters only for the command
        _, _, term, _, info = env.step(env.trim_action)
        assert not bool(term.any()) and float(info["cost"].max()) == 0.0
    roll, pitch, yaw = env.attitude()
    assert float((pitch - pitch0).abs().max()) < 0.5 * DEG
    assert float(roll.abs().max()) < 0.5 * DEG
    va = env.fw.velocity.norm(dim=-1)
    assert float((va - env.v_ref).abs().max()) < 0.2


def test_step_commands_appear_at_the_configured_times_within_range():
    env = AttitudeTrackingEnv(512, first_step_time=1.0, second_step_time=1.5, episode_time=3.0)
    env.reset(seed=4)
    k1, k2 = env.step_index_1, env.step_index_2
    assert (k1, k2) == (50, 75)
    amp = env.step_amplitudes / DEG
    p, y = amp[:, :, 0].abs(), amp[:, :, 1].abs()
    assert float(p.min()) >= 2.0 and float(p.max()) <= 8.0
    assert float(y.min()) >= 5.0 and float(y.max()) <= 20.0
    assert bool((torch.sign(amp[:, 0, 0]) == -torch.sign(amp[:, 1, 0])).all())
    for k, expected in [(0, 0), (k1 - 1, 0), (k1, 1), (k2 - 1, 1), (k2, 2)]:
        pc, yc = env.commands(torch.full((512,), k))
        want_p = env.theta_0 + env.step_amplitudes[:, :expected, 0].sum(1)
        want_y = env.psi_0 + env.step_amplitudes[:, :expected, 1].sum(1)
        torch.testing.assert_close(pc, want_p)
        dy = torch.remainder(yc - want_y + math.pi, 2 * math.pi) - math.pi
        assert float(dy.abs().max()) < 1e-5
    # through the env: the pitch-error observation jumps exactly at the agent step k1
    small = AttitudeTrackingEnv(2, first_step_time=1.0, second_step_time=1.5, episode_time=3.0)
    obs, _ = small.reset(seed=5)
    for k in range(1, k1 + 1):
        obs, *_ = small.step(small.trim_action)
        if k < k1:
            assert float(obs[:, 0].abs().max()) < 0.1 * DEG
    torch.testing.assert_close(obs[:, 0], small.step_amplitudes[:, 0, 0], atol=2e-3, rtol=0)


def _set_roll(env, roll_deg):
    _, pitch, yaw = env.attitude()
    roll = torch.full_like(pitch, roll_deg * DEG)
    env.fw.quaternion = quat_from_euler(roll, pitch, yaw)


def test_cost_is_one_outside_the_envelope_and_zero_inside():
    env = AttitudeTrackingEnv(3)
    env.reset(seed=6)
    _set_roll(env, 60.0)  # beyond the 45 deg roll limit, short of the 80 deg termination
    env.fw.position[1, 2] = -50.0  # row 1 also below the 100 m altitude floor
    _, _, term, _, info = env.step(env.trim_action)
    assert torch.equal(info["cost"], torch.ones(3)) and not bool(term.any())
    env.reset(seed=6)
    _, _, _, _, info = env.step(env.trim_action)
    assert torch.equal(info["cost"], torch.zeros(3))


def test_loss_of_control_terminates_with_penalty_and_metrics():
    env = AttitudeTrackingEnv(2)
    env.reset(seed=8)
    _set_roll(env, 85.0)
    obs, reward, term, trunc, info = env.step(env.trim_action)
    assert bool(term.all()) and not bool(trunc.any())
    assert float(reward.max()) < -8.0
    assert torch.equal(info["episode"]["loss_of_control"], torch.ones(2))
    assert float(info["episode"]["max_abs_roll_deg"].min()) > 80.0
    assert float(obs[:, 2].abs().max()) < 1e-3  # autoreset: fresh level start
    assert float(info["final_obs"][:, 2].abs().min()) > 80 * DEG


def test_change_presets_selectable_and_bad_names_rejected():
    assert parse_change("WIND_SEVERE") is ChangePreset.WIND_SEVERE
    env = AttitudeTrackingEnv(64, change="random")
    env.reset(seed=9)
    assert len(torch.unique(env.preset)) == len(CHANGE_ORDER)
    env.reset(seed=9, options={"change": "control_loss"})
    assert bool((env.preset == CHANGE_ORDER.index(ChangePreset.CONTROL_LOSS)).all())
    assert torch.allclose(env.effectiveness[:, :3], torch.full((64, 3), 0.6))
    env.reset(seed=9, options={"change": ChangePreset.WIND_MODERATE})
    assert float(env.steady_wind.norm(dim=-1).min()) == pytest.approx(6.0, abs=1e-4)
    with pytest.raises(ValueError, match="allowed: nominal, aero_error"):
        env.reset(options={"change": "hurricane"})
    with pytest.raises(ValueError, match="unknown change preset"):
        AttitudeTrackingEnv(1, change="bogus")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"wind": 3})
    with pytest.raises(ValueError, match="unknown AttitudeTracking option"):
        AttitudeTrackingEnv(1, aircraf="uav30")
    with pytest.raises(ValueError, match="step times"):
        AttitudeTrackingEnv(1, first_step_time=12.0)


def test_control_loss_start_is_still_trimmed():
    env = AttitudeTrackingEnv(4, change="control_loss")
    env.reset(seed=10)
    _, pitch0, _ = env.attitude()
    for _ in range(50):
        env.step(env.trim_action)
    _, pitch, _ = env.attitude()
    assert float((pitch - pitch0).abs().max()) < 0.5 * DEG


@pytest.mark.parametrize(
    "action, message",
    [
        (torch.zeros(2, 3), "shape"),
        (torch.full((2, 4), math.nan), "NaN"),
        (torch.full((2, 4), math.inf), "NaN or inf"),
        (torch.full((2, 4), 1.5), "outside the action space"),
        (np.array([["a"] * 4] * 2), "numeric"),
    ],
)
def test_bad_actions_are_rejected_with_a_clear_error(action, message):
    env = AttitudeTrackingEnv(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.step(action)


def test_episode_change_names_each_rows_drawn_preset():
    env = AttitudeTrackingEnv(num_envs=2, change="wind_light")
    env.reset(seed=5)
    assert env.episode_change(1) is ChangePreset.WIND_LIGHT
    env = AttitudeTrackingEnv(num_envs=16, change="random")
    env.reset(seed=9)
    drawn = [env.episode_change(row) for row in range(16)]
    assert drawn == [CHANGE_ORDER[int(i)] for i in env.preset]
    assert ChangePreset.RANDOM not in drawn and len(set(drawn)) > 1
