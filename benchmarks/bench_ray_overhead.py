"""Ray's overhead: 4 equal trials through ``--backend ray`` against the same 4 through the
local process pool (``uavrl.scale``), side by side on this machine.

Each trial is one seed of ``uavrl reproduce iot-collection`` (the LSTM hybrid PPO recipe)
at a reduced budget (``--budget-steps``, default 1024 env steps on 8 sub-envs, 16-step
rollouts), evaluated on layout A (``--episodes``, default 2). Both backends get ``--cpus``
CPUs (default 2) and 1 CPU per trial, so two trials run at once. A backend's wall time is
that of the whole ``reproduce`` call: starting the pool or the Ray runtime, importing uavrl
in the workers, the 4 trials and the report (what a user waits for). The runs alternate
local, ray, local, ray, ... (``--repeats``) and the medians are compared.
Target (issue 15): Ray at most 10 % more wall time than local. The trials' numbers must be
identical under both backends (the same seeds give the same numbers).

    .venv/bin/python benchmarks/bench_ray_overhead.py            # ~4 min on 2 cores
    .venv/bin/python benchmarks/bench_ray_overhead.py --json     # one JSON object

Prints Markdown (or JSON); it does not write ``RESULTS.md`` (``--out FILE`` writes the JSON).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_info  # noqa: E402


def one_run(backend: str, args: argparse.Namespace) -> tuple[float, dict[int, float]]:
    from uavrl.scale.reproduce import ReproduceOptions, reproduce

    with tempfile.TemporaryDirectory(prefix=f"bench-ray-{backend}-") as out:
        options = ReproduceOptions(
            line="iot-collection",
            seeds=args.trials,
            budget_steps=args.budget_steps,
            num_envs=args.num_envs,
            sets=("rollout_steps=16",),
            eval_args=f"--layouts A --episodes {args.episodes}",
            out=out,
            backend=backend,
            cpus=args.cpus,
            progress=False,
        )
        start = time.perf_counter()
        outcome = reproduce(options)
        wall = time.perf_counter() - start
        if outcome["failed"]:
            raise SystemExit(f"{backend}: trials failed: {outcome['failed']}")
        line = outcome["summary"]["iot-collection"]
        head = next(h for h in line["headline"] if h["key"] == "layouts/A/data_fraction")
        return wall, dict(zip(line["seeds"], head["values"], strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--budget-steps", type=int, default=1024)
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args()

    walls: dict[str, list[float]] = {"local": [], "ray": []}
    numbers: dict[str, dict[int, float]] = {}
    for _ in range(args.repeats):
        for backend in ("local", "ray"):
            wall, values = one_run(backend, args)
            walls[backend].append(wall)
            if numbers.setdefault(backend, values) != values:
                raise SystemExit(f"{backend}: numbers changed between repeats")
            print(f"{backend}: {wall:.1f} s", file=sys.stderr, flush=True)
    local = statistics.median(walls["local"])
    ray = statistics.median(walls["ray"])
    result = {
        "trials": args.trials,
        "budget_steps": args.budget_steps,
        "num_envs": args.num_envs,
        "cpus": args.cpus,
        "repeats": args.repeats,
        "wall_s": walls,
        "median_local_s": local,
        "median_ray_s": ray,
        "ray_overhead": ray / local - 1.0,
        "target_met": ray <= 1.10 * local,
        "same_numbers": numbers["local"] == numbers["ray"],
        "machine": machine_info(),
    }
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(result))
        return
    print(f"## Ray overhead ({args.trials} equal trials, {args.cpus} CPUs, 1 CPU per trial)\n")
    print("| backend | wall s (each run) | median s |")
    print("|---|---|---|")
    for name in ("local", "ray"):
        runs = ", ".join(f"{w:.1f}" for w in walls[name])
        print(f"| {name} | {runs} | {statistics.median(walls[name]):.1f} |")
    verdict = "met" if result["target_met"] else "NOT met"
    print(
        f"\nRay / local - 1 = {100 * result['ray_overhead']:+.1f} % (target <= +10 %: {verdict}); "
        f"same numbers under both: {result['same_numbers']}."
    )


if __name__ == "__main__":
    main()
