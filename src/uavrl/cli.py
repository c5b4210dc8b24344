"""The ``uavrl`` command.

    uavrl train urban-pursuit --algo ddpg|td3|sac|ppo [--no-sensing] [--preset paper|tuned]
                              [--num-envs N] [--steps S] [--seed K] [--out DIR] [--set k=v ...]
    uavrl eval urban-pursuit --policy PATH|shipped:NAME|baseline [--densities 0,20,...]
                             [--rounds 10] [--trials 20] [--out DIR] [--json] [--hitl simulated]
    uavrl bench env --task urban-pursuit --num-envs N [--seconds 5] [--env-set K=V] [--json]
    uavrl trim --aircraft aerosonde --airspeed 25 [--json]
    uavrl play urban-pursuit --policy PATH|shipped:NAME|baseline|none [--density 80] [--port 8765]
    uavrl play attitude-tracking --policy pid|none|PATH [--change PRESET]
    uavrl play iot-collection --policy planner|shipped:NAME|PATH|none [--layout A|B|C|D|...]
    uavrl record TASK --policy ... --out FILE ; uavrl replay FILE
    uavrl score attitude --controller pid|PATH [--episodes 50] [--change PRESET] [--json]
    uavrl demo

Bad arguments print a message naming the problem and exit with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

# Before torch is imported: OpenMP threads that spin while waiting make small-tensor work
# several times slower when another process shares the cores (common on 2-core machines).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from uavrl import TASKS  # noqa: E402

ALGOS = ("ddpg", "td3", "sac", "ppo")
#: Algorithm modules the CLI can configure (urban pursuit takes ALGOS; hppo is for hybrid tasks).
ALGO_MODULES = (*ALGOS, "hppo")


class UsageError(ValueError):
    """A bad command-line value; reported with exit status 2."""


# ---------------------------------------------------------------------- helpers
def _task_id(task: str, supported: tuple[str, ...] | None = None) -> str:
    """Gymnasium id of a CLI task name; ``supported`` narrows what this command handles."""
    allowed = supported or tuple(TASKS)
    if task not in allowed:
        raise UsageError(f"unknown task {task!r} for this command; known: {', '.join(allowed)}")
    return TASKS[task]


def _parse_densities(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(float(v)) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"--densities must be comma-separated numbers, got {text!r}") from None
    if not values or any(not 0 <= v <= 100 for v in values):
        raise UsageError(f"--densities must each be in 0-100 (percent), got {text!r}")
    return values


def _algo_module(name: str):
    if name not in ALGO_MODULES:
        raise UsageError(f"unknown algorithm {name!r}; known: {', '.join(ALGOS)}")
    return importlib.import_module(f"uavrl.algos.{name}")


def _config_class(module) -> type:
    return next(
        obj
        for obj in vars(module).values()
        if dataclasses.is_dataclass(obj)
        and obj.__name__.endswith("Config")
        and obj.__module__ == module.__name__
    )


def build_algo_config(algo: str, preset: str | None, overrides: dict[str, Any]):
    """The config of ``algo`` from ``preset`` with field ``overrides`` (strings parsed)."""
    module = _algo_module(algo)
    cls = _config_class(module)
    presets = getattr(module, "PRESETS", {})
    if preset is None:
        config = presets["tuned"]() if "tuned" in presets else cls()
    elif preset in presets:
        config = presets[preset]()
    elif preset == "default" and not presets:
        config = cls()
    else:
        allowed = ", ".join(presets) or "default"
        raise UsageError(f"unknown preset {preset!r} for {algo}; known: {allowed}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    parsed = {}
    for key, raw in overrides.items():
        if key not in fields:
            raise UsageError(f"{algo} has no config field {key!r}; see --help-config")
        current = getattr(config, key)
        parsed[key] = _parse_value(key, raw, current)
    try:
        return dataclasses.replace(config, **parsed)
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def _parse_value(key: str, raw: Any, current: Any) -> Any:
    if not isinstance(raw, str):
        return raw
    try:
        if isinstance(current, bool):
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return raw.lower() in ("true", "1")
        if isinstance(current, int):
            return int(float(raw))
        if isinstance(current, float):
            return float(raw)
        if isinstance(current, tuple):
            return tuple(int(v) for v in raw.split(",") if v)
        if hasattr(type(current), "__members__"):
            return type(current)(raw)
    except ValueError:
        raise UsageError(f"bad value {raw!r} for {key} (current {current!r})") from None
    return raw


def config_help(algo: str) -> str:
    """Every config field of ``algo`` with its default and docstring."""
    from uavrl.core.config import field_docs

    module = _algo_module(algo)
    cls = _config_class(module)
    docs = field_docs(cls)
    lines = [f"{cls.__name__} fields (set with --set NAME=VALUE):"]
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else "..."
        lines.append(f"  {f.name} = {default!r}\n      {docs.get(f.name, '')}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- commands
def _env_overrides(items: list[str] | None, task: str) -> dict[str, Any]:
    """``--env-set NAME=VALUE`` -> overrides of ``task``'s config, parsed against the field's
    default."""
    from uavrl.tasks.attitude_tracking import AttitudeTrackingConfig
    from uavrl.tasks.iot_collection import IoTCollectionConfig
    from uavrl.tasks.urban_pursuit import UrbanPursuitConfig

    config = {
        "attitude-tracking": AttitudeTrackingConfig,
        "iot-collection": IoTCollectionConfig,
        "urban-pursuit": UrbanPursuitConfig,
    }[task]()
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"--env-set expects NAME=VALUE, got {item!r}")
        key, raw = (part.strip() for part in item.split("=", 1))
        if not hasattr(config, key) or key.startswith("_"):
            raise UsageError(f"{type(config).__name__} has no field {key!r}")
        out[key] = _parse_value(key, raw, getattr(config, key))
    return out


#: ``uavrl train iot-collection --algo NAME`` -> (algorithm module, preset, allocation mode).
IOT_ALGOS = {
    "lstm-hppo": ("hppo", "lstm", "agent"),
    "mlp-hppo": ("hppo", "mlp", "agent"),
    "ddpg-greedy": ("ddpg", None, "greedy"),
}


def cmd_train(args: argparse.Namespace) -> int:
    from uavrl.core.seeding import check_training_seed

    env_id = _task_id(args.task, supported=("urban-pursuit", "iot-collection"))
    iot = args.task == "iot-collection"
    if iot and args.algo not in IOT_ALGOS:
        raise UsageError(
            f"unknown algorithm {args.algo!r} for iot-collection; known: {', '.join(IOT_ALGOS)}"
        )
    if not iot and args.algo not in ALGOS:
        raise UsageError(f"unknown algorithm {args.algo!r}; known: {', '.join(ALGOS)}")
    algo = IOT_ALGOS[args.algo][0] if iot else args.algo
    if args.help_config:
        print(config_help(algo))
        return 0
    overrides: dict[str, Any] = {}
    for item in args.set or []:
        if "=" not in item:
            raise UsageError(f"--set expects NAME=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        overrides[key.strip()] = value.strip()
    if args.steps is not None:
        overrides["steps"] = args.steps
    if args.seed is not None:
        try:
            overrides["seed"] = check_training_seed(args.seed)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if args.num_envs < 1:
        raise UsageError(f"--num-envs must be >= 1, got {args.num_envs}")
    if not 0 <= args.density <= 100:
        raise UsageError(f"--density must be in 0-100 (percent), got {args.density}")
    preset = IOT_ALGOS[args.algo][1] if iot and args.preset is None else args.preset
    config = build_algo_config(algo, preset, overrides)
    if args.threads < 1:
        raise UsageError(f"--threads must be >= 1, got {args.threads}")
    import torch

    # Small networks and per-env-step updates: one thread is faster than two on 2 cores.
    torch.set_num_threads(args.threads)
    if iot:
        from uavrl.tasks.iot_collection import IoTCollectionEnv

        env_kwargs: dict[str, Any] = {
            "layout": args.layout,
            "allocation_mode": IOT_ALGOS[args.algo][2],
            "num_devices": args.num_devices,
            "num_channels": args.num_channels,
        }
        env_kwargs.update(_env_overrides(args.env_set, "iot-collection"))
        try:
            env = IoTCollectionEnv(num_envs=args.num_envs, device=args.device, **env_kwargs)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        variant = args.algo
    else:
        from uavrl.tasks.urban_pursuit import UrbanPursuitEnv

        env_kwargs = {
            "density": args.density,
            "sensing": not args.no_sensing,
            "randomize_density": args.randomize_density,
        }
        env_kwargs.update(_env_overrides(args.env_set, "urban-pursuit"))
        try:
            env = UrbanPursuitEnv(num_envs=args.num_envs, device=args.device, **env_kwargs)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        variant = "sensing" if env_kwargs["sensing"] else "linear"
    out = Path(
        args.out or f"runs/{args.task}-{args.algo}-{variant}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    out.mkdir(parents=True, exist_ok=True)
    command = "uavrl " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("uavrl") else None
    (out / "command.txt").write_text((command or "uavrl train (called from Python)") + "\n")
    module = _algo_module(algo)
    result = module.train(
        env,
        config,
        out_dir=out,
        progress=not args.no_progress,
        resume_from=args.resume,
        env_id=env_id,
        env_kwargs=env_kwargs,
    )
    print(
        f"trained {args.algo} ({variant}) for {result.env_steps} env steps in "
        f"{result.wall_time_s:.0f} s ({result.env_steps_per_s:.0f} steps/s); "
        f"checkpoint: {result.checkpoint}"
    )
    return 0


def _evaluate_specs(
    specs: list[str],
    densities: tuple[int, ...],
    rounds: int,
    trials: int,
    device: str,
    progress: bool,
    hitl: str | None = None,
):
    from uavrl.eval.policies import resolve_policy
    from uavrl.eval.urban_pursuit import PursuitEvalConfig, evaluate_density_sweep

    config = PursuitEvalConfig(densities=densities, rounds=rounds, trials=trials, device=device)
    try:
        config.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    results, sources = {}, {}
    for spec in specs:
        resolved = resolve_policy(spec, device=device)
        results[resolved.label] = evaluate_density_sweep(
            resolved.policy, resolved.env_kwargs, config, resolved.label, progress=progress
        )
        sources[resolved.label] = resolved.source
        if hitl is None:
            continue
        if resolved.env_kwargs.get("sensing") is False:
            print(f"(no HITL column for {resolved.label}: the operator watches the rays)")
            continue
        from uavrl.eval.hitl import evaluate_density_sweep_with_operator

        label = f"{resolved.label} + simulated operator"
        results[label] = evaluate_density_sweep_with_operator(
            resolved.policy, resolved.env_kwargs, config, label=label, progress=progress
        )
        sources[label] = resolved.source + " with uavrl.eval.hitl.OperatorConfig()"
    return results, sources


def _eval_iot(args: argparse.Namespace) -> int:
    from uavrl.eval import iot_collection as protocol
    from uavrl.eval.policies import resolve_policy

    layouts = tuple(v.strip() for v in args.layouts.split(",") if v.strip())
    config = protocol.IoTEvalConfig(layouts=layouts, episodes=args.episodes, device=args.device)
    try:
        config.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    results = {}
    for spec in [s for s in args.policy.split(",") if s]:
        try:
            resolved = resolve_policy(spec, task="iot-collection", device=args.device)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        results[resolved.label] = protocol.evaluate_layouts(
            resolved.policy, resolved.env_kwargs, config, resolved.label, not args.json
        )
    sweeps = None
    if args.sweeps:
        from uavrl.controllers.iot_planner import IoTPlannerPolicy, PlannerConfig
        from uavrl.tasks.iot_collection import config_from_kwargs

        def planner(kwargs):
            return IoTPlannerPolicy(PlannerConfig(config=config_from_kwargs(None, kwargs)))

        sweeps = {
            "num_channels": protocol.sweep(planner, "num_channels", (1, 2, 3, 4, 5), layouts,
                                           args.episodes, args.device),
            "num_devices": protocol.sweep(planner, "num_devices", (5, 10, 15, 20), layouts,
                                          args.episodes, args.device),
        }  # fmt: skip
    if args.out:
        protocol.write_report(results, args.out, sweeps)
    if args.json:
        payload = protocol.results_to_json(results)
        if len(results) == 1:
            payload = {**next(iter(payload["methods"].values())), **payload}
        print(json.dumps(payload))
    else:
        print(protocol.markdown_table(results))
        if args.out:
            print(f"\nreport: {Path(args.out) / 'report.md'}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from uavrl.eval.urban_pursuit import markdown_table, results_to_json, write_report

    _task_id(args.task, supported=("urban-pursuit", "iot-collection"))
    if args.task == "iot-collection":
        return _eval_iot(args)
    densities = _parse_densities(args.densities)
    if args.hitl not in (None, "simulated"):
        raise UsageError(f"unknown --hitl {args.hitl!r}; known: simulated")
    specs = [s for s in args.policy.split(",") if s]
    results, _ = _evaluate_specs(
        specs, densities, args.rounds, args.trials, args.device, not args.json, args.hitl
    )
    if args.out:
        write_report(results, args.out, args.trials)
    if args.json:
        payload = results_to_json(results)
        if len(results) == 1:
            payload = {**next(iter(payload["methods"].values())), **payload}
        print(json.dumps(payload))
    else:
        print(markdown_table(results, args.trials))
        if args.out:
            print(f"\nreport: {Path(args.out) / 'report.md'}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from uavrl.eval.throughput import measure_env_throughput

    if args.what != "env":
        raise UsageError(f"unknown benchmark {args.what!r}; known: env")
    if args.task not in TASKS:
        raise UsageError(f"unknown task {args.task!r}; known: {', '.join(TASKS)}")
    if args.num_envs < 1:
        raise UsageError(f"--num-envs must be >= 1, got {args.num_envs}")
    if args.seconds <= 0:
        raise UsageError(f"--seconds must be > 0, got {args.seconds}")
    overrides = _env_overrides(args.env_set, args.task)
    try:
        result = measure_env_throughput(
            args.task, args.num_envs, args.seconds, args.device, **overrides
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(result.as_dict()))
    else:
        print(
            f"{result.task}: {result.num_envs} envs, {result.steps_per_second:,.0f} agent "
            f"steps/s on {result.device}, peak RSS {result.peak_rss_mb:.0f} MiB"
        )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from tqdm.auto import tqdm

    from uavrl.eval.policies import shipped_names
    from uavrl.eval.urban_pursuit import DEFAULT_DENSITIES, markdown_table, write_report

    out = Path(args.out)
    train_first = os.environ.get("DEMO_TRAIN", "") not in ("", "0")
    specs = []
    curves = {}
    if train_first:
        # Both variants train at once, one core each (the update step is single-threaded).
        jobs = []
        for variant, sensing in (("ddpg-sensing", True), ("ddpg-linear", False)):
            run = out / "train" / variant
            argv = ["train", "urban-pursuit", "--algo", "ddpg", "--preset", "tuned",
                    "--steps", str(args.train_steps), "--num-envs", "16", "--seed", "1",
                    "--randomize-density", "--no-progress", "--out", str(run)]  # fmt: skip
            argv += [] if sensing else ["--no-sensing"]
            print(f"== training {variant}: uavrl {' '.join(argv)}")
            env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
            cmd = [sys.executable, "-m", "uavrl.cli", *argv]
            jobs.append((variant, subprocess.Popen(cmd, env=env)))
            specs.append(str(run / "checkpoint"))
            curves[variant] = run / "progress.csv"
        with tqdm(total=2 * args.train_steps, desc="training", unit="step") as bar:
            while any(job.poll() is None for _, job in jobs):
                time.sleep(2.0)
                done = sum(_logged_steps(curves[v]) for v, _ in jobs)
                bar.update(done - bar.n)
        failed = [v for v, job in jobs if job.returncode != 0]
        if failed:
            raise UsageError(f"training failed for {failed}; see the messages above")
    else:
        missing = {"ddpg-sensing", "ddpg-linear"} - set(shipped_names())
        if missing:
            raise UsageError(
                f"shipped policies {sorted(missing)} are missing; run DEMO_TRAIN=1 make demo"
            )
        from uavrl.eval.policies import SHIPPED_DIR

        names = ["ddpg-sensing", "ddpg-linear"]
        names += [n for n in ("sac-sensing", "ppo-sensing") if n in shipped_names()]
        specs = [f"shipped:{n}" for n in names]
        curves = {n: SHIPPED_DIR / n / "progress.csv" for n in names}
    specs.append("baseline")
    print(f"== evaluating {', '.join(specs)}: {args.rounds} rounds x 20 trials per density")
    results, sources = _evaluate_specs(
        specs, DEFAULT_DENSITIES, args.rounds, 20, args.device, progress=True
    )
    notes = "Policies: " + "; ".join(f"{k} = `{v}`" for k, v in sources.items())
    report = write_report(results, out, 20, notes=notes, learning_curves=curves)
    print()
    print(markdown_table(results, 20))
    print(f"\nreport, CSV and plots: {report.parent}/")
    _demo_iot(out / "iot", args.device)
    return 0


def _demo_iot(out: Path, device: str) -> None:
    """The IoT line's table: the planner and the shipped hybrid policies on layouts A-D."""
    from uavrl.eval import iot_collection as protocol
    from uavrl.eval.policies import resolve_policy, shipped_names

    specs = ["planner"] + [
        f"shipped:{n}" for n in ("lstm-hppo", "mlp-hppo", "ddpg-greedy") if n in shipped_names()
    ]
    config = protocol.IoTEvalConfig(device=device)
    print(f"\n== IoT data collection: {', '.join(specs)} on layouts A-D, {config.episodes} "
          "episodes each")  # fmt: skip
    results = {}
    for spec in specs:
        resolved = resolve_policy(spec, task="iot-collection", device=device)
        results[resolved.label] = protocol.evaluate_layouts(
            resolved.policy, resolved.env_kwargs, config, resolved.label
        )
    report = protocol.write_report(results, out)
    print(protocol.markdown_table(results))
    print(f"\nreport, CSV and plots: {report.parent}/")


