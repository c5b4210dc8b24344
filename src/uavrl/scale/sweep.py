"""``uavrl sweep TASK --algo A --space FILE.yaml``: a hyperparameter search on Ray Tune.

Each Tune trial runs the existing trainer (``uavrl train TASK --algo A`` with the sampled
config fields) as a function trainable, in ``--reports`` chunks: after each chunk the trial
reports ``--metric`` (a column of ``progress.csv``, last logged value; default
``episode_return``) to Tune with the run's checkpoint, and the next chunk resumes from that
checkpoint (the trainer's own resume), so ASHA (``--asha``) can stop poor trials early and an
interrupted sweep (``--resume``, :meth:`ray.tune.Tuner.restore`) continues each trial from its
last reported checkpoint.

The search space is a YAML mapping from config fields of the algorithm to one of::

    lr: {grid: [0.0001, 0.0003, 0.001]}      # every value (Tune grid search)
    hidden: {choice: [64, 128]}              # one at random per sample
    ent_coef: {loguniform: [0.0001, 0.01]}   # float fields
    gamma: {uniform: [0.95, 0.995]}          # float fields
    rollout_steps: {randint: [16, 64]}       # int fields, both ends included

A key ``env.NAME`` searches field ``NAME`` of the task's config instead (an env kwarg, as
``--env-set NAME=VALUE`` sets it)::

    env.energy_penalty: {grid: [0.1, 0.5, 1.0]}

Every value is checked against the field's type (``2.7`` is not an int; a string is parsed as
``--set`` would parse it) and the config's own validation (the task's, for ``env.`` keys),
before Ray starts. ``--samples N`` draws N samples of the random entries (each with the whole
grid). The best trial's fields are written as a ready ``--set``/``--env-set`` line
(``OUT/best.txt``) and as JSON (``OUT/best.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import shutil
from pathlib import Path
from typing import Any

from uavrl.scale.backends import INSTALL_RAY, Resources, check_address, import_ray

KINDS = ("grid", "choice", "uniform", "loguniform", "randint")
ENV_PREFIX = "env."
"""Search-space keys with this prefix name a field of the task's config (an env kwarg)."""


def _as_text(value: Any) -> str:
    """A YAML value as the ``--set`` text of it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ",".join(_as_text(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _check_value(config: Any, key: str, value: Any, where: str) -> Any:
    """``value`` as a value of field ``key`` of ``config`` (parsed like ``--set``), accepted
    by the config's validation; ``ValueError`` naming ``where`` otherwise."""
    from uavrl.core.config import parse_field_value

    try:
        parsed = parse_field_value(type(config), key, _as_text(value))
        dataclasses.replace(config, **{key: parsed})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return parsed


def _check_env_value(task: Any, env_kwargs: dict[str, Any], key: str, value: Any, where: str):
    """``value`` as a value of field ``key`` of the task's config (parsed like ``--env-set``),
    accepted by the task's config with ``env_kwargs``; ``ValueError`` naming ``where``."""
    from uavrl.core.config import parse_field_value

    try:
        parsed = parse_field_value(type(task.default_config()), key, _as_text(value))
        task.parse_config({**env_kwargs, key: parsed})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return parsed


def load_space(
    path: str | Path,
    config: Any,
    task: Any = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, tuple[str, list[Any]]]:
    """``{key: (kind, values)}`` of the search space file, checked against ``config`` (the
    algorithm's) and, for ``env.NAME`` keys, against ``task``'s config made with
    ``env_kwargs``."""
    import yaml

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"--space {str(path)!r}: no such file")
    try:
        raw = yaml.safe_load(file.read_text("utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"--space {str(path)!r} is not valid YAML: {exc}") from None
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"--space {str(path)!r} must map config fields to {{kind: values}}")
    fields = {f.name: f for f in dataclasses.fields(config)}
    env_kwargs = dict(env_kwargs or {})
    task_config = None if task is None else task.parse_config(env_kwargs)
    space = {}
    for key, entry in raw.items():
        where = f"--space {file.name}: {key}"
        key = str(key)
        is_env = key.startswith(ENV_PREFIX)
        name = key[len(ENV_PREFIX) :] if is_env else key
        if is_env:
            if task_config is None:
                raise ValueError(f"{where}: env. keys need the task")
            env_fields = [f.name for f in dataclasses.fields(task_config)
                          if not f.name.startswith("_")]  # fmt: skip
            if name not in env_fields:
                raise ValueError(
                    f"{where}: {type(task_config).__name__} has no field {name!r}; known: "
                    f"{', '.join(sorted(env_fields))}"
                )
        elif key not in fields:
            known = ", ".join(sorted(fields))
            raise ValueError(
                f"{where}: {type(config).__name__} has no field {key!r}; known: {known} "
                f"(a task config field is written {ENV_PREFIX}NAME)"
            )
        if not isinstance(entry, dict) or len(entry) != 1:
            raise ValueError(f"{where}: give one of {', '.join(KINDS)} with its values")
        ((kind, values),) = entry.items()
        if kind not in KINDS:
            raise ValueError(f"{where}: unknown kind {kind!r}; known: {', '.join(KINDS)}")
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}: {kind} needs a non-empty list of values")
        if is_env:
            parsed = [_check_env_value(task, env_kwargs, name, v, where) for v in values]
        else:
            parsed = [_check_value(config, key, v, where) for v in values]
        if kind in ("uniform", "loguniform", "randint"):
            default = getattr(task_config if is_env else config, name)
            wanted = int if kind == "randint" else float
            if isinstance(default, bool) or not isinstance(default, wanted):
                raise ValueError(f"{where}: {kind} needs a {wanted.__name__} field")
            if len(parsed) != 2 or not parsed[0] < parsed[1]:
                raise ValueError(f"{where}: {kind} needs [low, high] with low < high")
            if kind == "loguniform" and parsed[0] <= 0:
                raise ValueError(f"{where}: loguniform needs low > 0")
        space[key] = (kind, parsed)
    return space


