"""Tests for uavrl.sensors.raycast against hand-computed values and a scalar reference."""

from __future__ import annotations

import itertools
import math
import shutil

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import uavrl.sensors.raycast as raycast_module
from uavrl.sensors.raycast import (
    HitKind,
    RaycastResult,
    compiled_raycast_hv,
    point_box_distance,
    ray_directions,
    raycast,
    raycast_hv,
)

TINY32 = float(torch.finfo(torch.float32).tiny)
KIND_ORDER = {HitKind.BUILDING: 0, HitKind.GROUND: 1, HitKind.BOUNDARY: 2}


# --------------------------------------------------------------------------------------------
# Independent scalar reference: one ray at a time, plain Python floats (float64 arithmetic on
# the float32 inputs).
# --------------------------------------------------------------------------------------------


def reference_ray(o, d, boxes, max_range, arena, ground):
    """Return (distance, kind, compare_kind, ambiguous) for one ray.

    boxes: list of (mn, mx, active); arena: None or (amin, amax).
    ``ambiguous`` flags grazing hits, where float32 rounding may flip hit/miss.
    ``compare_kind`` is False where two candidates (or a candidate and max_range) are closer
    than 1e-5, so the kind is not well defined at float32 precision.
    """
    hits = []  # (t, kind)
    ambiguous = False
    for mn, mx, active in boxes:
        if not active:
            continue
        t_enter, t_exit, blocked = -math.inf, math.inf, False
        for a in range(3):
            lo, hi = mn[a] - o[a], mx[a] - o[a]
            if abs(d[a]) < TINY32:
                if not (lo <= 0.0 <= hi):
                    blocked = True
                continue
            t1, t2 = lo / d[a], hi / d[a]
            t_enter = max(t_enter, min(t1, t2))
            t_exit = min(t_exit, max(t1, t2))
        if blocked:
            continue
        t_enter = max(t_enter, 0.0)
        if abs(t_enter - t_exit) < 1e-4:
            ambiguous = True
        if t_enter <= t_exit:
            hits.append((t_enter, HitKind.BUILDING))
    if ground:
        if o[2] >= 0.0:
            hits.append((0.0, HitKind.GROUND))
        elif d[2] >= TINY32:
            hits.append((-o[2] / d[2], HitKind.GROUND))
    if arena is not None:
        amin, amax = arena
        if all(amin[a] <= o[a] <= amax[a] for a in range(3)):
            t_wall = math.inf
            for a in range(3):
                if abs(d[a]) < TINY32:
                    continue
                bound = amax[a] if d[a] > 0 else amin[a]
                t_wall = min(t_wall, (bound - o[a]) / d[a])
            hits.append((t_wall, HitKind.BOUNDARY))
        else:
            hits.append((0.0, HitKind.BOUNDARY))
    if not hits:
        return max_range, HitKind.NONE, True, ambiguous
    t, kind = min(hits, key=lambda h: (h[0], KIND_ORDER[h[1]]))
    close = [h for h in hits if abs(h[0] - t) < 1e-5]
    compare_kind = len({h[1] for h in close}) == 1 and abs(t - max_range) >= 1e-5
    if t > max_range:
        return max_range, HitKind.NONE, compare_kind, ambiguous
    return t, kind, compare_kind, ambiguous


def reference_raycast(origins, directions, box_min, box_max, box_active, max_range, arena, ground):
    n, r = origins.shape[0], directions.shape[1]
    dist = [[0.0] * r for _ in range(n)]
    kind = [[0] * r for _ in range(n)]
    cmp_kind = [[True] * r for _ in range(n)]
    ambiguous = [[False] * r for _ in range(n)]
    o_l, d_l = origins.tolist(), directions.tolist()
    bmin_l, bmax_l, act_l = box_min.tolist(), box_max.tolist(), box_active.tolist()
    arena_l = None if arena is None else (arena[0].tolist(), arena[1].tolist())
    for i in range(n):
        boxes = list(zip(bmin_l[i], bmax_l[i], act_l[i], strict=True))
        for j in range(r):
            dist[i][j], kind[i][j], cmp_kind[i][j], ambiguous[i][j] = reference_ray(
                o_l[i], d_l[i][j], boxes, max_range, arena_l, ground
            )
    return dist, kind, cmp_kind, ambiguous


# --------------------------------------------------------------------------------------------
# Random scenes
# --------------------------------------------------------------------------------------------

coord = st.floats(-30.0, 30.0, width=32)
AXIS_DIRS = [
    (1.0, 0.0, 0.0),
    (-1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, -1.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.0, 0.0, -1.0),
    (-0.0, 1.0, -0.0),
]


