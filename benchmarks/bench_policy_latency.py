"""Single-observation inference latency of the shipped policies: torch vs onnxruntime, 1 thread.

For each shipped policy (``--policies``, default all; the urban-pursuit actor
``ddpg-sensing`` first), one observation (batch 1; a fixed random one of the policy's input
shape) is pushed through, ``--calls`` times after ``--warmup`` untimed calls, timing each
call with ``time.perf_counter_ns``; the calls are split into ``--rounds`` rounds that
interleave the runtimes, so that a burst of load from other jobs hits each alike:

* ``torch eager (Policy.act)``: the evaluation policy's ``act(obs, state)``, as evaluation and
  the viewer call it (tensor conversion, shape check, ``no_grad``, normaliser, actor, clip);
* ``torch eager (graph)``: the export's graph module (:func:`uavrl.export.policy_graph`: the
  same computation without ``act``'s argument handling) under ``torch.inference_mode``;
* ``TorchScript``: that module traced (``torch.jit.trace``), frozen and
  ``optimize_for_inference``;
* ``onnxruntime``: the file ``uavrl export`` writes (:func:`uavrl.export.export_policy`), in an
  ``InferenceSession`` on the CPU provider with ``intra_op_num_threads=1`` (and
  ``inter_op_num_threads=1``), fed numpy arrays; ``session.run`` per call.

Everything runs with ``torch.set_num_threads(1)``. Median and p99 per call in microseconds
(wall time), over all calls and, as ``*_ran_through``, over the calls during which the thread
was not descheduled (its CPU time over the call, read with ``time.thread_time_ns`` just
outside the timed window, covers the wall time to within 20 us): on a machine shared with
other jobs the p99 over all calls is mostly the scheduler's time slice, not the policy.
Target (issue 19): onnxruntime p99 <= 100 us on one core for the urban-pursuit actor.

Run from the repository root::

    .venv/bin/python benchmarks/bench_policy_latency.py                  # ~1-2 min
    .venv/bin/python benchmarks/bench_policy_latency.py --policies ddpg-sensing --calls 20000

Prints a Markdown table (``--json``: the JSON report instead) and writes the JSON report with
the machine (CPU model, cores, load before and after) and the versions to ``--out`` (default
``benchmarks/policy_latency.json``). It does not touch RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

from _common import header_lines, load_note, log, run_info, uptime

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parent.parent
URBAN_PURSUIT_ACTOR = "ddpg-sensing"
TARGET_P99_US = 100.0
DESCHEDULED_SLACK_NS = 20_000
"""A call whose wall time exceeds the thread's CPU time over it by more than this (ns) waited
for the CPU (the CPU-time reading itself costs a few us here: a system call in this VM)."""


def stats_us(samples: list[tuple[int, bool]]) -> dict[str, float]:
    """Median, p99, min and mean of per-call wall times in microseconds, over all calls and
    (``*_ran_through``) over the calls during which the thread was not descheduled."""

    def summary(values: list[int], suffix: str) -> dict[str, float]:
        ordered = sorted(values)
        n = len(ordered)
        if not n:
            return {}

        def quantile(q: float) -> float:
            return round(ordered[min(n - 1, int(q * n))] / 1000.0, 2)

        return {
            f"median_us{suffix}": quantile(0.5),
            f"p99_us{suffix}": quantile(0.99),
            f"min_us{suffix}": round(ordered[0] / 1000.0, 2),
            f"mean_us{suffix}": round(sum(ordered) / n / 1000.0, 2),
        }

    walls = [wall for wall, _ in samples]
    through = [wall for wall, ok in samples if ok]
    return {
        **summary(walls, ""),
        **summary(through, "_ran_through"),
        "calls": len(samples),
        "descheduled_fraction": round(1.0 - len(through) / len(samples), 4),
    }


def time_calls(fn, calls: int, warmup: int) -> list[tuple[int, bool]]:
    """``(wall ns, ran through)`` per call. A call "ran through" when the thread's CPU time
    over it (read just outside the wall-clock window) covers its wall time to within
    ``DESCHEDULED_SLACK_NS``; otherwise the thread was descheduled during it (other jobs on the
    machine) and the call's wall time holds that wait."""
    for _ in range(warmup):
        fn()
    samples = []
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    for _ in range(calls):
        cpu_start = cpu()
        start = clock()
        fn()
        wall = clock() - start
        used = cpu() - cpu_start
        samples.append((wall, wall <= used + DESCHEDULED_SLACK_NS))
    return samples


