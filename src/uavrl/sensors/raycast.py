"""Batched raycast sensor against axis-aligned boxes, the ground plane and the arena bounds.

Everything is expressed in the world NED frame (x north, y east, z down; altitude = -z) and in
metres. All functions are pure, batched over environments, rays and boxes, and built from a
handful of broadcast tensor operations (no Python loops over envs, rays or boxes, no host
synchronisation), so the same code runs on CPU and GPU.

Conventions shared by :func:`raycast` and the tests' reference implementation:

* Boxes are *closed* sets ``[box_min, box_max]``. A ray whose origin lies inside or on the surface
  of an active box reads distance ``0`` and kind ``BUILDING``.
* A direction component that is zero (``+0.0``, ``-0.0``, or subnormal: below the dtype's
  smallest normal number) means the ray is parallel to that pair of slab planes: it stays inside
  the slab forever when ``box_min <= origin <= box_max`` on that axis (closed, so grazing along a
  face counts), and never enters the box otherwise.
* The ground is the plane ``z = 0``. A ray from ``origin_z < 0`` with ``d_z > 0`` hits it at
  ``t = -origin_z / d_z``. An origin at or below the ground (``origin_z >= 0``) is inside the
  ground: every ray reads ``0`` and ``GROUND``.
* The arena is the closed box ``[arena_min, arena_max]`` (its ceiling is ``arena_min[2]``, which is
  negative in NED). A ray from inside reads ``BOUNDARY`` at the distance where it exits the box;
  an origin outside the arena reads ``0`` and ``BOUNDARY``. Bounds may be ``±inf`` on any axis
  (for example an arena with a ceiling but no lateral walls).
* The nearest hit wins; exact ties resolve building, then ground, then boundary. A hit at exactly
  ``max_range`` is still a hit; beyond it the ray reads ``max_range`` and ``NONE``.
"""

from __future__ import annotations

import enum
import functools
import math
import weakref
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "HitKind",
    "RaycastResult",
    "point_box_distance",
    "ray_directions",
    "raycast",
    "raycast_hv",
]


class HitKind(enum.IntEnum):
    """What a ray hit first. Stored as ``torch.long`` codes in :class:`RaycastResult`."""

    NONE = 0
    BUILDING = 1
    GROUND = 2
    BOUNDARY = 3


@dataclass(frozen=True)
class RaycastResult:
    """Result of :func:`raycast`.

    Attributes:
        distance: ``(N, R)`` metres along each ray to the first hit, clipped to ``max_range``
            (exactly ``max_range`` where nothing is hit within range). Same dtype as the origins.
        kind: ``(N, R)`` ``torch.long`` :class:`HitKind` codes; ``HitKind.NONE`` where nothing is
            hit within range.
    """

    distance: Tensor
    kind: Tensor


def ray_directions(
    num_horizontal: int = 16,
    up: bool = True,
    down: bool = True,
    device: torch.device | str | None = None,
) -> Tensor:
    """Unit ray directions in the world NED frame.

    Args:
        num_horizontal: number of rays in the horizontal plane, evenly spaced in azimuth starting
            at north (azimuth 0) and turning clockwise seen from above (toward east). ``>= 1``.
        up: append the straight-up ray ``(0, 0, -1)``.
        down: append the straight-down ray ``(0, 0, 1)``.
        device: device of the returned tensor.

    Returns:
        ``(R, 3)`` float32 unit vectors, ``R = num_horizontal + up + down``; horizontal ray ``k``
        is ``(cos psi_k, sin psi_k, 0)`` with ``psi_k = 2 pi k / num_horizontal``. Components that
        are zero up to rounding (e.g. the north component of the east ray) are exactly ``0``.
    """
    if isinstance(num_horizontal, bool) or not isinstance(num_horizontal, int):
        raise ValueError(f"num_horizontal must be an int >= 1, got {num_horizontal!r}")
    if num_horizontal < 1:
        raise ValueError(f"num_horizontal must be >= 1, got {num_horizontal}")
    azimuth = torch.arange(num_horizontal, dtype=torch.float64) * (2.0 * math.pi / num_horizontal)
    horizontal = torch.stack(
        [torch.cos(azimuth), torch.sin(azimuth), torch.zeros_like(azimuth)], dim=-1
    )
    horizontal = torch.where(horizontal.abs() < 1e-12, torch.zeros_like(horizontal), horizontal)
    rows = [horizontal]
    if up:
        rows.append(torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64))
    if down:
        rows.append(torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))
    return torch.cat(rows, dim=0).to(device=device, dtype=torch.float32)