@st.composite
def direction(draw):
    if draw(st.booleans()):
        return draw(st.sampled_from(AXIS_DIRS))
    v = [draw(st.floats(-1.0, 1.0)) for _ in range(3)]
    keep = [draw(st.booleans()) or draw(st.booleans()) for _ in range(3)]  # zero some axes
    v = [x if k else 0.0 for x, k in zip(v, keep, strict=True)]
    norm = math.sqrt(sum(x * x for x in v))
    if norm < 0.1:
        return (1.0, 0.0, 0.0)
    return tuple(x / norm for x in v)


@st.composite
def scene(draw):
    n = draw(st.integers(1, 3))
    r = draw(st.integers(1, 5))
    b = draw(st.integers(0, 5))
    box_min = [[[draw(coord) for _ in range(3)] for _ in range(b)] for _ in range(n)]
    size = st.floats(0.0, 15.0, width=32)
    box_max = [[[c + draw(size) for c in bx] for bx in env] for env in box_min]
    active = [[draw(st.floats(0, 1)) < 0.8 for _ in range(b)] for _ in range(n)]
    origins = []
    for i in range(n):
        if b > 0 and draw(st.booleans()):  # origin inside (or on) a box
            k = draw(st.integers(0, b - 1))
            w = draw(st.sampled_from([0.0, 0.5, 1.0]))
            corners = zip(box_min[i][k], box_max[i][k], strict=True)
            origins.append([lo + w * (hi - lo) for lo, hi in corners])
        else:
            origins.append(
                [draw(coord), draw(coord), draw(st.floats(-30.0, 5.0, width=32))]  # some below 0
            )
    if draw(st.booleans()):
        dirs = torch.tensor([draw(direction()) for _ in range(r)], dtype=torch.float32)
    else:
        dirs = torch.tensor(
            [[draw(direction()) for _ in range(r)] for _ in range(n)], dtype=torch.float32
        )
    arena = None
    if draw(st.booleans()):
        lat = st.sampled_from([math.inf]) if draw(st.booleans()) else st.floats(10.0, 40.0)
        amin = [-draw(lat), -draw(lat), draw(st.floats(-40.0, -5.0))]
        amax = [draw(lat), draw(lat), draw(st.floats(-5.0, 10.0))]
        arena = (torch.tensor(amin, dtype=torch.float32), torch.tensor(amax, dtype=torch.float32))
    return dict(
        origins=torch.tensor(origins, dtype=torch.float32).reshape(n, 3),
        directions=dirs,
        box_min=torch.tensor(box_min, dtype=torch.float32).reshape(n, b, 3),
        box_max=torch.tensor(box_max, dtype=torch.float32).reshape(n, b, 3),
        box_active=torch.tensor(active, dtype=torch.bool).reshape(n, b),
        max_range=draw(st.floats(1.0, 60.0)),
        arena=arena,
        ground=draw(st.booleans()),
    )


@settings(max_examples=200, deadline=None)
@given(scene())
def test_raycast_matches_scalar_reference(sc):
    arena = sc["arena"]
    res = raycast(
        sc["origins"],
        sc["directions"],
        sc["box_min"],
        sc["box_max"],
        sc["box_active"],
        sc["max_range"],
        None if arena is None else arena[0],
        None if arena is None else arena[1],
        ground=sc["ground"],
    )
    n = sc["origins"].shape[0]
    dirs = sc["directions"]
    if dirs.ndim == 2:
        dirs = dirs.expand(n, -1, -1)
    dist, kind, cmp_kind, ambiguous = reference_raycast(
        sc["origins"],
        dirs,
        sc["box_min"],
        sc["box_max"],
        sc["box_active"],
        sc["max_range"],
        arena,
        sc["ground"],
    )
    assert res.distance.shape == res.kind.shape == dirs.shape[:2]
    assert res.distance.dtype == torch.float32
    assert torch.isfinite(res.distance).all()
    got_d, got_k = res.distance.tolist(), res.kind.tolist()
    for i, j in itertools.product(range(n), range(dirs.shape[1])):
        if ambiguous[i][j]:
            continue
        assert got_d[i][j] == pytest.approx(dist[i][j], abs=1e-5), (i, j)
        if cmp_kind[i][j]:
            assert got_k[i][j] == kind[i][j], (i, j)


def test_reference_ambiguity_is_rare_on_random_scenes():
    """The grazing-ray skip in the property test must not hide a real share of the rays."""
    g = torch.Generator().manual_seed(1)
    n, b = 64, 8
    origins = torch.rand(n, 3, generator=g) * 60 - 30
    box_min = torch.rand(n, b, 3, generator=g) * 60 - 30
    box_max = box_min + torch.rand(n, b, 3, generator=g) * 15
    active = torch.rand(n, b, generator=g) < 0.8
    dirs = ray_directions(16)
    res = raycast(origins, dirs, box_min, box_max, active, 40.0)
    dist, kind, cmp_kind, ambiguous = reference_raycast(
        origins, dirs.expand(n, -1, -1), box_min, box_max, active, 40.0, None, True
    )
    flat_amb = [a for row in ambiguous for a in row]
    assert sum(flat_amb) / len(flat_amb) < 0.01
    assert torch.allclose(res.distance, torch.tensor(dist), atol=1e-5, rtol=0)
    ok = torch.tensor(cmp_kind)
    assert torch.equal(res.kind[ok], torch.tensor(kind)[ok])
    # the scenes exercise every outcome
    assert {int(HitKind.NONE), int(HitKind.BUILDING), int(HitKind.GROUND)} <= set(
        res.kind.flatten().tolist()
    )


