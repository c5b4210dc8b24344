"""The procedural device-layout families and explicit scenes of IoTCollection-v0."""

from __future__ import annotations

import math

import pytest
import torch

from uavrl.tasks.iot_collection import (
    FAMILY_LAYOUTS,
    FIXED_LAYOUTS,
    IoTCollectionEnv,
    IoTScene,
    Layout,
)
from uavrl.tasks.iot_layouts import (
    EDGE,
    FAMILIES,
    HELDOUT_FAMILIES,
    TRAINING_FAMILIES,
    Family,
    fit_in_region,
    sample_family,
)

L = 1000.0
EPISODES, DEVICES = 64, 10
# Positions are float32 in units of L times L = 1000 m: a few ulp of 1.0, times 1000.
TOL_M = 1e-3


def draw(family: Family, seed: int = 0, m: int = EPISODES, d: int = DEVICES) -> torch.Tensor:
    return sample_family(family, m, d, L, torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_gives_d_devices_per_episode_inside_the_band(family):
    xy = draw(family)
    assert xy.shape == (EPISODES, DEVICES, 2)
    assert bool(((xy >= EDGE * L - TOL_M) & (xy <= (1 - EDGE) * L + TOL_M)).all())
    assert torch.equal(xy, draw(family)), "same generator seed, same layouts"
    assert not torch.equal(xy, draw(family, seed=1))


def test_the_training_and_held_out_families_are_disjoint_and_cover_all():
    assert set(TRAINING_FAMILIES).isdisjoint(HELDOUT_FAMILIES)
    assert set(TRAINING_FAMILIES) | set(HELDOUT_FAMILIES) == set(Family)


def test_a_ring_is_evenly_spaced_on_one_circle():
    xy = draw(Family.RING).double()
    centre = xy.mean(dim=1, keepdim=True)  # D evenly spaced points: the centroid is the centre
    radius = (xy - centre).norm(dim=-1)
    assert torch.allclose(radius, radius[:, :1].expand_as(radius), atol=TOL_M)
    assert bool(((radius[:, 0] >= 0.2 * L - TOL_M) & (radius[:, 0] <= 0.35 * L + TOL_M)).all())
    angle = torch.atan2(xy[..., 1] - centre[..., 1], xy[..., 0] - centre[..., 0])
    gaps = torch.diff(angle.sort(dim=1).values, dim=1)
    assert torch.allclose(gaps, torch.full_like(gaps, 2 * math.pi / DEVICES), atol=1e-5)


def test_a_line_is_straight_and_evenly_spaced():
    xy = draw(Family.LINE).double()
    centred = xy - xy.mean(dim=1, keepdim=True)
    singular = torch.linalg.svdvals(centred)  # (m, 2): a line has rank 1
    assert bool((singular[:, 1] < 1e-2).all())
    direction = torch.linalg.svd(centred).Vh[:, 0]  # (m, 2)
    along = (centred * direction[:, None]).sum(-1).sort(dim=1).values
    gaps = torch.diff(along, dim=1)
    assert torch.allclose(gaps, gaps[:, :1].expand_as(gaps), atol=TOL_M)


def test_an_s_curve_leaves_its_line():
    xy = draw(Family.S_CURVE).double()
    singular = torch.linalg.svdvals(xy - xy.mean(dim=1, keepdim=True))
    # amplitude >= 0.1 L over >= one period: the cross-line spread is far from 0
    assert bool((singular[:, 1] > 0.1 * L).all())


def test_an_arc_lies_on_a_circle_with_equal_angular_steps():
    xy = draw(Family.ARC).double()
    # circle through the points by least squares: x^2 + y^2 = 2 a x + 2 b y + c
    a = torch.cat([2 * xy, torch.ones(EPISODES, DEVICES, 1, dtype=xy.dtype)], dim=-1)
    rhs = xy.square().sum(-1, keepdim=True)
    coef = torch.linalg.lstsq(a, rhs).solution.squeeze(-1)  # (m, 3)
    centre = coef[:, None, :2]
    radius = (xy - centre).norm(dim=-1)
    assert torch.allclose(radius, radius[:, :1].expand_as(radius), atol=0.05)
    angle = torch.atan2(xy[..., 1] - centre[..., 1], xy[..., 0] - centre[..., 0])
    # unwrap around the arc's middle, then the sorted angles step evenly
    mid = torch.atan2(*(xy - centre).mean(dim=1).flip(-1).unbind(-1))
    rel = torch.remainder(angle - mid[:, None] + math.pi, 2 * math.pi) - math.pi
    gaps = torch.diff(rel.sort(dim=1).values, dim=1)
    assert torch.allclose(gaps, gaps[:, :1].expand_as(gaps), atol=1e-4)
    span = gaps[:, 0] * DEVICES  # D steps of span / D
    assert bool(((span > math.radians(90) - 1e-3) & (span < math.radians(270) + 1e-3)).all())


def nearest_neighbour_distance(xy: torch.Tensor) -> torch.Tensor:
    dist = torch.cdist(xy, xy) + torch.eye(xy.shape[1]) * 1e9
    return dist.min(dim=-1).values.mean()


def test_clustered_devices_sit_closer_together_than_uniform_ones():
    clustered = nearest_neighbour_distance(draw(Family.CLUSTERED, m=512))
    uniform = nearest_neighbour_distance(draw(Family.UNIFORM, m=512))
    # 10 uniform points in a square of side >= 0.5 L: ~0.5 * side / sqrt(10) >= 80 m apart;
    # clustered ones at most 4 clusters with sigma <= 0.08 L
    assert clustered < 0.6 * uniform


def test_uniform_layouts_fill_a_square_no_wider_than_0_9_l():
    xy = draw(Family.UNIFORM)
    extent = xy.amax(dim=1) - xy.amin(dim=1)
    assert bool((extent <= 0.9 * L + TOL_M).all())


def test_fit_in_region_keeps_the_shape_and_moves_the_least():
    inside = torch.tensor([[[0.2, 0.3], [0.4, 0.5]]])
    assert torch.equal(fit_in_region(inside), inside)
    shifted = fit_in_region(inside + torch.tensor([0.6, 0.0]))  # north edge at 1.0 > 0.95
    assert torch.allclose(shifted, torch.tensor([[[0.75, 0.3], [0.95, 0.5]]]))
    wide = torch.tensor([[[-0.5, 0.5], [1.5, 0.5]]])  # 2.0 wide: scaled by 0.9 / 2.0
    fitted = fit_in_region(wide)
    assert torch.allclose(fitted, torch.tensor([[[0.05, 0.5], [0.95, 0.5]]]))


# --------------------------------------------------------------------------- in the env
def test_the_families_mix_draws_only_training_families_and_held_out_only_the_others():
    for layout, allowed in ((Layout.FAMILIES, TRAINING_FAMILIES),
                            (Layout.HELDOUT, HELDOUT_FAMILIES)):  # fmt: skip
        env = IoTCollectionEnv(num_envs=256, layout=layout)
        env.reset(seed=3)
        drawn = {env.episode_layout(row).value for row in range(env.num_envs)}
        assert drawn == {f.value for f in allowed}


@pytest.mark.parametrize("layout", FAMILY_LAYOUTS)
def test_a_family_layout_is_its_generator_plus_the_envs_jitter(layout):
    env = IoTCollectionEnv(num_envs=8, layout=layout, layout_jitter=0.0)
    env.reset(seed=5)
    assert all(env.episode_layout(row) is layout for row in range(8))
    # the env draws the family pick first, then the family's layouts, from its generator
    gen = torch.Generator().manual_seed(5)
    torch.randint(0, 1, (8,), generator=gen)
    expected = sample_family(Family(layout.value), 8, 10, L, gen)
    assert torch.equal(env.device_position[..., :2], expected)
    assert torch.equal(env.device_position[..., 2], torch.zeros(8, 10))


def test_the_line_layouts_draw_the_same_scenes_as_before_the_families():
    """A-D, random and mixed: the same device positions for a seed as the draw order of
    earlier releases (which layout, uniform, jitter), so the line's tables do not move."""
    env = IoTCollectionEnv(num_envs=4, layout="mixed")
    env.reset(seed=11)
    gen = torch.Generator().manual_seed(11)
    which = torch.randint(0, 4, (4,), generator=gen)
    torch.rand(4, 10, 2, generator=gen)  # the uniform draw, unused by A-D
    jitter = 15.0 * torch.randn(4, 10, 2, generator=gen)
    nominal = torch.stack([env._nominal[layout] for layout in FIXED_LAYOUTS])
    expected = (nominal[which] + jitter).clamp(0.0, L)
    assert torch.equal(env.device_position[..., :2], expected)


def test_a_scene_places_the_given_devices_and_data_exactly_until_a_layout_replaces_it():
    env = IoTCollectionEnv(num_envs=2, num_devices=3)
    positions = torch.tensor([[[100.0, 200.0], [300.0, 400.0], [500.0, 600.0]]] * 2)
    positions[1] += 50.0
    data = torch.tensor([[1e8, 2e8, 3e8], [4e7, 5e7, 6e7]], dtype=torch.float64)
    env.reset(seed=0, options={"scene": IoTScene(positions, data)})
    assert torch.equal(env.device_position[..., :2], positions)
    assert torch.equal(env.initial_data, data) and torch.equal(env.remaining_data, data)
    assert env.episode_layout(0) is None
    env.reset(seed=1)  # a later reset keeps the scene
    assert torch.equal(env.device_position[..., :2], positions)
    env.reset(seed=1, options={"layout": "ring"})
    assert env.episode_layout(0) is Layout.RING
    assert not torch.equal(env.device_position[..., :2], positions)


@pytest.mark.parametrize(
    ("scene", "message"),
    [
        (IoTScene(torch.zeros(2, 4, 2), torch.ones(2, 3)), "scene.positions must have shape"),
        (IoTScene(torch.zeros(2, 3, 2), torch.ones(3)), "scene.data_bits must have shape"),
        (IoTScene(torch.full((2, 3, 2), 2000.0), torch.ones(2, 3)), "in the region"),
        (IoTScene(torch.zeros(2, 3, 2), torch.zeros(2, 3)), "finite and > 0"),
        ("A", "scene must be an IoTScene"),
    ],
)
def test_a_bad_scene_is_refused_naming_the_field(scene, message):
    env = IoTCollectionEnv(num_envs=2, num_devices=3)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options={"scene": scene})


