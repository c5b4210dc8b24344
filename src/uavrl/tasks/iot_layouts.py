"""Procedural device-layout families of ``uavrl/IoTCollection-v0``, beyond the line's A-D.

A user's devices are never laid out like the line's four fixed cases, so a policy that is
meant for real deployments must be trained and judged on families of layouts whose shape,
extent, position and orientation change from episode to episode. Each family below draws, for
``m`` episodes at once, ``D`` device positions ``(m, D, 2)`` m (north, east) in the task's
square region ``[0, L]^2``, from the env's own torch generator (so a seed gives the same
layouts on every run). Every layout is finally fitted into ``[0.05 L, 0.95 L]^2`` (the band the
line's layouts and ``random`` use) keeping its shape (:func:`fit_in_region`: shifted, and
shrunk only if it is wider than the band), and the env then adds its per-device
``layout_jitter``.

=============  =============================================================================
family         how it is drawn (``U(a, b)``: uniform; lengths in units of L)
=============  =============================================================================
``uniform``    uniform in a square of side ``U(0.5, 0.9)``, its centre uniform where the
               square fits in ``[0.05, 0.95]^2``
``clustered``  ``k ~ U{1..4}`` clusters, centres uniform in ``[0.15, 0.85]^2``; every device
               joins a cluster (the first ``k`` devices one each, the rest uniformly) and sits
               at its centre plus a Gaussian offset of standard deviation ``U(0.03, 0.08)``
               (one spread per episode)
``line``       evenly along a straight segment (with the device order shuffled) of length
               ``U(0.5, 1.0)``, at a uniform angle, through a centre uniform in
               ``[0.3, 0.7]^2``
``s-curve``    the ``line`` segment bent by a sine across it: amplitude ``U(0.1, 0.25)``,
               ``U(1, 2)`` periods over the segment, a random phase
``arc``        evenly along a circular arc: radius ``U(0.25, 0.45)``, span ``U(90, 270)`` deg,
               a uniform start angle, centre uniform in ``[0.35, 0.65]^2``
``ring``       evenly around a full circle of radius ``U(0.2, 0.35)`` with a random phase,
               centre uniform in ``[0.4, 0.6]^2``
=============  =============================================================================

Data volumes are drawn by the env (``data_volume_min`` to ``data_volume_max`` per device). The
device count is the task's ``num_devices``.

Seen and held-out: :data:`TRAINING_FAMILIES` (uniform, clustered, line, s-curve) are what the
``families`` layout mixes for training; :data:`HELDOUT_FAMILIES` (arc, ring) are never drawn in
training, only evaluated, so that a report can tell memorising shapes from generalising. The
held-out shapes are not far from the training ones by design (an arc is a bent line, a ring is
a closed arc): what they test is a policy's handling of geometry it has not seen, not a new
physics.
"""

from __future__ import annotations

import enum
import math

import torch

EDGE = 0.05
"""Devices are clipped to ``[EDGE L, (1 - EDGE) L]`` in both axes."""


class Family(enum.StrEnum):
    """A procedural layout family (see the module docstring)."""

    UNIFORM = "uniform"
    CLUSTERED = "clustered"
    LINE = "line"
    S_CURVE = "s-curve"
    ARC = "arc"
    RING = "ring"


TRAINING_FAMILIES = (Family.UNIFORM, Family.CLUSTERED, Family.LINE, Family.S_CURVE)
"""The families a ``families`` layout mixes (drawn in training)."""
HELDOUT_FAMILIES = (Family.ARC, Family.RING)
"""Families kept for evaluation only."""
FAMILIES = (*TRAINING_FAMILIES, *HELDOUT_FAMILIES)


def _uniform(shape, low: float, high: float, gen: torch.Generator, device) -> torch.Tensor:
    return low + (high - low) * torch.rand(shape, generator=gen, device=device)


def _along_line(m: int, d: int, gen: torch.Generator, device) -> tuple[torch.Tensor, ...]:
    """A random segment per episode: (centre (m, 2), unit direction (m, 2), length (m,)), and
    every device's evenly spaced parameter along it in [-0.5, 0.5], shuffled per episode."""
    centre = _uniform((m, 2), 0.3, 0.7, gen, device)
    angle = _uniform((m,), 0.0, math.pi, gen, device)
    direction = torch.stack([torch.cos(angle), torch.sin(angle)], dim=-1)
    length = _uniform((m,), 0.5, 1.0, gen, device)
    even = (torch.arange(d, device=device) + 0.5) / d - 0.5
    # the device index says nothing about the position along the path
    order = torch.rand(m, d, generator=gen, device=device).argsort(dim=1)
    return centre, direction, length, even[order]


