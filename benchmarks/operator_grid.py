"""Variants of the simulated operator on validation scenes (not a speed benchmark).

Scores a policy alone and with each of a grid of :class:`uavrl.eval.hitl.OperatorConfig`
variants at 60, 80 and 100 % obstacle density on validation scenes from *training* seeds
(``900500 + density``, below the evaluation range of :mod:`uavrl.core.seeding`), so the
operator can be studied without looking at the protocol's evaluation scenes. Prints one row
per variant: the success rate at each density and their mean. ``docs/viewer.md`` ("What the
simulated operator adds") reports its output for ``shipped:ddpg-sensing``.

Usage::

    .venv/bin/python benchmarks/operator_grid.py [--policy shipped:ddpg-sensing] [--episodes 400]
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
LATE_COLLISION = {"collision_distance": 2.5, "time_to_contact_s": 0.5}


def variants() -> dict[str, OperatorConfig | None]:
    """The grid: ``None`` is the policy alone."""
    grid: dict[str, OperatorConfig | None] = {"policy alone": None, "default": OperatorConfig()}
    for ttc, cone, away in itertools.product((1.5, 2.0), (30.0, 45.0), (1.0, 2.0)):
        grid[f"time to contact {ttc} s, cone {cone:.0f} deg, away weight {away}"] = OperatorConfig(
            time_to_contact_s=ttc, cone_deg=cone, away_weight=away
        )
    grid["collision rule only"] = OperatorConfig(**NO_HEADING, **NO_BLOCKED)
    grid["collision rule only, 0.7 s"] = OperatorConfig(
        **NO_HEADING, **NO_BLOCKED, time_to_contact_s=0.7
    )
    grid["collision rule only, 2.5 m / 0.5 s"] = OperatorConfig(
        **NO_HEADING, **NO_BLOCKED, **LATE_COLLISION
    )
    grid["no heading rule"] = OperatorConfig(**NO_HEADING)
    grid["no blocked-way rule"] = OperatorConfig(**NO_BLOCKED)
    grid["heading rule only, 1.5 s patience"] = OperatorConfig(
        collision_distance=0.0, time_to_contact_s=0.0, **NO_BLOCKED, bearing_patience=45
    )
    for blocked, cone in itertools.product((8.0, 10.0, 14.0), (20.0, 45.0)):
        grid[f"blocked way from {blocked:.0f} m, cone {cone:.0f} deg, late collision"] = (
            OperatorConfig(**NO_HEADING, **LATE_COLLISION, blocked_distance=blocked, cone_deg=cone)
        )
    return grid


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="shipped:ddpg-sensing")
    parser.add_argument("--episodes", type=int, default=400, help="episodes per density")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    resolved = resolve_policy(args.policy)
    env = UrbanPursuitEnv(num_envs=args.episodes, **resolved.env_kwargs)
    print(f"| {args.policy} | " + " | ".join(f"{d} %" for d in DENSITIES) + " | mean |")
    print("|---" * (len(DENSITIES) + 2) + "|")
    for name, config in variants().items():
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