def tune_space(space: dict[str, tuple[str, list[Any]]]) -> dict[str, Any]:
    from ray import tune

    out = {}
    for key, (kind, values) in space.items():
        if kind == "grid":
            out[key] = tune.grid_search(values)
        elif kind == "choice":
            out[key] = tune.choice(values)
        elif kind == "uniform":
            out[key] = tune.uniform(*values)
        elif kind == "loguniform":
            out[key] = tune.loguniform(*values)
        else:
            out[key] = tune.randint(values[0], values[1] + 1)
    return out


def _base_config(setup: dict[str, Any]) -> Any:
    from uavrl.algos import ALGORITHMS
    from uavrl.core.config import parse_assignments
    from uavrl.tasks.registry import get_task

    recipe = get_task(setup["task"]).recipes[setup["algo"]]
    config = ALGORITHMS[recipe.algorithm].make_config(recipe.preset)
    overrides = parse_assignments(type(config), setup["sets"], "--set")
    overrides.update(seed=setup["seed"], steps=setup["steps"])
    return dataclasses.replace(config, **overrides)


def _last(rows: list[dict[str, Any]], metric: str) -> float:
    """The last finite value of column ``metric`` in ``rows`` (NaN if none)."""
    for row in reversed(rows):
        try:
            value = float(row.get(metric) or "nan")
        except ValueError:
            continue
        if math.isfinite(value):
            return value
    return math.nan


def _last_logged(run_dir: Path, rows: list[dict[str, Any]], metric: str) -> float:
    """The last finite ``metric`` of the whole run: this chunk's rows, else the run's
    ``progress.csv`` (which holds the earlier chunks' rows too: a resumed chunk may log rows
    before its first update)."""
    import csv

    value = _last(rows, metric)
    if math.isnan(value) and (run_dir / "progress.csv").is_file():
        with open(run_dir / "progress.csv", newline="", encoding="utf-8") as handle:
            value = _last(list(csv.DictReader(handle)), metric)
    return value


def trainable(params: dict[str, Any], setup: dict[str, Any]) -> None:
    """One Tune trial: the trainer in ``setup["reports"]`` chunks, each reported to Tune with
    its checkpoint; resumes from Tune's checkpoint when the trial is restored or retried."""
    from ray import tune

    from uavrl.algos import ALGORITHMS
    from uavrl.algos.checkpoint import load_checkpoint_metadata
    from uavrl.scale.backends import pin_threads
    from uavrl.tasks.registry import get_task

    pin_threads(setup["cpus_per_trial"])
    task = get_task(setup["task"])
    recipe = task.recipes[setup["algo"]]
    algo_params = {k: v for k, v in params.items() if not k.startswith(ENV_PREFIX)}
    env_params = {k[len(ENV_PREFIX) :]: v for k, v in params.items() if k.startswith(ENV_PREFIX)}
    config = dataclasses.replace(_base_config(setup), **algo_params)
    env_kwargs = {**recipe.env_kwargs, **setup.get("env_sets", {}), **env_params}
    run_dir = Path(tune.get_context().get_trial_dir()) / "run"
    resume = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as saved:
            target = run_dir / "restored"
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(saved, target)
        resume = target
    done = int(load_checkpoint_metadata(resume)["step"]) if resume is not None else 0
    chunk = max(1, math.ceil(setup["steps"] / setup["reports"]))
    metric = setup["metric"]
    while done < setup["steps"]:
        target_steps = min(setup["steps"], done + chunk)
        env = task.make_env(num_envs=setup["num_envs"], device=setup["device"], **env_kwargs)
        result = ALGORITHMS[recipe.algorithm].train(
            env,
            dataclasses.replace(config, steps=target_steps),
            out_dir=run_dir,
            progress=False,
            resume_from=resume,
            env_id=task.env_id,
            env_kwargs=env_kwargs,
        )
        done = result.env_steps
        resume = result.checkpoint
        value = _last_logged(run_dir, result.rows, metric)
        if math.isnan(value):
            value = -math.inf if setup["mode"] == "max" else math.inf
        tune.report(
            {metric: value, "env_steps": done},
            checkpoint=tune.Checkpoint.from_directory(str(result.checkpoint)),
        )
        if done >= setup["steps"] or target_steps >= setup["steps"]:
            break
        _kill_once(setup.get("kill_once"))