def sample_family(
    family: Family,
    num_episodes: int,
    num_devices: int,
    region_size: float,
    generator: torch.Generator,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Device positions of ``num_episodes`` layouts of ``family``: ``(m, D, 2)`` m (north,
    east), clipped to ``[0.05 L, 0.95 L]^2``; the parameters of each layout are drawn per
    episode from the ranges in the module docstring."""
    m, d, gen = num_episodes, num_devices, generator
    if family is Family.UNIFORM:
        side = _uniform((m, 1, 1), 0.5, 0.9, gen, device)
        free = 1.0 - 2.0 * EDGE - side  # where the square's low corner may go
        corner = EDGE + free * torch.rand(m, 1, 2, generator=gen, device=device)
        unit = corner + side * torch.rand(m, d, 2, generator=gen, device=device)
    elif family is Family.CLUSTERED:
        k = torch.randint(1, 5, (m, 1), generator=gen, device=device)
        centres = _uniform((m, 4, 2), 0.15, 0.85, gen, device)
        spread = _uniform((m, 1, 1), 0.03, 0.08, gen, device)
        # the first k devices seed the k clusters; the others join one uniformly
        joined = (torch.rand(m, d, generator=gen, device=device) * k).floor().long()
        seeded = torch.arange(d, device=device)[None, :] < k
        cluster = torch.where(seeded, torch.arange(d, device=device)[None, :], joined)
        centre = centres.gather(1, cluster[..., None].expand(m, d, 2))
        unit = centre + spread * torch.randn(m, d, 2, generator=gen, device=device)
    elif family in (Family.LINE, Family.S_CURVE):
        centre, direction, length, t = _along_line(m, d, gen, device)
        across = torch.stack([-direction[:, 1], direction[:, 0]], dim=-1)
        unit = centre[:, None] + (length[:, None] * t)[..., None] * direction[:, None]
        if family is Family.S_CURVE:
            amplitude = _uniform((m, 1), 0.1, 0.25, gen, device)
            periods = _uniform((m, 1), 1.0, 2.0, gen, device)
            phase = _uniform((m, 1), 0.0, 2.0 * math.pi, gen, device)
            offset = amplitude * torch.sin(2.0 * math.pi * periods * t + phase)
            unit = unit + offset[..., None] * across[:, None]
    elif family in (Family.ARC, Family.RING):
        if family is Family.ARC:
            radius = _uniform((m, 1), 0.25, 0.45, gen, device)
            span = torch.deg2rad(_uniform((m, 1), 90.0, 270.0, gen, device))
            centre = _uniform((m, 2), 0.35, 0.65, gen, device)
            fraction = (torch.arange(d, device=device) + 0.5) / d
        else:
            radius = _uniform((m, 1), 0.2, 0.35, gen, device)
            span = torch.full((m, 1), 2.0 * math.pi, device=device)
            centre = _uniform((m, 2), 0.4, 0.6, gen, device)
            fraction = torch.arange(d, device=device) / d
        start = _uniform((m, 1), 0.0, 2.0 * math.pi, gen, device)
        order = torch.rand(m, d, generator=gen, device=device).argsort(dim=1)
        angle = start + span * fraction[order]
        unit = centre[:, None] + radius[..., None] * torch.stack(
            [torch.cos(angle), torch.sin(angle)], dim=-1
        )
    else:
        raise ValueError(f"family must be one of {[f.value for f in Family]}, got {family!r}")
    return fit_in_region(unit) * region_size


def fit_in_region(unit: torch.Tensor) -> torch.Tensor:
    """Layouts ``(m, D, 2)`` in units of L moved, and shrunk only where they do not fit, into
    ``[EDGE, 1 - EDGE]^2``, keeping their shape: a layout whose bounding box is wider than the
    band is scaled about the box's centre (the same factor on both axes), then the box is
    shifted the least distance that puts it inside."""
    low, high = unit.amin(dim=1, keepdim=True), unit.amax(dim=1, keepdim=True)
    centre, extent = 0.5 * (low + high), high - low
    band = 1.0 - 2.0 * EDGE
    scale = (band / extent.amax(dim=-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
    half = 0.5 * extent * scale
    placed = torch.maximum(torch.minimum(centre, 1.0 - EDGE - half), EDGE + half)
    # the clamp only absorbs float rounding at the band's edges
    return (placed + (unit - centre) * scale).clamp(EDGE, 1.0 - EDGE)