# --------------------------------------------------------------------------------------------
# Hand-computed cases
# --------------------------------------------------------------------------------------------

NORTH = [1.0, 0.0, 0.0]
EAST = [0.0, 1.0, 0.0]
UP = [0.0, 0.0, -1.0]
DOWN = [0.0, 0.0, 1.0]


def one(origin, dirs, boxes=(), active=None, max_range=100.0, arena=None, ground=True):
    o = torch.tensor([origin], dtype=torch.float32)
    d = torch.tensor(dirs, dtype=torch.float32)
    bmin = torch.tensor([[bx[0] for bx in boxes]], dtype=torch.float32).reshape(1, len(boxes), 3)
    bmax = torch.tensor([[bx[1] for bx in boxes]], dtype=torch.float32).reshape(1, len(boxes), 3)
    act = torch.ones(1, len(boxes), dtype=torch.bool) if active is None else torch.tensor([active])
    amin = amax = None
    if arena is not None:
        amin, amax = (torch.tensor(v, dtype=torch.float32) for v in arena)
    res = raycast(o, d, bmin, bmax, act, max_range, amin, amax, ground=ground)
    return res.distance[0].tolist(), res.kind[0].tolist()


BOX_5_7 = ([5.0, -1.0, -20.0], [7.0, 1.0, 0.0])


def test_north_ray_hits_box_face():
    dist, kind = one([0.0, 0.0, -10.0], [NORTH], [BOX_5_7])
    assert dist == [pytest.approx(5.0)] and kind == [HitKind.BUILDING]


def test_down_ray_hits_ground_at_altitude():
    dist, kind = one([3.0, 0.0, -10.0], [DOWN, NORTH], [BOX_5_7], max_range=50.0)
    assert dist == [pytest.approx(10.0), pytest.approx(2.0)]
    assert kind == [HitKind.GROUND, HitKind.BUILDING]


