"""Seed conventions: training and evaluation never share a seed.

Training runs take seeds in ``[0, EVAL_SEED_BASE)``; evaluation protocols draw theirs from
``EVAL_SEED_BASE`` upward, so a policy is never scored on scenes it was trained on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

EVAL_SEED_BASE = 1_000_000


SEED_LIMIT = 2**32
"""Seeds are integers in ``[0, SEED_LIMIT)``: torch's CPU generator (a Mersenne Twister) keeps
only 32 bits of a seed, so a larger one would silently give the same run as a smaller one."""


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as an ``int`` in ``[0, 2**32)``, or ``ValueError`` naming ``name`` and the range
    (bools, floats, strings and out-of-range integers are refused, never wrapped)."""
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise ValueError(f"{name} must be an integer in [0, 2**32), got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(
            f"{name} must be an integer in [0, 2**32) (torch's generator keeps 32 bits of a "
            f"seed; a larger one would repeat a smaller one), got {seed!r}"
        )
    return int(seed)


def check_training_seed(seed: int) -> int:
    """Return ``seed`` or raise ``ValueError`` if it is negative or an evaluation seed."""
    if not isinstance(seed, int) or seed < 0 or seed >= EVAL_SEED_BASE:
        raise ValueError(
            f"training seed must be an integer in [0, {EVAL_SEED_BASE}) "
            f"(seeds from {EVAL_SEED_BASE} on are reserved for evaluation), got {seed!r}"
        )
    return seed


def evaluation_seed(protocol: str, index: int) -> int:
    """Fixed evaluation seed number ``index`` of a protocol (stable across versions)."""
    offsets = {"urban-pursuit": 0, "attitude": 100_000, "landing": 200_000, "iot": 300_000}
    if protocol not in offsets:
        raise ValueError(f"unknown protocol {protocol!r}; known: {sorted(offsets)}")
    return EVAL_SEED_BASE + offsets[protocol] + index