def _kill_once(marker: str | None) -> None:
    """Tests: the first trial to get here creates ``marker`` and its worker process dies as if
    killed (SIGKILL), after its first report; Tune retries it from that report's checkpoint."""
    if marker is None:
        return
    import signal

    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return
    os.kill(os.getpid(), signal.SIGKILL)


def run_sweep(args: argparse.Namespace) -> dict[str, Any]:
    """Validate everything, start (or join) Ray, run or restore the Tune search, write the
    best config; returns ``{"best": {...}, "set_line": str, "trials": [...]}``."""
    from uavrl.core.seeding import check_training_seed
    from uavrl.tasks.registry import get_task

    task = get_task(args.task)
    if args.algo not in task.recipes:
        known = ", ".join(task.recipes) or "none"
        raise ValueError(f"unknown --algo {args.algo!r} for {task.name}; known: {known}")
    for flag, value in (("--samples", args.samples), ("--steps", args.steps),
                        ("--reports", args.reports), ("--num-envs", args.num_envs)):  # fmt: skip
        if value is not None and value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    if args.mode not in ("max", "min"):
        raise ValueError(f"--mode must be max or min, got {args.mode!r}")
    try:
        check_training_seed(args.seed)
    except ValueError as exc:
        raise ValueError(f"--seed: {exc}") from None
    cpus = args.cpus or os.cpu_count() or 1
    resources = Resources(cpus, args.cpus_per_trial, args.gpus_per_trial or 0.0).validate()
    probe = {"task": task.name, "algo": args.algo, "sets": list(args.set or []),
             "seed": args.seed, "steps": args.steps or 1}  # fmt: skip
    base = _base_config(probe)
    steps = args.steps or base.steps
    env_sets = _env_sets(task, list(getattr(args, "env_set", None) or []))
    env_kwargs = {**task.recipes[args.algo].env_kwargs, **env_sets}
    space = load_space(args.space, base, task, env_kwargs)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.address is not None:
        check_address(args.address)
    try:
        ray = import_ray(local=args.address is None)
        from ray import tune
        from ray.tune.schedulers import ASHAScheduler
    except (ImportError, ValueError):
        raise ValueError(f"uavrl sweep runs on Ray Tune: {INSTALL_RAY}") from None
    setup = {**probe, "steps": steps, "reports": args.reports, "metric": args.metric,
             "mode": args.mode, "num_envs": args.num_envs or 16, "device": args.device,
             "cpus_per_trial": resources.cpus_per_trial, "env_sets": env_sets,
             "kill_once": getattr(args, "kill_once", None)}  # fmt: skip
    path = out / "tune"
    if args.resume and not tune.Tuner.can_restore(str(path)):
        raise ValueError(f"--resume: no sweep to restore in {path}")
    owns = False
    if not ray.is_initialized():
        if args.address is None:
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)  # fmt: skip
        else:
            ray.init(address=args.address, log_to_driver=False, configure_logging=False)
        owns = True
    try:
        cluster_cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if resources.cpus_per_trial > cluster_cpus:
            raise ValueError(
                f"--cpus-per-trial {resources.cpus_per_trial} is more than the cluster's "
                f"{cluster_cpus:g} CPUs"
            )
        per_trial = {"cpu": resources.cpus_per_trial, "gpu": resources.gpus_per_trial}
        fn = tune.with_resources(tune.with_parameters(trainable, setup=setup), per_trial)
        if args.resume:
            tuner = tune.Tuner.restore(str(path), fn, resume_errored=True)
        else:
            scheduler = (
                ASHAScheduler(grace_period=1, reduction_factor=2, max_t=args.reports)
                if args.asha
                else None
            )
            tuner = tune.Tuner(
                fn,
                param_space=tune_space(space),
                tune_config=tune.TuneConfig(
                    metric=args.metric,
                    mode=args.mode,
                    num_samples=args.samples,
                    scheduler=scheduler,
                ),  # fmt: skip
                run_config=tune.RunConfig(
                    name="tune",
                    storage_path=str(out),
                    failure_config=tune.FailureConfig(max_failures=2),
                    verbose=0,
                ),
            )
        grid = tuner.fit()
        trials = []
        for result in grid:
            trials.append({
                "config": result.config,
                "metric": (result.metrics or {}).get(args.metric),
                "env_steps": (result.metrics or {}).get("env_steps"),
                "error": None if result.error is None else str(result.error).splitlines()[0],
            })  # fmt: skip
        ok = [t for t in trials if t["error"] is None and t["metric"] is not None]
        if not ok:
            raise ValueError(f"every trial failed: {[t['error'] for t in trials]}")
        best = (max if args.mode == "max" else min)(ok, key=lambda t: t["metric"])
    finally:
        if owns:
            ray.shutdown()
    sets = [_flag(k, v) for k, v in best["config"].items()]
    set_line = " ".join(sets)
    given = [f"--set {shlex.quote(s)}" for s in args.set or []]
    given += [f"--env-set {shlex.quote(s)}" for s in getattr(args, "env_set", None) or []]
    command = f"uavrl train {task.name} --algo {args.algo} " + " ".join(given + sets)
    (out / "best.txt").write_text(set_line + "\n" + command + "\n", "utf-8")
    payload = {"best": best, "set_line": set_line, "command": command, "trials": trials,
               "metric": args.metric, "mode": args.mode}  # fmt: skip
    (out / "best.json").write_text(json.dumps(payload, indent=1, default=str) + "\n", "utf-8")
    return payload