# --------------------------------------------------------------------------- variable counts
def test_device_counts_are_drawn_per_episode_and_absent_slots_hold_nothing():
    env = IoTCollectionEnv(num_envs=64, num_devices=12, min_devices=5, layout="families")
    obs, _ = env.reset(seed=2)
    counts = env.present.sum(dim=1)
    assert int(counts.min()) >= 5 and int(counts.max()) <= 12 and len(set(counts.tolist())) > 3
    # the present devices are the first slots; absent ones have no data and no link
    assert torch.equal(env.present, torch.arange(12)[None, :] < counts[:, None])
    assert bool((env.initial_data[~env.present] == 0).all())
    assert bool((env.initial_data[env.present] >= 80e6).all())
    for _ in range(30):
        action = {"path": torch.zeros(64, 2), "allocation": torch.full((64, 3), 12)}
        obs, _, _, _, info = env.step(action)
        assert bool((env.rates[~env.present] == 0).all())
    assert obs.shape == (64, 9 + 6 * 12) and env.single_observation_space.contains(obs[0].numpy())


def test_a_ring_is_spread_over_the_devices_that_exist():
    env = IoTCollectionEnv(num_envs=32, num_devices=12, min_devices=4, layout="ring",
                           layout_jitter=0.0)  # fmt: skip
    env.reset(seed=4)
    for row in range(32):
        n = int(env.present[row].sum())
        xy = env.device_position[row, :n, :2].double()
        centre = xy.mean(dim=0)
        angle = torch.atan2(*(xy - centre).T.flip(0)).sort().values
        gaps = torch.diff(angle)
        assert torch.allclose(gaps, torch.full_like(gaps, 2 * math.pi / n), atol=1e-4)