def test_up_ray_hits_ceiling_and_walls_are_boundary():
    arena = ([-20.0, -30.0, -50.0], [20.0, 30.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [UP, NORTH, EAST], arena=arena)
    assert dist == [pytest.approx(40.0), pytest.approx(20.0), pytest.approx(30.0)]
    assert kind == [HitKind.BOUNDARY] * 3


def test_ceiling_only_arena_with_infinite_walls():
    arena = ([-math.inf, -math.inf, -50.0], [math.inf, math.inf, 0.0])
    s = 1 / math.sqrt(2)
    dist, kind = one([0.0, 0.0, -10.0], [UP, NORTH, [s, 0.0, -s]], arena=arena, max_range=100.0)
    assert dist == [pytest.approx(40.0), pytest.approx(100.0), pytest.approx(40 * math.sqrt(2))]
    assert kind == [HitKind.BOUNDARY, HitKind.NONE, HitKind.BOUNDARY]


def test_nothing_in_range_reads_max_range_and_none():
    dist, kind = one([0.0, 0.0, -10.0], [NORTH, UP, DOWN], [BOX_5_7], max_range=3.0)
    assert dist == [3.0, 3.0, 3.0] and kind == [HitKind.NONE] * 3
    dist, kind = one([0.0, 0.0, -10.0], [DOWN], max_range=10.0)  # exactly at range: a hit
    assert dist == [10.0] and kind == [HitKind.GROUND]


def test_origin_inside_box_reads_zero_building():
    dist, kind = one([6.0, 0.0, -10.0], [NORTH, UP, DOWN, EAST], [BOX_5_7])
    assert dist == [0.0] * 4 and kind == [HitKind.BUILDING] * 4
    dist, kind = one([5.0, 0.0, -10.0], [[-1.0, 0.0, 0.0]], [BOX_5_7])  # on the face
    assert dist == [0.0] and kind == [HitKind.BUILDING]


def test_inactive_and_behind_boxes_are_ignored():
    behind = ([-7.0, -1.0, -20.0], [-5.0, 1.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [NORTH], [BOX_5_7, behind], active=[False, True])
    assert dist == [100.0] and kind == [HitKind.NONE]


def test_nearest_box_wins():
    near = ([2.0, -1.0, -20.0], [3.0, 1.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [NORTH], [BOX_5_7, near])
    assert dist == [pytest.approx(2.0)] and kind == [HitKind.BUILDING]


def test_parallel_ray_grazing_face_is_a_hit_and_outside_slab_a_miss():
    # ray north along the box's east face y = 1, and one just outside it
    dist, kind = one([0.0, 1.0, -10.0], [NORTH], [BOX_5_7])
    assert dist == [pytest.approx(5.0)] and kind == [HitKind.BUILDING]
    dist, kind = one([0.0, 1.001, -10.0], [NORTH], [BOX_5_7], ground=False)
    assert dist == [100.0] and kind == [HitKind.NONE]


def test_ties_resolve_building_ground_boundary():
    # box top at z = 0 coincides with the ground: building wins
    flat = ([-5.0, -5.0, 0.0], [5.0, 5.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [DOWN], [flat])
    assert dist == [10.0] and kind == [HitKind.BUILDING]
    # ground and arena floor at z = 0: ground wins
    arena = ([-20.0, -20.0, -50.0], [20.0, 20.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [DOWN], arena=arena)
    assert dist == [10.0] and kind == [HitKind.GROUND]
    # box face on the arena wall: building wins
    wall = ([20.0, -1.0, -20.0], [22.0, 1.0, 0.0])
    dist, kind = one([0.0, 0.0, -10.0], [NORTH], [wall], arena=arena)
    assert dist == [20.0] and kind == [HitKind.BUILDING]


def test_origin_below_ground_or_outside_arena_reads_zero():
    dist, kind = one([0.0, 0.0, 1.0], [UP, NORTH])
    assert dist == [0.0, 0.0] and kind == [HitKind.GROUND] * 2
    arena = ([-20.0, -20.0, -50.0], [20.0, 20.0, 0.0])
    dist, kind = one([30.0, 0.0, -10.0], [UP, NORTH], arena=arena)
    assert dist == [0.0, 0.0] and kind == [HitKind.BOUNDARY] * 2


def test_no_ground_no_boxes_no_arena():
    dist, kind = one([0.0, 0.0, -10.0], [DOWN], ground=False, max_range=7.5)
    assert dist == [7.5] and kind == [HitKind.NONE]


def test_batched_shapes_zero_boxes_and_per_env_directions_agree():
    n = 5
    g = torch.Generator().manual_seed(0)
    origins = torch.rand(n, 3, generator=g) * 20 - torch.tensor([10.0, 10.0, 20.0])
    dirs = ray_directions(8)
    empty = torch.zeros(n, 0, 3)
    res = raycast(origins, dirs, empty, empty, torch.zeros(n, 0, dtype=torch.bool), 30.0)
    assert isinstance(res, RaycastResult)
    assert res.distance.shape == (n, 10) and res.kind.shape == (n, 10)
    assert res.kind.dtype == torch.long
    res2 = raycast(
        origins,
        dirs.expand(n, -1, -1).clone(),
        empty,
        empty,
        torch.zeros(n, 0, dtype=torch.bool),
        30.0,
    )
    assert torch.equal(res.distance, res2.distance) and torch.equal(res.kind, res2.kind)
    expected_down = torch.clamp(-origins[:, 2], max=30.0)
    assert torch.allclose(res.distance[:, -1], expected_down)


def test_invalid_inputs_are_rejected():
    o = torch.zeros(2, 3)
    d = ray_directions(4)
    bmin = bmax = torch.zeros(2, 1, 3)
    act = torch.ones(2, 1, dtype=torch.bool)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_range"):
            raycast(o, d, bmin, bmax, act, bad)
    with pytest.raises(ValueError, match="origins"):
        raycast(torch.zeros(2, 2), d, bmin, bmax, act, 1.0)
    with pytest.raises(ValueError, match="directions"):
        raycast(o, torch.zeros(3, 3, 3), bmin, bmax, act, 1.0)
    with pytest.raises(ValueError, match="box_max"):
        raycast(o, d, bmin, torch.zeros(2, 2, 3), act, 1.0)
    with pytest.raises(ValueError, match="box_active"):
        raycast(o, d, bmin, bmax, torch.ones(2, 1), 1.0)
    with pytest.raises(ValueError, match="arena"):
        raycast(o, d, bmin, bmax, act, 1.0, arena_min=torch.zeros(3))
    with pytest.raises(ValueError, match="points"):
        point_box_distance(torch.zeros(2), bmin, bmax, act)


# --------------------------------------------------------------------------------------------
# point_box_distance
# --------------------------------------------------------------------------------------------


def test_point_box_distance_hand_values():
    pts = torch.tensor([[10.0, 0.5, 0.5], [2.0, 2.0, 2.0], [0.5, 0.5, 0.5], [0.5, -3.0, 5.0]])
    unit = torch.tensor([[[0.0, 0.0, 0.0]]]).expand(4, 2, 3)
    bmax = unit + 1.0
    act = torch.tensor([[True, False]] * 4)
    out = point_box_distance(pts, unit, bmax, act)
    assert out.shape == (4, 2)
    assert out[:, 0].tolist() == pytest.approx([9.0, math.sqrt(3.0), 0.0, 5.0])
    assert torch.isinf(out[:, 1]).all()
    empty = torch.zeros(4, 0, 3)
    assert point_box_distance(pts, empty, empty, torch.zeros(4, 0, dtype=torch.bool)).shape == (
        4,
        0,
    )


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-20.0, 20.0, width=32), min_size=3, max_size=3),
    st.lists(st.floats(-10.0, 10.0, width=32), min_size=3, max_size=3),
    st.lists(st.floats(0.0, 8.0, width=32), min_size=3, max_size=3),
)
def test_point_box_distance_matches_brute_force_surface_sampling(p, mn, size):
    """Brute force: minimum distance over a dense grid of points filling the box."""
    # millimetre grid: keeps squared gaps far from float32 underflow
    p, mn, size = ([round(x, 3) for x in v] for v in (p, mn, size))
    pt, mnt = torch.tensor([p]), torch.tensor([[mn]])
    mxt = mnt + torch.tensor([[size]])
    got = point_box_distance(pt, mnt, mxt, torch.ones(1, 1, dtype=torch.bool)).item()
    p, mn, mx = pt[0].tolist(), mnt[0, 0].tolist(), mxt[0, 0].tolist()
    k = 24
    axes = [[lo + (hi - lo) * i / k for i in range(k + 1)] for lo, hi in zip(mn, mx, strict=True)]
    brute = min(math.dist(p, q) for q in itertools.product(*axes))
    spacing = max(size) / k
    # the grid contains points of the box, so brute >= true distance; the nearest box point is
    # within half a grid cell diagonal of some grid point.
    assert got <= brute + 1e-5
    assert got >= brute - spacing * math.sqrt(3) / 2 - 1e-5
    inside = all(lo <= x <= hi for x, lo, hi in zip(p, mn, mx, strict=True))
    assert (got == 0.0) == inside


# --------------------------------------------------------------------------------------------
# ray_directions
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 16])
def test_ray_directions_unit_and_evenly_spaced(n):
    d = ray_directions(n)
    assert d.shape == (n + 2, 3) and d.dtype == torch.float32
    assert torch.allclose(d.norm(dim=-1), torch.ones(n + 2), atol=1e-6)
    h = d[:n].double()
    assert torch.equal(h[:, 2], torch.zeros(n, dtype=torch.float64))
    assert h[0].tolist() == [1.0, 0.0, 0.0]  # north first
    az = torch.atan2(h[:, 1], h[:, 0]) % (2 * math.pi)
    expected = torch.arange(n, dtype=torch.float64) * 2 * math.pi / n
    assert torch.allclose(az, expected, atol=1e-6)  # clockwise from north toward east
    assert d[n].tolist() == UP and d[n + 1].tolist() == DOWN


