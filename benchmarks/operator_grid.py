"""Variants of the simulated operator on validation scenes (not a speed benchmark).

Scores a policy alone and with each of a grid of :class:`uavrl.eval.hitl.OperatorConfig`
variants at 60, 80 and 100 % obstacle density on validation scenes from *training* seeds
(``900500 + density``, below the evaluation range of :mod:`uavrl.core.seeding`), so the
operator can be studied without looking at the protocol's evaluation scenes. Prints one row
per variant: the success rate at each density and their mean. ``docs/viewer.md`` ("What the
simulated operator adds") reports its output for ``shipped:ddpg-sensing`` and
``shipped:ppo-sensing``; the operator's defaults were chosen from it.

Usage::

    .venv/bin/python benchmarks/operator_grid.py [--policy shipped:ddpg-sensing] [--episodes 400]
        [--only PREFIX,...]   # only the variants whose names start with one of these
"""

from __future__ import annotations

import argparse
import itertools
import sys

import torch

from uavrl.core.seeding import check_training_seed
from uavrl.eval.hitl import OperatorConfig, with_simulated_operator
from uavrl.eval.policies import resolve_policy
from uavrl.eval.urban_pursuit import run_episodes
from uavrl.tasks.urban_pursuit import UrbanPursuitEnv

VALIDATION_SEED_BASE = 900_500
DENSITIES = (60, 80, 100)
NO_HEADING = {"bearing_patience": 10**6}  # the heading rule never fires
NO_BLOCKED = {"blocked_distance": 0.0}  # nor the blocked-way rule
ESCAPE = {"collision_distance": 4.0, "time_to_contact_s": 1.0}  # the escape rule's settings
LATE_COLLISION = {"collision_distance": 2.5, "time_to_contact_s": 0.5}


def earlier(**changes) -> OperatorConfig:
    """The first default (escape rule on, no brake rule) with ``changes``."""
    return OperatorConfig(**{**ESCAPE, "brake_rule": False, **changes})


def variants() -> dict[str, OperatorConfig | None]:
    """The grid: ``None`` is the policy alone. First the brake-rule operators (the default is
    the first of them), then the 20 variants of the earlier default."""
    grid: dict[str, OperatorConfig | None] = {
        "policy alone": None,
        "default: brake + blocked way + heading": OperatorConfig(),
        "brake rule only": OperatorConfig(**NO_HEADING, **NO_BLOCKED),
        "brake + heading": OperatorConfig(**NO_BLOCKED),
        "brake + escape + blocked way + heading": OperatorConfig(**ESCAPE),
        "default, brake margin 0.4 s": OperatorConfig(brake_margin_s=0.4),
        "default, brake margin 0.7 s": OperatorConfig(brake_margin_s=0.7),
        "default, expected deceleration 5 m/s^2": OperatorConfig(brake_deceleration=5.0),
        "earlier default: escape + blocked way + heading": earlier(),
    }
    for ttc, cone, away in itertools.product((1.5, 2.0), (30.0, 45.0), (1.0, 2.0)):
        grid[f"earlier, time to contact {ttc} s, cone {cone:.0f} deg, away weight {away}"] = (
            earlier(time_to_contact_s=ttc, cone_deg=cone, away_weight=away)
        )
    grid["earlier, collision rule only"] = earlier(**NO_HEADING, **NO_BLOCKED)
    grid["earlier, collision rule only, 0.7 s"] = earlier(
        **NO_HEADING, **NO_BLOCKED, time_to_contact_s=0.7
    )
    grid["earlier, collision rule only, 2.5 m / 0.5 s"] = earlier(
        **NO_HEADING, **NO_BLOCKED, **LATE_COLLISION
    )
    grid["earlier, no heading rule"] = earlier(**NO_HEADING)
    grid["earlier, no blocked-way rule"] = earlier(**NO_BLOCKED)
    grid["earlier, heading rule only, 1.5 s patience"] = earlier(
        collision_distance=0.0, time_to_contact_s=0.0, **NO_BLOCKED, bearing_patience=45
    )
    for blocked, cone in itertools.product((8.0, 10.0, 14.0), (20.0, 45.0)):
        grid[f"earlier, blocked way from {blocked:.0f} m, cone {cone:.0f} deg, late collision"] = (
            earlier(**NO_HEADING, **LATE_COLLISION, blocked_distance=blocked, cone_deg=cone)
        )
    return grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="shipped:ddpg-sensing")
    parser.add_argument("--episodes", type=int, default=400, help="episodes per density")
    parser.add_argument(
        "--only", default="", help="comma-separated name prefixes: run only those variants"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    resolved = resolve_policy(args.policy)
    env = UrbanPursuitEnv(num_envs=args.episodes, **resolved.env_kwargs)
    print(f"| {args.policy} | " + " | ".join(f"{d} %" for d in DENSITIES) + " | mean |")
    print("|---" * (len(DENSITIES) + 2) + "|")
    for name, config in variants().items():
        if not name.startswith(tuple(args.only.split(","))):
            continue
        policy = resolved.policy
        if config is not None:
            policy = with_simulated_operator(resolved.policy, resolved.env_kwargs, config)
        rates = []
        for density in DENSITIES:
            seed = check_training_seed(VALIDATION_SEED_BASE + density)
            rates.append(float(run_episodes(policy, env, seed, density)["success"].mean()))
        cells = " | ".join(f"{r:.3f}" for r in rates)
        print(f"| {name} | {cells} | {sum(rates) / len(rates):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