def measure_policy(name: str, folder: Path, calls: int, warmup: int, rounds: int) -> dict[str, Any]:
    import torch

    from uavrl.export import export_policy, onnx_session, policy_graph, resolve_export_policy

    resolved, meta = resolve_export_policy(f"shipped:{name}")
    policy = resolved.policy
    result = export_policy(f"shipped:{name}", folder / f"{name}.onnx")
    graph = policy_graph(policy)
    inputs = graph.example_inputs(1, torch.Generator().manual_seed(0))
    obs = inputs[0]
    state = policy.initial_state(1)
    if state is not None:  # the LSTM: a mid-episode state
        state = tuple(s + 0.1 for s in state)
        inputs = (obs, state[0], state[1])
    module = graph.module

    def graph_call():
        with torch.inference_mode():
            return module(*inputs)

    calls_of: dict[str, Any] = {
        "torch eager (Policy.act)": lambda: policy.act(obs, state),
        "torch eager (graph)": graph_call,
    }
    errors: dict[str, str] = {}
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(module, inputs, check_trace=False)
            scripted = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))

        def script_call():
            with torch.inference_mode():
                return scripted(*inputs)

        calls_of["TorchScript"] = script_call
    except Exception as err:  # report, do not fail the other rows
        errors["TorchScript"] = f"{type(err).__name__}: {str(err)[:200]}"
    session = onnx_session(result.path, threads=1)
    feeds = {info.name: x.numpy() for info, x in zip(graph.inputs, inputs, strict=True)}
    run = session.run
    calls_of["onnxruntime"] = lambda: run(None, feeds)

    # interleaved rounds: a burst of load on the shared machine hits every runtime alike
    samples: dict[str, list[int]] = {key: [] for key in calls_of}
    per_round = max(1, calls // rounds)
    for r in range(rounds):
        log(f"{name}: round {r + 1}/{rounds}")
        for key, fn in calls_of.items():
            samples[key] += time_calls(fn, per_round, warmup if r == 0 else warmup // 10)
    rows: dict[str, Any] = {key: stats_us(values) for key, values in samples.items()}
    rows.update({key: {"error": text} for key, text in errors.items()})
    return {
        "policy": name,
        "algo": meta.get("algo"),
        "env_id": meta.get("env_id"),
        "kind": result.kind,
        "inputs": [i.as_dict() for i in result.inputs],
        "onnx_bytes": result.path.stat().st_size,
        "rows": rows,
    }


def table(report: dict[str, Any]) -> str:
    runtimes = ["torch eager (Policy.act)", "torch eager (graph)", "TorchScript", "onnxruntime"]
    head = "| policy | kind | " + " | ".join(f"{r} median / p99 (us)" for r in runtimes)
    head += " | onnxruntime p99, calls not descheduled (us) | calls descheduled (worst runtime) |"
    lines = [head, "|" + "---|" * (4 + len(runtimes))]
    for entry in report["policies"]:
        cells = []
        for r in runtimes:
            row = entry["rows"].get(r, {})
            if "median_us" in row:
                cells.append(f"{row['median_us']:.1f} / {row['p99_us']:.1f}")
            else:
                cells.append("n/a")
        ort = entry["rows"]["onnxruntime"]
        descheduled = max(row.get("descheduled_fraction", 0.0) for row in entry["rows"].values())
        cells.append(f"{ort.get('p99_us_ran_through', float('nan')):.1f}")
        cells.append(f"{100 * descheduled:.1f} %")
        lines.append(f"| {entry['policy']} | {entry['kind']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", default=None, help="comma-separated shipped names")
    parser.add_argument("--calls", type=int, default=5000, help="timed calls per runtime")
    parser.add_argument("--warmup", type=int, default=500, help="untimed calls first")
    parser.add_argument(
        "--rounds", type=int, default=10, help="interleaved rounds the calls are split into"
    )
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "policy_latency.json"))
    parser.add_argument("--json", action="store_true", help="print the JSON report")
    args = parser.parse_args(argv)
    if args.calls < 100:
        parser.error("--calls must be >= 100 (for a p99)")
    if not 1 <= args.rounds <= args.calls:
        parser.error("--rounds must be in [1, --calls]")

    import numpy
    import onnx
    import onnxruntime
    import torch

    from uavrl.eval.policies import shipped_names

    torch.set_num_threads(1)
    names = shipped_names()
    if args.policies:
        wanted = [n.strip() for n in args.policies.split(",") if n.strip()]
        unknown = [n for n in wanted if n not in names]
        if unknown:
            parser.error(f"unknown shipped policies {unknown}; available: {', '.join(names)}")
        names = wanted
    elif URBAN_PURSUIT_ACTOR in names:
        names = [URBAN_PURSUIT_ACTOR] + [n for n in names if n != URBAN_PURSUIT_ACTOR]

    load_before, avg_before = uptime(), os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        entries = [
            measure_policy(n, Path(tmp), args.calls, args.warmup, args.rounds) for n in names
        ]
    load_after, avg_after = uptime(), os.getloadavg()
    argv_used = [sys.argv[0], *(argv if argv is not None else sys.argv[1:])]
    report = run_info(argv_used, load_before, load_after, avg_before, avg_after)
    report["versions"] = {
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "onnx": onnx.__version__,
        "numpy": numpy.__version__,
        "python": sys.version.split()[0],
    }
    report["settings"] = {
        "batch": 1,
        "torch_threads": torch.get_num_threads(),
        "ort_intra_op_num_threads": 1,
        "calls": args.calls,
        "warmup": args.warmup,
        "rounds": args.rounds,
    }
    report["policies"] = entries
    target = next((e for e in entries if e["policy"] == URBAN_PURSUIT_ACTOR), None)
    if target is not None:
        ort = target["rows"]["onnxruntime"]
        report["target"] = {
            "policy": URBAN_PURSUIT_ACTOR,
            "onnxruntime_p99_us": ort["p99_us"],
            "onnxruntime_p99_us_ran_through": ort["p99_us_ran_through"],
            "limit_us": TARGET_P99_US,
            "met": ort["p99_us"] <= TARGET_P99_US,
            "met_ran_through": ort["p99_us_ran_through"] <= TARGET_P99_US,
        }
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    log(f"wrote {args.out}")
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print("\n".join(header_lines(report)))
    print()
    print(table(report))
    if target is not None:
        t = report["target"]
        print(
            f"\nTarget: onnxruntime p99 <= {TARGET_P99_US:.0f} us for {URBAN_PURSUIT_ACTOR}: "
            f"{t['onnxruntime_p99_us']:.1f} us over all calls ({'met' if t['met'] else 'NOT met'}"
            f"), {t['onnxruntime_p99_us_ran_through']:.1f} us over the calls not descheduled "
            f"({'met' if t['met_ran_through'] else 'NOT met'})"
        )
    for note in load_note(report, "the p99 values include waits for the CPU."):
        print(note)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