def _check_boxes(n: int, box_min: Tensor, box_max: Tensor, box_active: Tensor) -> None:
    if box_min.ndim != 3 or box_min.shape[0] != n or box_min.shape[2] != 3:
        raise ValueError(f"box_min must have shape (N={n}, B, 3), got {tuple(box_min.shape)}")
    if box_max.shape != box_min.shape:
        raise ValueError(
            f"box_max must have the same shape as box_min {tuple(box_min.shape)}, "
            f"got {tuple(box_max.shape)}"
        )
    if box_active.shape != box_min.shape[:2]:
        raise ValueError(
            f"box_active must have shape (N, B) = {tuple(box_min.shape[:2])}, "
            f"got {tuple(box_active.shape)}"
        )
    if box_active.dtype != torch.bool:
        raise ValueError(f"box_active must be a bool tensor, got dtype {box_active.dtype}")


def _check_inputs(
    origins: Tensor,
    directions: Tensor,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
    max_range: float,
    arena_min: Tensor | None,
    arena_max: Tensor | None,
) -> tuple[float, Tensor, bool]:
    """Validate; returns ``(max_range, directions in the origins' dtype, shared?)``."""
    max_range = float(max_range)
    if not math.isfinite(max_range) or max_range <= 0.0:
        raise ValueError(f"max_range must be finite and > 0, got {max_range}")
    if origins.ndim != 2 or origins.shape[1] != 3:
        raise ValueError(f"origins must have shape (N, 3), got {tuple(origins.shape)}")
    if not origins.is_floating_point():
        raise ValueError(f"origins must be floating point, got dtype {origins.dtype}")
    n = origins.shape[0]
    if directions.ndim == 2 and directions.shape[1] == 3:
        shared = True
    elif directions.ndim == 3 and directions.shape[0] == n and directions.shape[2] == 3:
        shared = False
    else:
        raise ValueError(
            f"directions must have shape (R, 3) or (N={n}, R, 3), got {tuple(directions.shape)}"
        )
    _check_boxes(n, box_min, box_max, box_active)
    if (arena_min is None) != (arena_max is None):
        raise ValueError("arena_min and arena_max must be given together (or both None)")
    if arena_min is not None:
        if tuple(arena_min.shape) != (3,) or tuple(arena_max.shape) != (3,):
            raise ValueError(
                f"arena_min and arena_max must have shape (3,), got {tuple(arena_min.shape)} "
                f"and {tuple(arena_max.shape)}"
            )
    return max_range, directions.to(origins.dtype), shared


def _safe_inverse(directions: Tensor) -> tuple[Tensor, Tensor]:
    """``(zero, inv)``: where a component is zero (or subnormal) and ``1 / d`` there (0 where
    zero, so always finite)."""
    zero = directions.abs() < torch.finfo(directions.dtype).tiny
    inv = 1.0 / torch.where(zero, torch.ones_like(directions), directions)
    return zero, inv.masked_fill(zero, 0.0)


def _slab_coefficients(inv: Tensor, zero: Tensor, axes: tuple[int, ...]) -> Tensor:
    """``(3k + 1, 2 k R)`` map from box features to ``[near, far] x axis x ray`` parameters.

    See :func:`_slab_hits`; ``inv``, ``zero`` are ``(R, 3)`` from :func:`_safe_inverse`.
    """
    dtype, device = inv.dtype, inv.device
    big = torch.finfo(dtype).max
    k, r = len(axes), inv.shape[0]
    idx = list(axes)
    pos = inv[:, idx].clamp_min(0.0).T  # (k, R): inv where d > 0
    neg = inv[:, idx].clamp_max(0.0).T  # inv where d < 0
    par = zero[:, idx].to(dtype).T  # 1 where parallel
    eye = torch.eye(k, dtype=dtype, device=device)[:, :, None]  # (k, k, 1)
    nothing = torch.zeros(k, k, r, dtype=dtype, device=device)
    near = torch.cat((eye * pos, eye * neg, eye * par, torch.zeros_like(par)[None]), dim=0)
    far = torch.cat((eye * neg, eye * pos, nothing, (big * par)[None]), dim=0)
    return torch.stack((near, far), dim=1).reshape(3 * k + 1, 2 * k * r)


_CHUNK_ELEMENTS = 1 << 17