def test_ray_directions_options_and_exact_axes():
    d = ray_directions(4, up=False, down=False)
    assert d.tolist() == [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    assert ray_directions(3, up=True, down=False)[-1].tolist() == UP
    assert ray_directions(3, up=False, down=True).shape == (4, 3)
    for bad in (0, -2, 2.5, True):
        with pytest.raises(ValueError, match="num_horizontal"):
            ray_directions(bad)


def test_no_nan_for_subnormal_components_origins_on_faces_and_infinite_walls():
    sub = 1e-40  # subnormal in float32: treated as parallel
    dirs = torch.tensor([[1.0, sub, 0.0], [-0.0, 1.0, -0.0], [0.0, 0.0, 1.0], [sub, sub, -1.0]])
    origins = torch.tensor([[5.0, 1.0, -20.0], [7.0, -1.0, 0.0], [6.0, 0.0, -10.0]])
    bmin = torch.tensor([[BOX_5_7[0]]] * 3)
    bmax = torch.tensor([[BOX_5_7[1]]] * 3)
    act = torch.ones(3, 1, dtype=torch.bool)
    amin = torch.tensor([-math.inf, -math.inf, -30.0])
    amax = torch.tensor([math.inf, math.inf, 0.0])
    res = raycast(origins, dirs, bmin, bmax, act, 50.0, amin, amax)
    assert torch.isfinite(res.distance).all()
    assert torch.equal(res.distance[2], torch.zeros(4))  # inside the box
    assert res.kind[0].tolist() == [HitKind.BUILDING] * 4  # on the box surface


# --------------------------------------------------------------------------------------------
# Fast paths for shared directions: raycast (one-matmul slab test) and raycast_hv (horizontal
# and vertical rays grouped), against the per-env-directions path (axis-by-axis slabs) and the
# scalar reference.
# --------------------------------------------------------------------------------------------


def _shared_scene_args(sc):
    arena = sc["arena"]
    return (
        sc["origins"],
        sc["box_min"],
        sc["box_max"],
        sc["box_active"],
        sc["max_range"],
        None if arena is None else arena[0],
        None if arena is None else arena[1],
    )


def _column_eager(*args):
    """:func:`raycast_hv` through the form :func:`compiled_raycast_hv` compiles, not compiled."""
    return raycast_module._checked_hv(raycast_module._column_numeric, True, *args)


@settings(max_examples=300, deadline=None)
@given(scene(), st.lists(direction(), min_size=1, max_size=6))
@pytest.mark.slow
def test_shared_direction_paths_equal_per_env_path_and_reference(sc, dirs):
    o, bmin, bmax, act, max_range, amin, amax = _shared_scene_args(sc)
    n = o.shape[0]
    d = torch.tensor(dirs, dtype=torch.float32)
    ground = sc["ground"]
    per_env = raycast(o, d.expand(n, -1, -1), bmin, bmax, act, max_range, amin, amax, ground)
    hv = raycast_hv(o, d, bmin, bmax, act, max_range, amin, amax, ground)
    column = _column_eager(o, d, bmin, bmax, act, max_range, amin, amax, ground)
    # the compiler's form, run eagerly: the same products, so the same bits
    assert torch.equal(column.distance, hv.distance) and torch.equal(column.kind, hv.kind)
    for fn, grouped_from in ((raycast, None), (raycast_hv, 0), (raycast_hv, 1 << 30)):
        before = raycast_module._GROUPED_MIN_ELEMENTS
        if grouped_from is not None:  # raycast_hv with and without grouping the rays
            raycast_module._GROUPED_MIN_ELEMENTS = grouped_from
        try:
            res = fn(o, d, bmin, bmax, act, max_range, amin, amax, ground)
        finally:
            raycast_module._GROUPED_MIN_ELEMENTS = before
        assert res.distance.shape == res.kind.shape == (n, len(dirs))
        assert torch.isfinite(res.distance).all()
        torch.testing.assert_close(res.distance, per_env.distance, atol=1e-5, rtol=0)
        assert torch.equal(res.kind, per_env.kind), (fn.__name__, grouped_from)
    dist, kind, cmp_kind, ambiguous = reference_raycast(
        o, d.expand(n, -1, -1), bmin, bmax, act, max_range, sc["arena"], ground
    )
    res = raycast_hv(o, d, bmin, bmax, act, max_range, amin, amax, ground)  # compared above
    got_d, got_k = res.distance.tolist(), res.kind.tolist()
    for i, j in itertools.product(range(n), range(len(dirs))):
        if ambiguous[i][j]:
            continue
        assert got_d[i][j] == pytest.approx(dist[i][j], abs=1e-5), (i, j)
        if cmp_kind[i][j]:
            assert got_k[i][j] == kind[i][j], (i, j)


def test_raycast_hv_city_scene_equals_general_path():
    """Buildings standing on the ground, the task's sensor (16 horizontal rays + up + down)."""
    g = torch.Generator().manual_seed(3)
    n, b = 256, 22
    center = torch.rand(n, b, 2, generator=g) * 80 - 40
    half = torch.rand(n, b, 2, generator=g) * 6 + 1
    height = torch.rand(n, b, 1, generator=g) * 25 + 5
    box_min = torch.cat([center - half, -height], dim=-1)
    box_max = torch.cat([center + half, torch.zeros(n, b, 1)], dim=-1)
    active = torch.rand(n, b, generator=g) < 0.8
    heights = -torch.rand(n, 1, generator=g) * 35
    origins = torch.cat([torch.rand(n, 2, generator=g) * 80 - 40, heights], -1)
    origins[:8] = box_min[:8, 0] + 0.5 * (box_max[:8, 0] - box_min[:8, 0])  # inside a box
    origins[8:16, :2] = box_min[8:16, 1, :2]  # on a building's corner edge
    dirs = ray_directions(16)
    amin, amax = torch.tensor([-50.0, -50.0, -40.0]), torch.tensor([50.0, 50.0, 0.0])
    args = (box_min, box_max, active, 30.0, amin, amax)
    ref = raycast(origins, dirs.expand(n, -1, -1), *args)
    for fn in (raycast, raycast_hv):
        res = fn(origins, dirs, *args)
        torch.testing.assert_close(res.distance, ref.distance, atol=1e-5, rtol=0)
        assert torch.equal(res.kind, ref.kind)
    kinds = set(ref.kind.flatten().tolist())
    assert {int(HitKind.BUILDING), int(HitKind.GROUND), int(HitKind.NONE)} <= kinds
    assert float(ref.distance[:8].min()) == 0.0  # origins inside boxes read 0


def test_raycast_hv_keeps_ray_order_and_rejects_per_env_directions():
    # mixed groups out of order: general, vertical, horizontal, vertical
    dirs = torch.tensor([[0.6, 0.0, 0.8], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    o = torch.tensor([[0.0, 0.0, -10.0]])
    bmin = torch.tensor([[[5.0, -1.0, -20.0]]])
    bmax = torch.tensor([[[6.0, 1.0, 0.0]]])
    act = torch.ones(1, 1, dtype=torch.bool)
    before = raycast_module._GROUPED_MIN_ELEMENTS
    raycast_module._GROUPED_MIN_ELEMENTS = 0  # group even this one-env batch
    try:
        res = raycast_hv(o, dirs, bmin, bmax, act, 100.0)
        again = raycast_hv(o, dirs, bmin, bmax, act, 100.0)  # cached plan
    finally:
        raycast_module._GROUPED_MIN_ELEMENTS = before
    assert torch.equal(res.distance, again.distance)
    ref = raycast(o, dirs[None], bmin, bmax, act, 100.0)
    torch.testing.assert_close(res.distance, ref.distance)
    assert torch.equal(res.kind, ref.kind)
    assert res.kind[0].tolist() == [HitKind.BUILDING, HitKind.GROUND, HitKind.BUILDING, 0]
    with pytest.raises(ValueError, match="shared"):
        raycast_hv(o, dirs[None], bmin, bmax, act, 100.0)
    # an in-place change of the directions is seen (the cached plan is per tensor version)
    dirs[2] = torch.tensor([-1.0, 0.0, 0.0])
    assert raycast_hv(o, dirs, bmin, bmax, act, 100.0).kind[0, 2] == HitKind.NONE


# --------------------------------------------------------------------------------------------
# The column form of compiled_raycast_hv (elementwise slab tests per ray group, fused with the
# min over the boxes) against the slab form (raycast_hv, eager) and the scalar reference.
# --------------------------------------------------------------------------------------------

EDGE_DIRECTIONS = torch.cat(
    [
        ray_directions(16)[:9],  # north (x only), oblique, east (y only), ..., south
        torch.tensor(
            [
                [0.0, 0.0, 0.0],  # zero direction: a hit at 0 from inside a box, else none
                [0.6, 0.0, 0.8],  # general rays, x-z and 3-D
                [0.48, 0.6, -0.64],
                [1.0, 1e-40, 0.0],  # subnormal y: parallel to y, like north
                [-0.0, 1.0, -0.0],  # signed zeros
            ]
        ),
        ray_directions(16)[9:],  # the rest of the fan, then up and down
    ]
)


def _edge_scene():
    """48 envs x 8 buildings on the ground (NED metres), with rows placed on the edge cases:
    origins inside a box, on a face, on a vertical edge (grazing), along a face (a ray parallel
    to it), in front of an inactive box, above every roof (nothing in range), on the ground, on
    a roof and outside the arena."""
    g = torch.Generator().manual_seed(5)
    n, b = 48, 8
    center = torch.rand(n, b, 2, generator=g) * 60 - 30
    half = torch.rand(n, b, 2, generator=g) * 5 + 1
    height = torch.rand(n, b, 1, generator=g) * 20 + 5
    box_min = torch.cat([center - half, -height], dim=-1)
    box_max = torch.cat([center + half, torch.zeros(n, b, 1)], dim=-1)
    active = torch.rand(n, b, generator=g) < 0.8
    active[:, :3] = True
    origins = torch.cat(
        [torch.rand(n, 2, generator=g) * 60 - 30, -torch.rand(n, 1, generator=g) * 30], -1
    )
    mid = 0.5 * (box_min + box_max)
    origins[0:4] = mid[0:4, 0]  # inside box 0
    origins[4:6] = mid[4:6, 1]
    origins[4:6, 0] = box_min[4:6, 1, 0]  # on box 1's south face
    origins[6:8] = mid[6:8, 1]
    origins[6:8, :2] = box_min[6:8, 1, :2]  # on box 1's south-west vertical edge
    for rows in (slice(8, 10), slice(10, 12)):  # along box 2's east face, 5 m south of it
        origins[rows] = mid[rows, 2]
        origins[rows, 0] = box_min[rows, 2, 0] - 5.0
        origins[rows, 1] = box_max[rows, 2, 1]
    active[10:12, 2] = False  # ... and there the box is inactive
    origins[12:14, 2] = -40.0  # above every roof: the fan sees nothing within range
    origins[14:16, 2] = 0.0  # on the ground
    origins[16:18, 0] = 500.0  # outside the arena
    origins[18:20] = mid[18:20, 0]
    origins[18:20, 2] = box_min[18:20, 0, 2]  # on box 0's roof
    arena = (torch.tensor([-60.0, -60.0, -45.0]), torch.tensor([60.0, 60.0, 0.0]))
    return origins, box_min, box_max, active, arena


def _assert_matches_reference(res, origins, dirs, box_min, box_max, active, max_range, arena):
    """Within float32 rounding of the scalar reference (which divides in float64), skipping
    grazing rays where rounding may flip hit and miss. Tolerance: t = (corner - origin) *
    (1 / d) rounds |corner - origin| < 128 m to half an ulp (3.8e-6 m), scaled by |1 / d| <=
    2.7 for these rays (1e-5 m), and then two products with relative error 6e-8 each at t <= 40
    m (5e-6 m): 1.5e-5 m, so 2e-5."""
    n = origins.shape[0]
    dist, kind, cmp_kind, ambiguous = reference_raycast(
        origins, dirs.expand(n, -1, -1), box_min, box_max, active, max_range, arena, True
    )
    got_d, got_k = res.distance.tolist(), res.kind.tolist()
    checked = 0
    for i, j in itertools.product(range(n), range(dirs.shape[0])):
        if ambiguous[i][j]:
            continue
        checked += 1
        assert got_d[i][j] == pytest.approx(dist[i][j], abs=2e-5), (i, j)
        if cmp_kind[i][j]:
            assert got_k[i][j] == kind[i][j], (i, j)
    assert checked > 0.9 * n * dirs.shape[0]


def _check_edge_cases(res):
    """What the edge rows of :func:`_edge_scene` must read with :data:`EDGE_DIRECTIONS` and
    a 30 m range (hand-checkable)."""
    d, k = res.distance, res.kind
    zero_dir = 9  # index of the zero direction in EDGE_DIRECTIONS
    building, ground, boundary = int(HitKind.BUILDING), int(HitKind.GROUND), int(HitKind.BOUNDARY)
    assert torch.equal(d[0:4], torch.zeros(4, d.shape[1]))  # inside a box
    assert (k[0:4] == building).all()
    assert (d[4:8] == 0).all() and (k[4:8] == building).all()  # on a face or an edge (closed)
    assert d[8:10, 0].tolist() == [5.0, 5.0] and (k[8:10, 0] == building).all()  # along a face
    assert (d[10:12, 0] > 5.0).all()  # the same with the box inactive
    assert (k[12:14, :zero_dir] == int(HitKind.NONE)).all()  # nothing within range
    assert (d[12:14, :zero_dir] == 30.0).all()
    assert (d[14:16] == 0).all() and (k[14:16] == ground).all()
    assert (d[16:18] == 0).all() and (k[16:18] == boundary).all()
    assert (d[18:20] == 0).all() and (k[18:20] == building).all()  # on a roof
    # the zero direction sees a box only from inside it (or from the ground, or outside)
    origins, box_min, box_max, active, _ = _edge_scene()
    inside = (point_box_distance(origins, box_min, box_max, active) == 0).any(dim=-1)
    assert inside[:4].all() and (inside[20:] == (k[20:, zero_dir] == building)).all()
    assert (k[20:, zero_dir][~inside[20:]] == int(HitKind.NONE)).all()


def test_column_form_equals_slab_form_on_edge_cases():
    origins, box_min, box_max, active, arena = _edge_scene()
    args = (origins, EDGE_DIRECTIONS, box_min, box_max, active, 30.0, *arena)
    slab = raycast_hv(*args)
    column = _column_eager(*args)
    assert torch.equal(column.distance, slab.distance) and torch.equal(column.kind, slab.kind)
    _check_edge_cases(column)
    _assert_matches_reference(
        column, origins, EDGE_DIRECTIONS, box_min, box_max, active, 30.0, arena
    )
    # no boxes: ground and arena only
    none = _column_eager(origins, EDGE_DIRECTIONS, box_min[:, :0], box_max[:, :0],
                         active[:, :0], 30.0, *arena)  # fmt: skip
    ref = raycast_hv(origins, EDGE_DIRECTIONS, box_min[:, :0], box_max[:, :0],
                     active[:, :0], 30.0, *arena)  # fmt: skip
    assert torch.equal(none.distance, ref.distance) and torch.equal(none.kind, ref.kind)


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
def test_compiled_raycast_hv_equals_eager_bit_for_bit():
    """The compiled column form against eager raycast_hv (the slab form), exactly: both take
    the same products and minima, and inductor contracts no multiply-add here. One compile
    (a few seconds with a warm inductor cache)."""
    origins, box_min, box_max, active, arena = _edge_scene()
    args = (origins, EDGE_DIRECTIONS, box_min, box_max, active, 30.0, *arena)
    compiled = compiled_raycast_hv()(*args)
    eager = raycast_hv(*args)
    assert torch.equal(compiled.distance, eager.distance)
    assert torch.equal(compiled.kind, eager.kind)
    _check_edge_cases(compiled)
    # a second scene of the same shapes: no recompile needed, still exact
    g = torch.Generator().manual_seed(6)
    moved = origins + torch.randn(origins.shape, generator=g)
    moved[:, 2] = moved[:, 2].clamp_max(-0.5)
    flip = torch.rand(active.shape, generator=g) < 0.3
    args = (moved, EDGE_DIRECTIONS, box_min, box_max, active ^ flip, 30.0, *arena)
    compiled, eager = compiled_raycast_hv()(*args), raycast_hv(*args)
    assert torch.equal(compiled.distance, eager.distance)
    assert torch.equal(compiled.kind, eager.kind)
    _assert_matches_reference(
        compiled, moved, EDGE_DIRECTIONS, box_min, box_max, active ^ flip, 30.0, arena
    )
