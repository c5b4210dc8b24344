"""The IoT optimised reference: schedule decoding, the schedule follower, the relaxation
bound, the search (never worse than its start, within the bound) and its cache."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from uavrl.controllers.iot_planner import plan_tour
from uavrl.controllers.iot_reference import (
    ReferenceConfig,
    Schedule,
    cache_key,
    cached_reference,
    decode,
    fly,
    initial_params,
    optimise_reference,
    upper_bound,
)
from uavrl.physics.kinematic import load_kinematic_params, min_power
from uavrl.sensors.radio import achievable_rate
from uavrl.tasks.iot_collection import IoTCollectionConfig, IoTCollectionEnv

pytestmark = pytest.mark.usefixtures("single_torch_thread")
QUICK = ReferenceConfig(generations=2, population=6, restarts=2)


def scenes(count: int, layout: str = "uniform", seed: int = 7, **kwargs):
    env = IoTCollectionEnv(num_envs=count, layout=layout, **kwargs)
    env.reset(seed=seed)
    return env.device_position[..., :2].clone(), env.initial_data.clone()


def test_decode_orders_by_key_skips_non_positive_dwell_and_limits_the_shift():
    config = ReferenceConfig(dwell_scale=40.0, shift_scale=200.0)
    keys = [0.3, -1.0, 0.9, 0.1]
    dwell = [0.5, 0.25, -0.1, 0.0]  # devices 2 and 3 skipped
    shift = [3.0, 4.0, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0]  # device 0: norm 5 -> scaled to 200 m
    schedule = decode(torch.tensor([keys + dwell + shift], dtype=torch.float64), config)
    assert schedule.order.tolist() == [[1, 0, -1, -1]]
    assert schedule.dwell.tolist() == [[20.0, 10.0, 0.0, 0.0]]
    assert torch.allclose(schedule.shift[0, 0], torch.tensor([120.0, 160.0]))
    assert torch.allclose(schedule.shift[0, 1], torch.tensor([20.0, 40.0]))  # norm < 1: linear


def test_the_search_starts_at_the_planners_tour():
    positions, _ = scenes(3)
    task = IoTCollectionConfig()
    params = initial_params(positions, task, QUICK)
    for row in range(3):
        tour = plan_tour(np.asarray(task.start), positions[row].double().numpy(),
                         np.asarray(task.destination))  # fmt: skip
        assert decode(params[row : row + 1], QUICK).order[0].tolist() == tour


def test_a_schedule_that_skips_every_device_flies_home_and_arrives():
    positions, data = scenes(2)
    empty = Schedule(torch.full((2, 10), -1), torch.zeros(2, 10), torch.zeros(2, 10, 2))
    metrics = fly(empty, positions, data, {})
    assert metrics["reached_destination"].tolist() == [1.0, 1.0]
    assert metrics["speed_violations"].tolist() == [0.0, 0.0]
    assert metrics["acceleration_violations"].tolist() == [0.0, 0.0]
    # straight home collects only what is in reach of the diagonal in passing
    longer = fly(decode(initial_params(positions, IoTCollectionConfig(), QUICK), QUICK),
                 positions, data, {})  # fmt: skip
    assert bool((longer["data_fraction"] > metrics["data_fraction"]).all())


def test_the_upper_bound_by_hand_for_one_far_device():
    """One device at (950, 50): far from both the start (50, 50) and the destination
    (950, 950), with more data than can be uploaded: the bound is rate_max times the window
    the energy leaves, minus the fastest flights into and out of its reach."""
    task = IoTCollectionConfig(num_devices=1)
    aircraft = load_kinematic_params(task.aircraft)
    positions = torch.tensor([[[950.0, 50.0]]])
    data = torch.tensor([[5e9]], dtype=torch.float64)
    rate_max = float(
        achievable_rate(torch.tensor([[0.0, 0.0, -100.0]]), torch.zeros(1, 1, 3))[0, 0]
    )
    reach = math.sqrt(250.0**2 - 100.0**2)
    kinetic = 0.5 * aircraft.mass * (30.0**2 - aircraft.min_speed**2)
    longest = min(200.0, (18_000.0 - 1_800.0 + kinetic) / min_power(aircraft))
    t_in = (900.0 - reach) / aircraft.max_speed
    t_out = (900.0 - reach - 100.0) / aircraft.max_speed
    expected = rate_max * (longest - t_in - t_out) / 5e9
    assert float(upper_bound(positions, data, task)[0]) == pytest.approx(expected, rel=1e-9)
    assert 0.0 < expected < 1.0


def test_the_reference_is_never_worse_than_its_start_and_never_above_the_bound():
    positions, data = scenes(3)
    start = fly(decode(initial_params(positions, IoTCollectionConfig(), QUICK), QUICK),
                positions, data, {})  # fmt: skip
    result = optimise_reference(positions, data, {}, QUICK, progress=False)
    fraction = torch.tensor(result.data_fraction, dtype=torch.float64)
    assert bool((fraction >= start["data_fraction"] - 1e-9).all())
    assert bool((fraction <= torch.tensor(result.upper_bound) + 1e-9).all())
    assert all(result.feasible)
    assert len(result.restart_fractions) == 3
    assert all(len(r) == 2 for r in result.restart_fractions)
    # the best restart is the reference (flown again in a batch of its own)
    best = [max(r) for r in result.restart_fractions]
    assert result.data_fraction == pytest.approx(best, abs=1e-6)


def test_the_cache_returns_the_same_reference_and_its_key_follows_every_input(tmp_path):
    positions, data = scenes(2)
    first, file, cached = cached_reference(positions, data, {}, QUICK, tmp_path, False)
    assert not cached and file.exists()
    again, file2, cached2 = cached_reference(positions, data, {}, QUICK, tmp_path, False)
    assert cached2 and file2 == file
    assert again.to_json() == first.to_json()
    key = cache_key(positions, data, {}, QUICK)
    assert cache_key(positions + 1.0, data, {}, QUICK) != key
    assert cache_key(positions, data * 2, {}, QUICK) != key
    assert cache_key(positions, data, {"num_channels": 2}, QUICK) != key
    assert cache_key(positions, data, {}, ReferenceConfig(generations=3)) != key


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("generations", 0),
        ("restarts", 1.5),
        ("population", 1),
        ("sigma0", -1.0),
        ("dwell_scale", math.inf),
    ],  # fmt: skip
)
def test_bad_reference_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ReferenceConfig(**{field: value}).validate()