def _slab_hits(
    lo: Tensor, hi: Tensor, valid: Tensor, coeff: Tensor, axes: tuple[int, ...]
) -> Tensor:
    """Nearest box entry ``(N, R)`` (``inf`` where none) for rays shared by all envs.

    Args:
        lo, hi: ``(N, B, 3)`` box corners relative to each env's origin.
        valid: ``(N, B)`` bool; a box that is not valid is never hit.
        coeff: :func:`_slab_coefficients` of the rays for ``axes``.
        axes: the slab axes to intersect; on every other axis every ray must be parallel and
            ``valid`` must already hold "the origin lies inside that slab".

    The slab method, as in :func:`raycast`, with the per-axis entry and exit parameters of all
    rays and boxes produced by one matrix product: per ray, ``t_near = lo * inv`` for
    ``d > 0`` and ``hi * inv`` for ``d < 0`` (``t_far`` the other way round) is a linear map of
    the per-box features ``(lo, hi)`` with per-ray coefficients. Every product but one is
    with an exact zero, so the result is bitwise ``lo * inv`` (or ``hi * inv``). A ray parallel
    to an axis gets ``t_near = -BIG/2`` (origin inside the slab) or ``+BIG/2`` (outside) and
    ``t_far = +BIG``, from two more features; ``BIG`` is the dtype's largest finite number, so
    that nothing in the product is infinite and no ``0 * inf`` occurs. Boxes that are not
    valid are moved to ``+BIG`` on every axis, where every ray misses them or meets them
    beyond ``BIG/2``; entries at or beyond ``BIG/2`` read as no hit (``inf``).
    """
    n, b = lo.shape[:2]
    k = len(axes)
    r = coeff.shape[1] // (2 * k)
    dtype = lo.dtype
    if b == 0 or r == 0:
        return torch.full((n, r), math.inf, dtype=dtype, device=lo.device)
    big = torch.finfo(dtype).max
    # (Masks become float arithmetic: on CPU, where/masked_fill/comparisons are many times
    # slower than min/max/sign on these sizes.)
    poison = (1.0 - valid.to(dtype)[..., None]) * big  # +BIG for boxes never to be hit
    idx = list(axes)
    lo_a = lo[..., idx] + poison  # (N, B, k); exact for valid boxes (+0)
    hi_a = hi[..., idx] + poison
    # +BIG/2 where the origin is outside the slab (lo > 0 or hi < 0), -BIG/2 inside (closed)
    outside = torch.sign(torch.relu(torch.maximum(lo_a, -hi_a)))
    c_a = (outside - 0.5) * big
    features = torch.cat((lo_a, hi_a, c_a, torch.ones_like(lo_a[..., :1])), dim=-1)
    features = features.view(n * b, 3 * k + 1)
    # Envs in chunks whose (chunk, B, 2, k, R) intermediates stay in cache (~1 MiB): the work
    # is a few passes over them, bound by memory bandwidth when they do not fit.
    chunk = max(1, _CHUNK_ELEMENTS // (b * 2 * k * r))
    out = []
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        t = torch.mm(features[start * b : stop * b], coeff).view(stop - start, b, 2, k, r)
        t_enter, t_exit = t[:, :, 0, 0], t[:, :, 1, 0]
        for a in range(1, k):
            t_enter = torch.maximum(t_enter, t[:, :, 0, a])
            t_exit = torch.minimum(t_exit, t[:, :, 1, a])
        # origin inside the box -> 0; finite, so that t_enter - t_exit is never inf - inf
        t_enter = t_enter.clamp(0.0, big)
        # miss (t_enter > t_exit) -> BIG, beyond any range; a hit keeps t_enter
        miss = torch.sub(t_enter, t_exit).relu_().sign_().mul_(big)
        out.append(torch.maximum(t_enter, miss, out=miss).amin(dim=1))  # (n, R)
    building = out[0] if len(out) == 1 else torch.cat(out)
    return building.masked_fill_(building >= 0.5 * big, math.inf)


class _RayPlan:
    """What :func:`raycast` / :func:`raycast_hv` derive from shared ``(R, 3)`` directions."""

    def __init__(self, directions: Tensor, grouped: bool) -> None:
        self.zero, self.inv = _safe_inverse(directions)
        r = directions.shape[0]
        groups: dict[tuple[int, ...], list[int]] = {}
        if grouped:
            for j, (zx, zy, zz) in enumerate(self.zero.tolist()):
                if zz and not (zx and zy):
                    axes = (0, 1)  # horizontal
                elif zx and zy and not zz:
                    axes = (2,)  # vertical
                else:
                    axes = (0, 1, 2)
                groups.setdefault(axes, []).append(j)
        else:
            groups[(0, 1, 2)] = list(range(r))
        self.groups = []  # (axes, coefficients)
        order: list[int] = []
        for axes, rows in groups.items():
            sel = rows if len(rows) < r else slice(None)
            self.groups.append((axes, _slab_coefficients(self.inv[sel], self.zero[sel], axes)))
            order += rows
        self.unpermute = None
        if order != list(range(r)):
            self.unpermute = torch.tensor(order, device=directions.device).argsort()


_GROUPED_MIN_ELEMENTS = 1 << 14
""":func:`raycast_hv` groups the rays from this many ray-box pairs (``N R B``) on."""

_PLANS: dict[tuple, tuple[weakref.ref, int, _RayPlan | _ColumnPlan]] = {}


def _cached_plan(directions: Tensor, kind: tuple, make):
    """``make()``, cached per directions tensor and ``kind`` (identity and version: an in-place
    change or a new tensor makes a new plan), so that a sensor casting the same rays every
    step pays for the per-ray setup (and, for grouped rays, a host read) once."""
    key = (id(directions), kind, directions.dtype)
    hit = _PLANS.get(key)
    if hit is not None and hit[0]() is directions and hit[1] == directions._version:
        return hit[2]
    plan = make()
    if len(_PLANS) >= 64:
        _PLANS.clear()
    _PLANS[key] = (weakref.ref(directions), directions._version, plan)
    return plan


def _ray_plan(directions: Tensor, grouped: bool) -> _RayPlan:
    """:class:`_RayPlan`, cached (see :func:`_cached_plan`)."""
    return _cached_plan(directions, ("slab", grouped), lambda: _RayPlan(directions, grouped))


def _column_plan(directions: Tensor) -> _ColumnPlan:
    """:class:`_ColumnPlan`, cached (see :func:`_cached_plan`)."""
    return _cached_plan(directions, ("column",), lambda: _ColumnPlan(directions))


def _shared_box_hits(
    origins: Tensor,
    plan: _RayPlan,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
) -> Tensor:
    """Nearest box entry ``(N, R)`` for the planned shared rays."""
    dtype = origins.dtype
    o = origins[:, None, :]
    lo, hi = box_min.to(dtype) - o, box_max.to(dtype) - o
    inside = None
    parts = []
    for axes, coeff in plan.groups:
        valid = box_active
        if len(axes) < 3:
            if inside is None:
                inside = (lo <= 0) & (hi >= 0)  # (N, B, 3): origin within each slab
            for a in range(3):
                if a not in axes:
                    valid = valid & inside[..., a]
        parts.append(_slab_hits(lo, hi, valid, coeff, axes))
    building = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
    if plan.unpermute is not None:
        building = building[:, plan.unpermute]
    return building


class _ColumnPlan:
    """What the compiled :func:`raycast_hv` derives from shared ``(R, 3)`` directions.

    The rays are grouped by the set of axes on which their direction is not zero: for the
    usual sensor (:func:`ray_directions`) ``(0, 1)`` for the oblique horizontal rays, ``(0,)``
    for north and south, ``(1,)`` for east and west, ``(2,)`` for up and down. Each group is a
    slab test on its own axes only; on every other axis its rays are parallel, which is a
    per-box condition (the origin within that slab), so no ray ever meets a zero component.
    """

    def __init__(self, directions: Tensor) -> None:
        self.zero, self.inv = _safe_inverse(directions)
        groups: dict[tuple[int, ...], list[int]] = {}
        for j, zeros in enumerate(self.zero.tolist()):  # host read, once per plan
            groups.setdefault(tuple(a for a in range(3) if not zeros[a]), []).append(j)
        self.columns = []  # (axes, (len(axes), R_g) inverse components of the group's rays)
        order: list[int] = []
        for axes, rows in groups.items():
            self.columns.append((axes, self.inv[rows][:, list(axes)].T.contiguous()))
            order += rows
        self.unpermute = None
        if order != list(range(directions.shape[0])):
            self.unpermute = torch.tensor(order, device=directions.device).argsort()


def _column_box_hits(
    origins: Tensor,
    plan: _ColumnPlan,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
) -> Tensor:
    """Nearest box entry ``(N, R)`` (``inf`` where none) for the planned shared rays, written
    for ``torch.compile``.

    The slab method of :func:`raycast` as broadcast elementwise operations over
    ``(N, R_g, B)`` per ray group (see :class:`_ColumnPlan`), ending in a min over the boxes:
    inductor fuses each group into one loop nest, vectorised over the rays, with the
    reduction inside, and nothing of size ``N R B`` is ever stored. The entry and exit
    parameters are the same products ``lo * inv`` and ``hi * inv`` as in :func:`_slab_hits`
    (there computed by a matrix product with exact zeros), and the rest is minima, maxima and
    comparisons, so :func:`raycast_hv` reads the same distances and kinds either way (a
    zero distance may differ in sign). Eager, this form is about 2x slower than
    :func:`_shared_box_hits` (every operation makes a pass over ``(N, R_g, B)`` in memory),
    so eager code does not use it.
    """
    dtype, inf = origins.dtype, math.inf
    n = origins.shape[0]
    o = origins[:, None, :]
    lo, hi = box_min.to(dtype) - o, box_max.to(dtype) - o  # (N, B, 3)
    inside = (lo <= 0) & (hi >= 0)  # (N, B, 3): origin within each slab (closed)
    parts = []
    for axes, inv in plan.columns:
        valid = box_active  # (N, B); a group's rays are parallel to its other axes
        for a in range(3):
            if a not in axes:
                valid = valid & inside[..., a]
        if not axes:  # zero directions: a hit at 0 from inside a box, else none
            hit = valid.any(dim=1, keepdim=True)
            parts.append(torch.where(hit, 0.0, inf).to(dtype).expand(n, inv.shape[1]))
            continue
        t_enter = t_exit = None
        for i, a in enumerate(axes):
            t1 = lo[:, None, :, a] * inv[i][:, None]  # (N, R_g, B)
            t2 = hi[:, None, :, a] * inv[i][:, None]
            near, far = torch.minimum(t1, t2), torch.maximum(t1, t2)
            t_enter = near if t_enter is None else torch.maximum(t_enter, near)
            t_exit = far if t_exit is None else torch.minimum(t_exit, far)
        t_enter = t_enter.clamp_min(0.0)  # origin inside the box -> 0
        hit = valid[:, None, :] & (t_enter <= t_exit)
        parts.append(torch.where(hit, t_enter, inf).amin(dim=2))  # (N, R_g)
    if not parts:
        return torch.full((n, 0), inf, dtype=dtype, device=origins.device)
    building = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
    if plan.unpermute is not None:
        building = building[:, plan.unpermute]
    return building


def _boxes_per_env_directions(
    origins: Tensor,
    directions: Tensor,
    zero: Tensor,
    inv: Tensor,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
) -> Tensor:
    """Nearest box entry ``(N, R)`` for per-env directions ``(N, R, 3)``: slabs axis by axis."""
    dtype, inf = origins.dtype, math.inf
    o = origins[:, None, :]
    lo = box_min.to(dtype) - o  # (N, B, 3)
    hi = box_max.to(dtype) - o
    # Axis-major contiguous layout so every (N, R, B) op below runs on dense memory.
    lo_t = lo.permute(2, 0, 1).unsqueeze(2).contiguous()  # (3, N, 1, B)
    hi_t = hi.permute(2, 0, 1).unsqueeze(2).contiguous()
    inv_t = inv.permute(2, 0, 1).unsqueeze(3).contiguous()  # (3, N, R, 1)
    zero_t = zero.permute(2, 0, 1).unsqueeze(3).contiguous()
    t_enter = t_exit = None
    for axis in range(3):  # three slabs; each step is batched over N x R x B
        t1 = lo_t[axis] * inv_t[axis]  # (N, R, B)
        t2 = hi_t[axis] * inv_t[axis]
        if t_enter is None:
            t_enter = torch.minimum(t1, t2)
            t_exit = torch.maximum(t1, t2, out=t1)
            # Parallel axis: t_near = 0 is harmless because t_enter is clamped at 0 anyway;
            # the far side never limits the exit. Leaving the slab is handled by `blocked`.
            t_exit.masked_fill_(zero_t[axis], inf)
        else:
            t_near = torch.minimum(t1, t2)
            t_far = torch.maximum(t1, t2, out=t1).masked_fill_(zero_t[axis], inf)
            torch.maximum(t_enter, t_near, out=t_enter)
            torch.minimum(t_exit, t_far, out=t_exit)
    # blocked (N, R, B) > 0 where a parallel axis has the origin outside the slab, or the box
    # is inactive: one small batched matmul instead of a mask per axis.
    outside = ((lo > 0) | (hi < 0)).to(dtype)  # (N, B, 3)
    inactive = (~box_active).to(dtype)[:, :, None]  # (N, B, 1)
    ray_cols = torch.cat([zero.to(dtype), torch.ones_like(directions[..., :1])], dim=-1)
    box_rows = torch.cat([outside, inactive], dim=-1).transpose(1, 2)  # (N, 4, B)
    blocked = torch.bmm(ray_cols, box_rows)  # (N, R, B)
    t_enter.clamp_min_(0.0)  # origin inside the box -> 0
    miss = (t_enter > t_exit) | (blocked > 0.5)
    return t_enter.masked_fill_(miss, inf).amin(dim=2)  # (N, R)


def _finish(
    origins: Tensor,
    directions: Tensor,
    zero: Tensor,
    inv: Tensor,
    building: Tensor,
    max_range: float,
    arena_min: Tensor | None,
    arena_max: Tensor | None,
    ground: bool,
) -> RaycastResult:
    """Ground, arena, range; ``directions``/``zero``/``inv`` are ``(R, 3)`` or ``(N, R, 3)``."""
    dtype, device = origins.dtype, origins.device
    inf = math.inf
    distance = building
    kind = torch.full(building.shape, int(HitKind.BUILDING), dtype=torch.long, device=device)

    # ---- ground plane z = 0 ------------------------------------------------------------------
    if ground:
        oz = origins[:, 2:3]  # (N, 1)
        dz = directions[..., 2]  # (N, R) or (R,)
        down = (dz > 0) & ~zero[..., 2]
        t_ground = -oz / torch.where(down, dz, torch.ones_like(dz))
        t_ground = torch.where(down, t_ground, inf)
        t_ground = torch.where(oz >= 0, 0.0, t_ground)
        closer = t_ground < distance
        distance = torch.where(closer, t_ground, distance)
        kind = kind.masked_fill(closer, int(HitKind.GROUND))

    # ---- arena bounds ------------------------------------------------------------------------
    if arena_min is not None:
        amin = arena_min.to(device=device, dtype=dtype)
        amax = arena_max.to(device=device, dtype=dtype)
        inside = ((origins >= amin) & (origins <= amax)).all(dim=-1, keepdim=True)  # (N, 1)
        # exit plane per axis: upper bound when moving +, lower bound when moving -.
        bound = torch.where(directions > 0, amax, amin)  # (R, 3) or (N, R, 3)
        t_axis = (bound - origins[:, None, :]) * inv
        t_axis = t_axis.masked_fill(zero, inf)
        t_wall = t_axis.amin(dim=-1)  # (N, R), >= 0 for origins inside
        t_wall = torch.where(inside, t_wall, 0.0)
        closer = t_wall < distance
        distance = torch.where(closer, t_wall, distance)
        kind = kind.masked_fill(closer, int(HitKind.BOUNDARY))

    out_of_range = distance > max_range
    distance = distance.clamp_max(max_range)
    kind = kind.masked_fill(out_of_range, int(HitKind.NONE))
    return RaycastResult(distance=distance, kind=kind)


def raycast(
    origins: Tensor,
    directions: Tensor,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
    max_range: float,
    arena_min: Tensor | None = None,
    arena_max: Tensor | None = None,
    ground: bool = True,
) -> RaycastResult:
    """Cast ``R`` rays from each of ``N`` origins against boxes, the ground and the arena bounds.

    Uses the slab method for the ray-box tests, with exact-zero direction components handled by
    explicit masks (no NaN, no infinities from ``1 / 0``). See the module docstring for the
    conventions on closed boxes, parallel rays, the ground and the arena. Directions shared by
    all envs (``(R, 3)``) take a faster path (one matrix product for all slab parameters, see
    :func:`raycast_hv` for rays that are all horizontal or vertical); results are the same.

    Args:
        origins: ``(N, 3)`` ray origins, metres, world NED. Floating point; the computation runs
            in this dtype (float32 in practice).
        directions: ``(R, 3)`` shared by all envs or ``(N, R, 3)`` per env; unit vectors, world NED.
            The returned distance is the ray parameter ``t``, i.e. metres for unit directions.
        box_min: ``(N, B, 3)`` finite box lower corners, metres, world NED (``B`` may be 0).
        box_max: ``(N, B, 3)`` finite box upper corners, metres, world NED (``>= box_min``).
        box_active: ``(N, B)`` bool; inactive boxes are ignored.
        max_range: sensor range in metres, finite and ``> 0``.
        arena_min: ``(3,)`` arena lower corner (NED; ``arena_min[2]`` is the ceiling, negative) or
            ``None`` for no arena bounds. Given together with ``arena_max``.
        arena_max: ``(3,)`` arena upper corner or ``None``.
        ground: whether the ground plane ``z = 0`` is hit.

    Returns:
        :class:`RaycastResult` with ``distance (N, R)`` metres clipped to ``max_range`` and
        ``kind (N, R)`` long :class:`HitKind` codes.
    """
    max_range, directions, shared = _check_inputs(
        origins, directions, box_min, box_max, box_active, max_range, arena_min, arena_max
    )
    n, r = origins.shape[0], directions.shape[-2]
    dtype = origins.dtype
    if shared:
        plan = _ray_plan(directions, grouped=False)
        zero, inv = plan.zero, plan.inv
    else:
        zero, inv = _safe_inverse(directions)
    if box_min.shape[1] == 0:
        building = torch.full((n, r), math.inf, dtype=dtype, device=origins.device)
    elif shared:
        building = _shared_box_hits(origins, plan, box_min, box_max, box_active)
    else:
        building = _boxes_per_env_directions(
            origins, directions, zero, inv, box_min, box_max, box_active
        )
    return _finish(
        origins, directions, zero, inv, building, max_range, arena_min, arena_max, ground
    )


def raycast_hv(
    origins: Tensor,
    directions: Tensor,
    box_min: Tensor,
    box_max: Tensor,
    box_active: Tensor,
    max_range: float,
    arena_min: Tensor | None = None,
    arena_max: Tensor | None = None,
    ground: bool = True,
) -> RaycastResult:
    """:func:`raycast` for shared directions, specialised for horizontal and vertical rays.

    Same arguments, conventions and results as :func:`raycast`, except that ``directions`` must
    be ``(R, 3)`` (shared by all envs). The rays are grouped on the host (this reads the
    ``(R, 3)`` directions, a device sync on GPU): horizontal rays (``d_z = 0``) are a 2-D slab
    test in x/y plus a per-box check that the origin's height is within the box; vertical rays
    (``d_x = d_y = 0``) are a point-in-rectangle check plus a 1-D slab test in z; any other ray
    takes the general 3-D test. For the usual sensor (a horizontal fan plus straight up and
    down, :func:`ray_directions`) against buildings this does about two thirds of the work of
    the general 3-D test. Nothing is assumed about the boxes. Small batches (fewer than
    ``2**14`` ray-box pairs) skip the grouping, where fewer, larger kernels are faster. The
    grouping is cached per directions tensor (see :func:`_ray_plan`), so a sensor that casts
    the same ``directions`` tensor every step reads it on the host once.
    """
    return _checked_hv(
        _hv_numeric, False, origins, directions, box_min, box_max, box_active, max_range,
        arena_min, arena_max, ground,
    )  # fmt: skip


def _checked_hv(
    numeric, column, origins, directions, box_min, box_max, box_active, max_range,
    arena_min=None, arena_max=None, ground=True,
) -> RaycastResult:  # fmt: skip
    """:func:`raycast_hv`'s checks and host-side ray plan, then ``numeric`` (the tensor work:
    :func:`_hv_numeric` with a :class:`_RayPlan`, or for ``column`` the compiled
    :func:`_column_numeric` with a :class:`_ColumnPlan`)."""
    max_range, directions, shared = _check_inputs(
        origins, directions, box_min, box_max, box_active, max_range, arena_min, arena_max
    )
    if not shared:
        raise ValueError(
            f"raycast_hv needs directions shared by all envs, shape (R, 3); got "
            f"{tuple(directions.shape)} (use raycast for per-env directions)"
        )
    n, r = origins.shape[0], directions.shape[0]
    if column:
        plan = _column_plan(directions)
        # Dense inputs: inductor picks the loop order and vectorised dimension from the
        # strides, and origins laid out (3, N) (as the compiled quadrotor step returns them)
        # made it vectorise over envs, 3.9 ms a call instead of 2.6 (4096 envs); copying
        # 4096 x 3 floats costs microseconds. It also keeps one compiled graph for any layout.
        origins, box_min, box_max = origins.contiguous(), box_min.contiguous(), box_max.contiguous()
        box_active = box_active.contiguous()
    else:
        # Small batches: launch overhead dominates and one 3-D group (fewer kernels) is faster.
        plan = _ray_plan(directions, grouped=n * box_min.shape[1] * r >= _GROUPED_MIN_ELEMENTS)
    return numeric(
        origins, plan, directions, box_min, box_max, box_active, max_range, arena_min,
        arena_max, ground,
    )  # fmt: skip


def _numeric(
    box_hits, origins, plan, directions, box_min, box_max, box_active, max_range, arena_min,
    arena_max, ground,
) -> RaycastResult:  # fmt: skip
    """The tensor work of :func:`raycast_hv` after its checks and its (host-side) plan, with
    ``box_hits(origins, plan, box_min, box_max, box_active)`` for the nearest box entries."""
    n, r = origins.shape[0], directions.shape[0]
    if box_min.shape[1] == 0:
        building = torch.full((n, r), math.inf, dtype=origins.dtype, device=origins.device)
    else:
        building = box_hits(origins, plan, box_min, box_max, box_active)
    return _finish(
        origins, directions, plan.zero, plan.inv, building, max_range, arena_min, arena_max,
        ground,
    )  # fmt: skip


def _hv_numeric(*args) -> RaycastResult:
    """:func:`_numeric` with the slab form (:func:`_shared_box_hits`, a :class:`_RayPlan`)."""
    return _numeric(_shared_box_hits, *args)


def _column_numeric(*args) -> RaycastResult:
    """:func:`_numeric` with the column form (:func:`_column_box_hits`, a
    :class:`_ColumnPlan`): the tensor work that :func:`compiled_raycast_hv` compiles."""
    return _numeric(_column_box_hits, *args)


def point_box_distance(
    points: Tensor, box_min: Tensor, box_max: Tensor, box_active: Tensor
) -> Tensor:
    """Euclidean distance from each point to each box (closed set), batched over envs.

    Args:
        points: ``(N, 3)`` metres, world NED.
        box_min: ``(N, B, 3)`` box lower corners, metres, world NED (``B`` may be 0).
        box_max: ``(N, B, 3)`` box upper corners, metres, world NED.
        box_active: ``(N, B)`` bool.

    Returns:
        ``(N, B)`` metres from the point to the nearest point of the box: ``0`` on or inside the
        box, ``+inf`` for inactive boxes.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    _check_boxes(points.shape[0], box_min, box_max, box_active)
    p = points[:, None, :]
    # per-axis gap to the box: positive outside the slab, 0 inside it
    gap = torch.clamp_min(torch.maximum(box_min - p, p - box_max), 0.0)
    dist = torch.linalg.vector_norm(gap, dim=-1)
    return dist.masked_fill(~box_active, math.inf)


def _inductor_options() -> dict:
    """Inductor settings for :func:`_column_box_hits`.

    Inductor stores a pointwise intermediate to memory once it reads more than
    ``realize_cpu_acc_reads_threshold`` (12) inputs. A ray group's ``(N, R_g, B)`` entry
    parameters read about that many (box corners and origin per axis, the inverse directions,
    the active flags), and stored, they turn the fused min over the boxes into a second pass
    over ``N R_g B`` floats in memory: measured 17.6 ms instead of 1.7 ms for the 12 oblique
    rays of the urban sensor cast alone at 4096 envs and 22 boxes (the full 18-ray sensor
    happened to stay fused: 2.7 ms either way). Whether the threshold is hit depends on the
    ray groups, so it is raised for this graph. A torch without the setting gets the
    defaults (the same results, possibly slower).
    """
    from torch._inductor import config

    if hasattr(config, "realize_cpu_acc_reads_threshold"):
        return {"realize_cpu_acc_reads_threshold": 64}
    return {}


@functools.cache
def compiled_raycast_hv():
    """:func:`raycast_hv` compiled by ``torch.compile`` (inductor), for large fixed batches.

    The same distances and kinds as :func:`raycast_hv` (``torch.equal``; tested), from a form
    written for the compiler
    (:func:`_column_box_hits`: elementwise slab tests per ray group, fused with the min over
    the boxes, instead of the matrix products of the eager form). Measured at 4096 drones x 18
    rays x 22 boxes on one CPU thread: about 2.7 ms a call, against 8.8 ms for the eager form
    compiled and 23 ms eager. Each new batch size compiles again (5-20 s; inductor needs a C++
    compiler on the CPU), so call it only with a fixed batch (every row at once), not for
    varying subsets of rows. Returned once per process (cached).
    """
    # The checks and the host-side ray plan stay eager; only the tensor work is compiled.
    numeric = torch.compile(_column_numeric, dynamic=False, options=_inductor_options())
    return functools.partial(_checked_hv, numeric, True)