def test_channels_beyond_the_usable_count_carry_nothing():
    kwargs = {"num_devices": 4, "num_channels": 4, "min_channels": 1, "layout": "A"}
    env = IoTCollectionEnv(num_envs=16, **kwargs)
    env.reset(seed=9)
    usable = env.usable_channels.clone()
    assert int(usable.min()) >= 1 and int(usable.max()) <= 4 and len(set(usable.tolist())) > 1
    idle = IoTCollectionEnv(num_envs=16, **kwargs)
    idle.reset(seed=9)
    all_four = torch.tensor([[0, 1, 2, 3]] * 16)
    only_usable = torch.where(torch.arange(4)[None, :] < usable[:, None], all_four, 4)
    for _ in range(20):  # the straight flight arrives after about 36 steps
        env.step({"path": torch.zeros(16, 2), "allocation": all_four})
        idle.step({"path": torch.zeros(16, 2), "allocation": only_usable})
    assert torch.equal(env.remaining_data, idle.remaining_data)
    assert bool((env.remaining_data < env.initial_data).any())  # it did collect


def test_the_count_layout_is_named_by_split_observation():
    from uavrl.tasks.iot_collection import split_observation

    env = IoTCollectionEnv(num_envs=8, num_devices=6, min_devices=2, num_channels=4,
                           min_channels=2)  # fmt: skip
    obs, _ = env.reset(seed=1)
    parts = split_observation(obs, 6)
    assert torch.equal(parts.present, env.present)
    assert torch.allclose(parts.usable_channels, env.usable_channels.float() / 4)
    assert torch.equal(parts.available, (env.rates > 0) & (env.remaining_data > 0))
    plain = IoTCollectionEnv(num_envs=2, num_devices=6).reset(seed=1)[0]
    assert split_observation(plain, 6).present is None
    fixed = IoTCollectionEnv(num_envs=2, num_devices=6, count_features=True).reset(seed=1)[0]
    assert bool(split_observation(fixed, 6).present.all())


def test_the_planner_flies_variable_counts_and_never_tours_an_absent_slot():
    from uavrl.controllers.iot_planner import IoTPlannerPolicy
    from uavrl.eval.iot_collection import run_layout

    kwargs = {"num_devices": 12, "min_devices": 5, "num_channels": 4, "min_channels": 1}
    result = run_layout(IoTPlannerPolicy.for_task(kwargs), kwargs, "uniform", 16)
    assert result.means["reached_destination"] == 1.0
    assert result.means["data_fraction"] > 0.6
    assert result.means["speed_violations"] == 0.0


@pytest.mark.parametrize(("field", "value"), [("min_devices", 11), ("min_channels", 4)])
def test_a_minimum_count_above_the_slots_is_refused(field, value):
    with pytest.raises(ValueError, match=field):
        IoTCollectionEnv(num_envs=1, num_devices=10, num_channels=3, **{field: value})