def _flag(key: str, value: Any) -> str:
    """``--set NAME=VALUE`` (an algorithm field) or ``--env-set NAME=VALUE`` (``env.NAME``)."""
    if key.startswith(ENV_PREFIX):
        return f"--env-set {shlex.quote(f'{key[len(ENV_PREFIX) :]}={_as_text(value)}')}"
    return f"--set {shlex.quote(f'{key}={_as_text(value)}')}"


def _env_sets(task: Any, items: list[str]) -> dict[str, Any]:
    """``--env-set NAME=VALUE`` items -> env kwargs, checked against the task's config."""
    from uavrl.core.config import parse_assignments

    out = parse_assignments(type(task.default_config()), items, "--env-set")
    try:
        task.parse_config(out)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--env-set: {exc}") from None
    return out


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """``uavrl sweep TASK --algo A --space FILE.yaml ...`` (``func=cmd_sweep``)."""
    p = subparsers.add_parser(
        "sweep", help="hyperparameter search on Ray Tune", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("task", help="a task with training recipes")
    p.add_argument("--algo", required=True, help="one of the task's recipes")
    p.add_argument(
        "--space", required=True, help="YAML: field (env.FIELD: task field) -> {grid: [..]} etc."
    )
    p.add_argument("--samples", type=int, default=1, help="samples of the random entries")
    p.add_argument("--asha", action="store_true", help="ASHA early stopping over the reports")
    p.add_argument("--steps", type=int, default=None, help="env steps per trial")
    p.add_argument("--reports", type=int, default=4, help="progress reports (chunks) per trial")
    p.add_argument("--metric", default="episode_return", help="progress.csv column to optimise")
    p.add_argument("--mode", default="max", help="max or min")
    p.add_argument("--num-envs", type=int, default=None, help="sub-envs per trial (default 16)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="fix a training config field for every trial")  # fmt: skip
    p.add_argument("--env-set", action="append", default=[], metavar="NAME=VALUE",
                   help="fix a task config field (env kwarg) for every trial")  # fmt: skip
    p.add_argument("--out", default="runs/sweep")
    p.add_argument("--resume", action="store_true", help="restore the sweep in --out")
    p.add_argument("--cpus", type=int, default=None)
    p.add_argument("--cpus-per-trial", type=int, default=1)
    p.add_argument("--gpus-per-trial", type=float, default=None)
    p.add_argument("--address", default=None, help="auto or HOST:PORT of a Ray cluster head")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args: argparse.Namespace) -> int:
    payload = run_sweep(args)
    if args.json:
        print(json.dumps(payload, default=str))
    else:
        for t in payload["trials"]:
            state = t["error"] or f"{args.metric} {t['metric']:.4g} at {t['env_steps']} steps"
            print(f"  {t['config']}: {state}")
        print(f"best: {payload['set_line']}\n{payload['command']}")
        print(f"best.txt and best.json: {args.out}/")
    return 0