def _logged_steps(progress_csv: Path) -> int:
    """Env steps of the last row of a run's ``progress.csv`` (0 before the first row)."""
    try:
        lines = progress_csv.read_text().strip().splitlines()
    except OSError:
        return 0
    if len(lines) < 2:
        return 0
    return int(float(lines[-1].split(",", 1)[0]))


def cmd_score(args: argparse.Namespace) -> int:
    from uavrl.eval.attitude_score import cli_score_attitude

    if args.what != "attitude":
        raise UsageError(f"unknown score {args.what!r}; known: attitude")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    out = args.out or "runs/score-attitude"
    payload = cli_score_attitude(args.controller, args.episodes, args.change, out)
    if args.json:
        print(json.dumps(payload))
        return 0
    print(
        f"attitude score of {args.controller} "
        f"({args.change or 'nominal'}, {args.episodes} episodes)"
    )
    for key, cap in (("stabilization", 30), ("control_quality", 40), ("dispersal", 30)):
        print(f"  {key:<16} {payload[key]:6.1f} / {cap}")
    print(f"  {'total':<16} {payload['total']:6.1f} / 100")
    print(f"step responses and score.json: {out}/")
    return 0


#: ``uavrl play`` / ``uavrl record``: the tasks the viewer shows and each one's default policy.
PLAY_DEFAULT_POLICY = {
    "urban-pursuit": "shipped:ddpg-sensing",
    "attitude-tracking": "pid",
    "iot-collection": "planner",
}


def _play_args(args: argparse.Namespace) -> tuple[str | None, dict[str, Any]]:
    """Policy spec and task options of ``uavrl play`` / ``uavrl record`` (validated)."""
    _task_id(args.task, supported=tuple(PLAY_DEFAULT_POLICY))
    if not 0 <= args.density <= 100:
        raise UsageError(f"--density must be in 0-100 (percent), got {args.density}")
    options: dict[str, Any] = {}
    for flag, value, task in (
        ("--change", args.change, "attitude-tracking"),
        ("--layout", args.layout, "iot-collection"),
    ):
        if value is None:
            continue
        if args.task != task:
            raise UsageError(f"{flag} is an option of {task}, not {args.task}")
        options[flag[2:]] = value
    policy = args.policy or PLAY_DEFAULT_POLICY[args.task]
    return (None if policy == "none" else policy), options


def cmd_play(args: argparse.Namespace) -> int:
    from uavrl.viewer.server import serve_play

    policy, options = _play_args(args)
    serve_play(
        policy,
        args.density,
        args.port,
        host=args.host,
        open_browser=args.open,
        seed=args.seed,
        task=args.task,
        options=options,
    )
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from uavrl.viewer.recording import record_episodes

    policy, options = _play_args(args)
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    record_episodes(
        policy, args.density, args.episodes, args.out, seed=args.seed, task=args.task,
        options=options,
    )  # fmt: skip
    print(f"recorded {args.episodes} episode(s) to {args.out}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from uavrl.viewer.recording import serve_replay

    if not Path(args.file).is_file():
        raise UsageError(f"no recording at {args.file}")
    serve_replay(args.file, port=args.port, host=args.host, open_browser=args.open)
    return 0


def cmd_trim(args: argparse.Namespace) -> int:
    from uavrl.physics.trim import trim_report

    report = trim_report(args.aircraft, args.airspeed)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{args.aircraft} trimmed straight and level at {args.airspeed:g} m/s")
    for key in ("alpha", "elevator", "aileron", "rudder"):
        print(f"  {key:<9} {report[key]: .6f} rad")
    print(f"  throttle  {report['throttle']: .6f}")
    print("  modes (eigenvalue):")
    for name, value in report["modes"].items():
        print(f"    {name:<12} {value['real']: .4f} +/- {value['imag']:.4f}j")
    return 0


# ---------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uavrl", description="Deep RL for UAV flight control.")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train an agent on a task")
    train.add_argument("task", help=f"one of: {', '.join(TASKS)}")
    train.add_argument(
        "--algo",
        required=True,
        help=f"urban-pursuit: {', '.join(ALGOS)}; iot-collection: {', '.join(IOT_ALGOS)}",
    )
    train.add_argument(
        "--preset", default=None, help="paper | tuned (DDPG); default: tuned where defined"
    )
    train.add_argument(
        "--no-sensing", action="store_true", help="linear ablation: no ray observations"
    )
    train.add_argument("--num-envs", type=int, default=32, help="sub-envs simulated at once")
    train.add_argument("--steps", type=int, default=None, help="total env steps (transitions)")
    train.add_argument("--seed", type=int, default=None, help="training seed, 0 <= seed < 1000000")
    train.add_argument("--density", type=float, default=40.0, help="obstacle density, percent")
    train.add_argument(
        "--randomize-density",
        action="store_true",
        help="draw each training episode's density from 0, 10, ..., 100 %% (ignores --density)",
    )
    train.add_argument(
        "--layout", default="mixed", help="iot-collection: A|B|C|D|random|mixed (A-D at random)"
    )
    train.add_argument("--num-devices", type=int, default=10, help="iot-collection: devices N")
    train.add_argument("--num-channels", type=int, default=3, help="iot-collection: channels K")
    train.add_argument("--out", default=None, help="run folder (default runs/<task>-<algo>-...)")
    train.add_argument("--resume", default=None, help="checkpoint directory to resume from")
    train.add_argument(
        "--set", action="append", metavar="NAME=VALUE", help="override a config field"
    )
    train.add_argument(
        "--env-set",
        action="append",
        metavar="NAME=VALUE",
        help="override a task config field (recorded with the checkpoint's env kwargs)",
    )
    train.add_argument("--help-config", action="store_true", help="list config fields and exit")
    train.add_argument("--device", default="cpu")
    train.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="run a task's evaluation protocol")
    ev.add_argument("task", help=f"one of: {', '.join(TASKS)}")
    ev.add_argument(
        "--policy",
        required=True,
        help="PATH | shipped:NAME | baseline (urban pursuit) | planner (iot-collection); "
        "comma-separated for several",
    )
    ev.add_argument("--densities", default="0,20,40,60,80,100", help="comma-separated percents")
    ev.add_argument("--layouts", default="A,B,C,D", help="iot-collection: A,B,C,D[,random]")
    ev.add_argument("--episodes", type=int, default=16, help="iot-collection: per layout")
    ev.add_argument(
        "--sweeps",
        action="store_true",
        help="iot-collection: add the planner's data vs channels and vs devices figure",
    )
    ev.add_argument("--rounds", type=int, default=10)
    ev.add_argument("--trials", type=int, default=20)
    ev.add_argument("--out", default=None, help="write report.md, CSV and PNG here")
    ev.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ev.add_argument(
        "--hitl", default=None, help="simulated: add each policy with a simulated operator"
    )
    ev.add_argument("--device", default="cpu")
    ev.set_defaults(func=cmd_eval)

    bench = sub.add_parser("bench", help="measure throughput")
    bench.add_argument("what", help="env")
    bench.add_argument("--task", default="urban-pursuit")
    bench.add_argument("--num-envs", type=int, default=4096)
    bench.add_argument("--seconds", type=float, default=5.0)
    bench.add_argument("--json", action="store_true")
    bench.add_argument("--device", default="cpu")
    bench.add_argument(
        "--env-set",
        action="append",
        metavar="NAME=VALUE",
        help="override a task config field, e.g. compile_physics=true",
    )
    bench.set_defaults(func=cmd_bench)

    score = sub.add_parser("score", help="the 100-point attitude score of a controller")
    score.add_argument("what", help="attitude")
    score.add_argument("--controller", default="pid", help="pid | checkpoint PATH")
    score.add_argument("--episodes", type=int, default=50)
    score.add_argument("--change", default=None, help="change preset (nominal, aero_error, ...)")
    score.add_argument("--out", default=None, help="folder for plots and score.json")
    score.add_argument("--json", action="store_true")
    score.set_defaults(func=cmd_score)

    play_help = (
        "urban-pursuit: PATH | shipped:NAME | baseline | none (default shipped:ddpg-sensing); "
        "attitude-tracking: pid | PATH | none (default pid); "
        "iot-collection: planner | PATH | shipped:NAME | none (default planner)"
    )
    play = sub.add_parser("play", help="fly a policy in the browser viewer; take over with keys")
    play.add_argument("task", help="urban-pursuit | attitude-tracking | iot-collection")
    play.add_argument("--policy", default=None, help=play_help)
    play.add_argument(
        "--density", type=float, default=80.0, help="urban-pursuit: obstacle density, percent"
    )
    play.add_argument("--change", default=None, help="attitude-tracking: change preset")
    play.add_argument("--layout", default=None, help="iot-collection: A|B|C|D|random|mixed")
    play.add_argument("--seed", type=int, default=None, help="seed of the first episode")
    play.add_argument("--port", type=int, default=8765)
    play.add_argument("--host", default="127.0.0.1")
    play.add_argument("--open", action="store_true", help="open the page in a browser")
    play.set_defaults(func=cmd_play)

    record = sub.add_parser("record", help="record episodes of a policy to a replay file")
    record.add_argument("task", help="urban-pursuit | attitude-tracking | iot-collection")
    record.add_argument("--policy", default=None, help=play_help)
    record.add_argument("--density", type=float, default=80.0)
    record.add_argument("--change", default=None, help="attitude-tracking: change preset")
    record.add_argument("--layout", default=None, help="iot-collection: A|B|C|D|random|mixed")
    record.add_argument("--episodes", type=int, default=3)
    record.add_argument("--seed", type=int, default=0)
    record.add_argument("--out", required=True, help="recording file to write")
    record.set_defaults(func=cmd_record)

    replay = sub.add_parser("replay", help="replay a recording in the browser viewer")
    replay.add_argument("file")
    replay.add_argument("--port", type=int, default=8765)
    replay.add_argument("--host", default="127.0.0.1")
    replay.add_argument("--open", action="store_true")
    replay.set_defaults(func=cmd_replay)

    trim = sub.add_parser("trim", help="trim an aircraft and name its modes")
    trim.add_argument("--aircraft", default="aerosonde", help="aerosonde | uav30 | a YAML path")
    trim.add_argument("--airspeed", type=float, default=25.0, help="m/s")
    trim.add_argument("--json", action="store_true")
    trim.set_defaults(func=cmd_trim)

    demo = sub.add_parser(
        "demo", help="evaluate the shipped policies and the baseline (DEMO_TRAIN=1 trains first)"
    )
    demo.add_argument("--out", default="runs/demo")
    demo.add_argument("--rounds", type=int, default=10)
    demo.add_argument(
        "--train-steps", type=int, default=400_000, help="DEMO_TRAIN=1: env steps per variant"
    )
    demo.add_argument("--device", default="cpu")
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        parser.exit(2, f"uavrl: error: {exc}\n")
    except ValueError as exc:
        # Invalid values caught at a boundary deeper down (configs, files, options).
        parser.exit(2, f"uavrl: error: {exc}\n")
    except KeyboardInterrupt:
        print("\ninterrupted; the last checkpoint (if any) is intact", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
