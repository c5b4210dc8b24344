"""The ``uavrl`` command. Every task-specific part comes from the task registry
(:mod:`uavrl.tasks.registry`): the tasks each command offers, their flags, algorithms,
baselines, evaluation protocols and viewer adapters.

    uavrl train TASK --algo NAME [--preset P] [--num-envs N] [--steps S] [--seed K]
                     [task flags] [--out DIR] [--set k=v ...] [--env-set k=v ...]
    uavrl eval TASK --policy PATH|shipped:NAME|BASELINE[,...] [protocol flags] [--out DIR]
                    [--json]
    uavrl bench env --task TASK --num-envs N [--seconds 5] [--env-set K=V] [--json] [--out F]
    uavrl score attitude --controller pid|shipped:NAME|PATH [--episodes 50] [--change PRESET]
                         [--online] [--json]
    uavrl play TASK [--policy ...] [task flags] [--port 8765] ; uavrl record TASK --out FILE
    uavrl replay FILE ; uavrl trim --aircraft aerosonde --airspeed 25 [--json] ; uavrl demo

``uavrl COMMAND TASK --help`` lists a task's flags. Bad arguments print a message naming the
problem (and the flag) and exit with status 2, before any long work: outputs (``--out``) are
created and probed writable first. JSON (``--json``, ``bench --out``) is strict: a NaN or
infinite number is written as ``null``. A run folder is append-only history: ``--resume``
keeps ``progress.csv``'s rows up to the checkpoint and adds a line to ``command.txt``, and
continues with the checkpoint's config and env settings (a change to either, by ``--set``,
``--preset``, task flags or ``--env-set``, is refused unless ``--allow-config-change``); a
run that would write over a checkpoint already in ``--out`` is refused unless
``--overwrite``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Any

# Before torch is imported: OpenMP threads that spin while waiting make small-tensor work
# several times slower when another process shares the cores (common on 2-core machines).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from uavrl.core import fastpath  # noqa: E402
from uavrl.core.fastpath import apply_threads, describe  # noqa: E402
from uavrl.core.jsonio import json_text  # noqa: E402  (re-exported: uavrl.cli.json_text)
from uavrl.tasks.registry import TaskSpec, all_tasks, get_task  # noqa: E402


class UsageError(ValueError):
    """A bad command-line value; reported with exit status 2."""


# ---------------------------------------------------------------------- configs
def build_algo_config(algo: str, preset: str | None, overrides: dict[str, Any]):
    """The config of algorithm ``algo`` (a key of :data:`uavrl.algos.ALGORITHMS`) from
    ``preset`` (None: its default preset) with field ``overrides`` (strings parsed against
    the field's current value)."""
    from uavrl.algos import ALGORITHMS

    if algo not in ALGORITHMS:
        raise UsageError(f"unknown algorithm {algo!r}; known: {', '.join(ALGORITHMS)}")
    config = ALGORITHMS[algo].make_config(preset)
    fields = {f.name for f in dataclasses.fields(config)}
    parsed = {}
    for key, raw in overrides.items():
        if key not in fields:
            raise UsageError(f"{algo} has no config field {key!r}; see --help-config")
        parsed[key] = _parse_value(config, key, raw)
    try:
        return dataclasses.replace(config, **parsed)
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def _parse_value(config: Any, key: str, raw: Any) -> Any:
    """``raw`` (a ``--set``/``--env-set`` string) as a value of field ``key`` of ``config``'s
    class, by the field's annotated type (:func:`uavrl.core.config.parse_field_value`:
    ``2.7`` is not an int, ``inf`` is not a float, ``yes`` is not a bool)."""
    from uavrl.core.config import parse_field_value

    if not isinstance(raw, str):
        return raw
    try:
        return parse_field_value(type(config), key, raw)
    except ValueError as exc:
        raise UsageError(f"{exc} (current {getattr(config, key)!r})") from None


def config_help(algo: str, preset: str | None = None) -> str:
    """Every config field of ``algo`` with its value in ``preset`` (None: the default preset)
    and its docstring."""
    from uavrl.algos import ALGORITHMS
    from uavrl.core.config import field_docs

    entry = ALGORITHMS[algo]
    config = entry.make_config(preset)
    docs = field_docs(entry.config)
    name = preset or entry.default_preset
    lines = [f"{entry.config.__name__} fields, preset {name!r} (set with --set NAME=VALUE):"]
    for f in dataclasses.fields(config):
        lines.append(f"  {f.name} = {getattr(config, f.name)!r}\n      {docs.get(f.name, '')}")
    return "\n".join(lines)


def _pairs(items: list[str] | None, flag: str) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"{flag} expects NAME=VALUE, got {item!r}")
        key, value = (part.strip() for part in item.split("=", 1))
        out[key] = value
    return out


def _env_overrides(items: list[str] | None, task: TaskSpec) -> dict[str, Any]:
    """``--env-set NAME=VALUE`` -> env kwargs of ``task``, parsed against the field's default."""
    config = task.default_config()
    out: dict[str, Any] = {}
    for key, raw in _pairs(items, "--env-set").items():
        if not hasattr(config, key) or key.startswith("_"):
            raise UsageError(f"{type(config).__name__} has no field {key!r}")
        out[key] = _parse_value(config, key, raw)
    return out


def _task_options(args: argparse.Namespace, task: TaskSpec, command: str) -> dict[str, Any]:
    """The env kwargs set by ``task``'s flags on ``command`` (those left at None omitted)."""
    options = {}
    for option in task.options:
        if command in option.defaults:
            value = getattr(args, option.field)
            if value is not None:
                options[option.field] = value
    return options


def _parse_threads(raw: str) -> int | None:
    """``--threads auto|N`` -> None (choose) or N."""
    try:
        return fastpath.parse_threads(raw)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _compile_kwargs(setting: str, task: TaskSpec) -> dict[str, Any]:
    """``--compile on|off`` -> every ``compile_*`` field of ``task`` set to it (``auto``: none
    set, the config's own default); ``--env-set`` of one field still wins."""
    if setting == "auto":
        return {}
    return {field: setting for field in task.compile_kernels}


def _make_env(task: TaskSpec, num_envs: int, device: str, env_kwargs: dict[str, Any]):
    """The task's env; a bad option is a ``UsageError`` naming the flag that set it."""
    try:
        return task.make_env(num_envs=num_envs, device=device, **env_kwargs)
    except ValueError as exc:
        raise UsageError(_name_flag(task, str(exc))) from None


def _name_flag(task: TaskSpec, message: str) -> str:
    """Prefix ``message`` with the flag of the task option it names, if any."""
    for option in task.options:
        if message.startswith(option.field) or f" {option.field} " in f" {message} ":
            return f"{option.flag}: {message}"
    return message


# ---------------------------------------------------------------------- checks
MAX_NUM_ENVS = 1 << 20
"""Largest ``--num-envs`` accepted (about a million sub-envs; more is a typo, not a run)."""
MAX_THREADS = fastpath.MAX_THREADS
MAX_BENCH_SECONDS = 24 * 3600.0
"""``bench --seconds`` is in ``(0, MAX_BENCH_SECONDS]``."""


def _check_int_range(value: int, flag: str, low: int, high: int) -> int:
    if not low <= value <= high:
        raise UsageError(f"{flag} must be in [{low}, {high}], got {value}")
    return value


def _check_device(device: str) -> str:
    """``--device`` resolved now (``ValueError`` naming the flag: no such device, or CUDA
    asked for on a machine without it), before any long work."""
    from uavrl.core.env import resolve_device

    try:
        resolve_device(device)
    except ValueError as exc:
        raise UsageError(f"--device: {exc}") from None
    return device


def _check_writable_dir(path: str | Path, flag: str) -> Path:
    """Create folder ``path`` (and its parents) and write and remove a probe file in it, so
    an output that cannot be written fails before the work whose results it would hold."""
    if str(path).strip() == "":
        raise UsageError(f"{flag} is empty; give a folder")
    folder = Path(path)
    probe = folder / f".uavrl-write-probe-{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except (OSError, ValueError) as exc:  # ValueError: an embedded NUL byte
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise UsageError(f"{flag} {str(path)!r} cannot be written: {reason}") from None
    return folder


def _check_writable_file(path: str | Path, flag: str) -> Path:
    """Like :func:`_check_writable_dir` for a file: its folder is created and the file
    itself opened for appending (and removed again if it did not exist)."""
    if str(path).strip() == "":
        raise UsageError(f"{flag} is empty; give a file name")
    file = Path(path)
    if file.is_dir():
        raise UsageError(f"{flag} {str(path)!r} is a folder; give a file name")
    _check_writable_dir(file.parent, flag)
    existed = file.exists()
    try:
        with open(file, "ab"):
            pass
        if not existed:
            file.unlink()
    except (OSError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise UsageError(f"{flag} {str(path)!r} cannot be written: {reason}") from None
    return file


def _name_protocol_flags(message: str, args: argparse.Namespace) -> str:
    """``message`` (a protocol config's ``ValueError``) prefixed with the flags whose option
    names it ("rounds and trials must be >= 1" -> "--rounds/--trials: ..."), unless it names
    a flag already."""
    if "--" in message:
        return message
    words = set(message.replace(",", " ").replace(":", " ").split())
    flags = [
        "--" + dest.replace("_", "-")
        for dest in vars(args)
        if dest in words and dest not in ("task", "func", "argv", "command")
    ]
    return f"{'/'.join(flags)}: {message}" if flags else message


def _protocol_config(protocol: Any, args: argparse.Namespace) -> Any:
    """``protocol.config_from_args(args)``; its error (a ``ValueError``, or the
    ``OverflowError`` of ``int(float("inf"))``) names the flag that caused it: the one its
    message names, else the one whose reset to the default makes the error go away."""
    try:
        return protocol.config_from_args(args)
    except (ValueError, OverflowError, TypeError) as exc:
        message = str(exc)
    named = _name_protocol_flags(message, args)
    if named == message and "--" not in message:
        probe = argparse.ArgumentParser(add_help=False)
        protocol.add_arguments(probe)
        for action in probe._actions:
            if not action.option_strings or getattr(args, action.dest, None) == action.default:
                continue
            trial = argparse.Namespace(**{**vars(args), action.dest: action.default})
            try:
                protocol.config_from_args(trial)
            except (ValueError, OverflowError, TypeError):
                continue
            named = f"{action.option_strings[0]}: {message}"
            break
    raise UsageError(named)


def _check_policy_locations(task: TaskSpec, specs: list[str], flag: str) -> None:
    """Each spec is a baseline of ``task``, an existing ``shipped:NAME`` or an existing path
    (checked before any policy is loaded or flown; loading checks the rest)."""
    from uavrl.eval.policies import checkpoint_location, shipped_names

    for spec in specs:
        if task.find_baseline(spec) is not None:
            continue
        try:
            path, _ = checkpoint_location(
                spec,
                f"a checkpoint directory, shipped:NAME (for {task.name}: "
                f"{', '.join(shipped_names(task.name)) or 'none'}) nor one of "
                f"{', '.join(task.baseline_names()) or 'no baselines'}",
            )
        except (ValueError, OSError) as exc:
            raise UsageError(f"{flag}: {exc}") from None
        if not (path / "config.json").is_file():
            raise UsageError(
                f"{flag} {spec!r}: {path} has no config.json (not a checkpoint directory, nor a "
                "run folder with checkpoint/)"
            )


def _policy_specs(raw: str, flag: str = "--policy") -> list[str]:
    """``a,b`` -> ``["a", "b"]``; an empty list or an empty item (``a,,b``) is refused."""
    specs = [s.strip() for s in raw.split(",")]
    if not any(specs):
        raise UsageError(f"{flag} names no policy")
    if not all(specs):
        raise UsageError(f"{flag} {raw!r} has an empty item; separate policies by one comma")
    return specs


# ---------------------------------------------------------------------- commands
def cmd_train(args: argparse.Namespace) -> int:
    from uavrl.algos import ALGORITHMS
    from uavrl.core.seeding import check_training_seed

    task = get_task(args.task)
    if args.algo not in task.recipes:
        raise UsageError(
            f"unknown algorithm {args.algo!r} for {task.name}; known: {', '.join(task.recipes)}"
        )
    recipe = task.recipes[args.algo]
    if args.help_config:
        print(config_help(recipe.algorithm, args.preset or recipe.preset))
        return 0
    overrides: dict[str, Any] = dict(_pairs(args.set, "--set"))
    if args.steps is not None:
        if args.steps < 1:
            raise UsageError(f"--steps must be >= 1, got {args.steps}")
        overrides["steps"] = args.steps
    if args.seed is not None:
        try:
            overrides["seed"] = check_training_seed(args.seed)
        except ValueError as exc:
            raise UsageError(f"--seed: {exc}") from None
    _check_int_range(args.num_envs, "--num-envs", 1, MAX_NUM_ENVS)
    threads = _parse_threads(args.threads)
    _check_device(args.device)
    config = build_algo_config(recipe.algorithm, args.preset or recipe.preset, overrides)
    resume = None
    if args.resume is not None:
        resume, config = _resume_config(args, task, recipe, config)
    # the recipe's env kwargs beat the task flags' defaults; flags given explicitly beat both
    options = _task_options(args, task, "train")
    given = set(getattr(args, "given_task_flags", ()))
    env_kwargs = {
        **options,
        **recipe.env_kwargs,
        **{k: v for k, v in options.items() if k in given},
        **_compile_kwargs(args.compile, task),
        **_env_overrides(args.env_set, task),
    }
    if resume is not None:
        env_kwargs = _resume_env_kwargs(args, task, recipe, resume)
    if args.out is not None and not args.out.strip():
        raise UsageError("--out is empty; give a folder")
    env = _make_env(task, args.num_envs, args.device, env_kwargs)
    extra = {}
    if args.demonstrator is not None:
        extra["demonstrator"] = _demonstrator(args, task, recipe.algorithm, env_kwargs)
    # Created only once every argument is known good (no empty run folder for a typo), and
    # probed before the first step.
    out = Path(args.out or f"runs/{task.name}-{args.algo}-{time.strftime('%Y%m%d-%H%M%S')}")
    _check_no_checkpoint_to_overwrite(out, resume, args.overwrite)
    _check_writable_dir(out, "--out")
    if resume is not None:
        _carry_history(resume, out)
    _append_command(out, getattr(args, "argv", None))
    # Small networks and per-env-step updates: one thread is faster than two on 2 cores
    # (--threads auto); set before the first step, when compiled kernels compile.
    threads = apply_threads(threads, any(env.compiled.values()), env.num_envs)
    result = ALGORITHMS[recipe.algorithm].train(
        env,
        config,
        out_dir=out,
        progress=not args.no_progress,
        resume_from=resume,
        env_id=task.env_id,
        env_kwargs=env_kwargs,
        **extra,
    )
    print(
        f"trained {args.algo} on {task.name} for {result.env_steps} env steps in "
        f"{result.wall_time_s:.0f} s ({result.env_steps_per_s:.0f} steps/s; "
        f"{describe(env.compiled, threads)}); checkpoint: {result.checkpoint}"
    )
    return 0


def _append_command(out: Path, argv: list[str] | None) -> None:
    """One line per invocation in ``out/command.txt``: the UTC time and the command (a run
    folder is append-only history; a resume adds its line below the first run's)."""
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    command = "uavrl " + shlex.join(argv) if argv is not None else "uavrl train (from Python)"
    with open(out / "command.txt", "a", encoding="utf-8", errors="backslashreplace") as handle:
        handle.write(f"{stamp}  {command}\n")


def _carry_history(checkpoint: Path, out: Path) -> None:
    """Resuming run folder A's checkpoint into another folder B: B starts with A's
    ``progress.csv`` and ``command.txt`` (where B has none), so B holds the whole history;
    the rows past the checkpoint's step are dropped as for a resume in place."""
    import shutil

    from uavrl.algos.training import CHECKPOINT_DIR

    if checkpoint.name != CHECKPOINT_DIR or checkpoint.parent.resolve() == out.resolve():
        return
    for name in ("progress.csv", "command.txt"):
        if (checkpoint.parent / name).is_file() and not (out / name).exists():
            shutil.copyfile(checkpoint.parent / name, out / name)


def _resume_location(spec: str) -> Path:
    """The checkpoint directory of ``--resume SPEC`` (a checkpoint directory or a run folder
    with ``checkpoint/``), after removing the temporaries a killed save left beside it."""
    from uavrl.algos.checkpoint import CONFIG_FILE, TRAIN_STATE_FILE, recover_checkpoint
    from uavrl.algos.training import CHECKPOINT_DIR

    if not spec.strip():
        raise UsageError("--resume is empty; give a run folder or checkpoint directory")
    if spec.startswith("shipped:"):
        raise UsageError(
            f"--resume {spec!r}: a shipped policy holds weights only, no training state to "
            "resume; resume a run folder or checkpoint directory of your own"
        )
    path = Path(spec)
    if not path.exists():
        raise UsageError(f"--resume {spec!r}: no such run folder or checkpoint directory")
    if not path.is_dir():
        raise UsageError(f"--resume {spec!r} is a file, not a run folder or checkpoint directory")
    if not (path / CONFIG_FILE).is_file():
        recover_checkpoint(path / CHECKPOINT_DIR)
        if (path / CHECKPOINT_DIR).is_dir():
            path = path / CHECKPOINT_DIR
    else:
        recover_checkpoint(path)
    if not (path / CONFIG_FILE).is_file():
        raise UsageError(
            f"--resume {spec!r}: {path} has no {CONFIG_FILE} (not a checkpoint directory, nor "
            f"a run folder with {CHECKPOINT_DIR}/)"
        )
    if not (path / TRAIN_STATE_FILE).is_file():
        raise UsageError(
            f"--resume {spec!r}: {path} has no {TRAIN_STATE_FILE}; a weights-only checkpoint "
            "(a snapshot, a shipped policy) cannot be resumed"
        )
    return path


def _resume_config(args: argparse.Namespace, task: TaskSpec, recipe, config: Any):
    """``(checkpoint directory, config)`` of ``train --resume``.

    The run continues with the checkpoint's own config, ``--set``/``--seed``/``--steps``
    applied to it (without ``--preset``), or with the config of ``--preset`` and ``--set``
    (re-running the first run's command line with ``--resume`` added gives the same config).
    A config that differs from the checkpoint's in any field other than ``steps`` is
    refused unless ``--allow-config-change``. ``steps`` must be above the checkpoint's step
    (else the run would train nothing and rewrite the checkpoint)."""
    from uavrl.algos.checkpoint import CheckpointError, load_checkpoint_metadata, load_config
    from uavrl.core.config import config_to_dict

    path = _resume_location(args.resume)
    try:
        meta = load_checkpoint_metadata(path)
        if meta["algo"] != recipe.algorithm:
            raise CheckpointError(
                f"it is a {meta['algo']} checkpoint; this run trains {recipe.algorithm}"
            )
        if meta.get("env_id") not in (None, task.env_id):
            raise CheckpointError(f"it was trained on {meta['env_id']}, not {task.env_id}")
        saved = load_config(path)
    except (ValueError, OSError) as exc:
        raise UsageError(f"--resume {args.resume!r}: {exc}") from None
    if args.preset is None:  # the checkpoint's config, with this command's --set/--seed/--steps
        overrides = {k: _parse_value(saved, k, v) for k, v in _pairs(args.set, "--set").items()}
        overrides["steps"] = config.steps if args.steps is not None else saved.steps
        if args.seed is not None:
            overrides["seed"] = config.seed
        unknown = [k for k in overrides if not hasattr(saved, k)]
        if unknown:
            raise UsageError(f"{recipe.algorithm} has no config field {unknown[0]!r}")
        try:
            config = dataclasses.replace(saved, **overrides)
        except (TypeError, ValueError) as exc:
            raise UsageError(str(exc)) from None
    # fields that training fills in from the env (HPPO's action sizes) are the checkpoint's
    # where this command leaves them unknown, so the first run's command line still matches
    filled = {
        k: getattr(saved, k)
        for k in getattr(type(config), "ENV_FIELDS", ())
        if not getattr(config, k) and hasattr(saved, k)
    }
    config = dataclasses.replace(config, **filled) if filled else config
    now = json.loads(json.dumps(config_to_dict(config)))
    before = json.loads(json.dumps(config_to_dict(saved)))
    changed = [k for k in sorted(set(now) | set(before)) if k != "steps"
               and now.get(k) != before.get(k)]  # fmt: skip
    if changed and not args.allow_config_change:
        details = ", ".join(f"{k}: {before.get(k)!r} -> {now.get(k)!r}" for k in changed)
        raise UsageError(
            f"--resume {args.resume!r}: the config differs from the checkpoint's ({details}); "
            "resume with the checkpoint's --preset/--set/--seed (or none of them) to keep it, "
            "or pass --allow-config-change to train on with the new one"
        )
    step = int(meta.get("step", 0))
    if config.steps <= step:
        raise UsageError(
            f"--steps: the checkpoint {path} is at step {step}; resuming needs --steps above "
            f"it (got {config.steps}), else nothing would be trained"
        )
    return path, config


def _check_no_checkpoint_to_overwrite(out: Path, resume: Path | None, overwrite: bool) -> None:
    """A run that would write its checkpoint over one already in ``out`` (a fresh run, or a
    resume of another folder's checkpoint) is refused unless ``--overwrite``: ``out`` is a
    run folder whose training would be lost. Resuming ``out``'s own checkpoint is fine."""
    from uavrl.algos.checkpoint import CONFIG_FILE
    from uavrl.algos.training import CHECKPOINT_DIR

    if overwrite:
        return
    existing = out / CHECKPOINT_DIR
    # A save killed between its two renames leaves only .checkpoint.old-* (restored at start).
    held = existing.exists() or any(
        (old / CONFIG_FILE).is_file() for old in out.glob(f".{CHECKPOINT_DIR}.old-*")
    )
    if not held:
        return
    if resume is not None and existing.exists() and resume.resolve() == existing.resolve():
        return
    step = ""
    try:
        step = f" at step {int(json.loads((existing / CONFIG_FILE).read_text())['step'])}"
    except (OSError, ValueError, KeyError, TypeError):
        pass
    doing = "resuming another checkpoint into it" if resume is not None else "a fresh run"
    raise UsageError(
        f"--out {str(out)!r} already holds a checkpoint{step}; {doing} would overwrite it. "
        f"Continue that run with --resume {shlex.quote(str(out))}, choose a new --out folder, "
        "or pass --overwrite to replace it"
    )


def _json_value(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    return str(value)


def _resume_env_kwargs(args: argparse.Namespace, task: TaskSpec, recipe, resume: Path):
    """The env kwargs of ``train --resume``: the checkpoint's, with the task flags and
    ``--env-set`` given on this command line applied (a flag left at its default keeps the
    checkpoint's value). Any difference from the checkpoint's is refused, listed with the
    flag that made it, unless ``--allow-config-change``."""
    from uavrl.algos.checkpoint import CheckpointError, load_checkpoint_metadata

    try:
        saved = load_checkpoint_metadata(resume).get("env_kwargs") or {}
    except (ValueError, OSError) as exc:
        raise UsageError(f"--resume {args.resume!r}: {exc}") from None
    if not isinstance(saved, dict):
        raise UsageError(
            f"--resume {args.resume!r}: {CheckpointError.__name__}: its env_kwargs are not a "
            "JSON object"
        )
    given = set(getattr(args, "given_task_flags", ()))
    flags = {o.field: o for o in task.options if "train" in o.defaults}
    explicit = {k: v for k, v in _task_options(args, task, "train").items() if k in given}
    env_set = _env_overrides(args.env_set, task)
    resumed = {**recipe.env_kwargs, **saved, **explicit, **env_set}
    defaults = task.default_config()
    keys = sorted(set(saved) | set(resumed))

    def effective(kwargs: dict[str, Any]) -> dict[str, Any]:
        full = {k: kwargs[k] if k in kwargs else getattr(defaults, k, None) for k in keys}
        return json.loads(json.dumps(full, default=_json_value))

    before, now = effective(saved), effective(resumed)
    changed = [k for k in keys if before[k] != now[k]]
    if changed and not args.allow_config_change:

        def source(key: str) -> str:
            if key in env_set:
                return f"--env-set {key}"
            if key in explicit:
                return flags[key].flag
            return f"{key} (the {args.algo} recipe's)"

        details = ", ".join(f"{source(k)}: {before[k]!r} -> {now[k]!r}" for k in changed)
        raise UsageError(
            f"--resume {args.resume!r}: the env settings differ from the checkpoint's "
            f"({details}); leave out those task flags and --env-set to keep the checkpoint's, "
            "or pass --allow-config-change to train on with the new ones"
        )
    return resumed


def _demonstrator(args: argparse.Namespace, task: TaskSpec, algorithm: str, env_kwargs: dict):
    """``--demonstrator NAME``: a baseline of the task flies the warm-up steps and labels the
    transitions with its actions."""
    from uavrl.algos.off_policy import Demonstrator
    from uavrl.eval.policies import resolve_policy

    if algorithm not in ("ddpg", "td3", "sac"):
        raise UsageError(f"--demonstrator needs an off-policy algorithm, not {algorithm}")
    if not 0.0 <= args.demonstrator_noise <= 1.0:  # NaN fails too
        raise UsageError(f"--demonstrator-noise must be in [0, 1], got {args.demonstrator_noise}")
    policy = resolve_policy(args.demonstrator, task.name, args.device, env_kwargs=env_kwargs)
    return Demonstrator(policy.policy, args.demonstrator_noise)


def cmd_eval(args: argparse.Namespace) -> int:
    from uavrl.eval.protocol import run_evaluation

    task = get_task(args.task)
    protocol = task.evaluation_protocol()
    config = _protocol_config(protocol, args)
    specs = _policy_specs(args.policy)
    _check_policy_locations(task, specs, "--policy")
    _check_device(args.device)
    threads = _parse_threads(args.threads)
    if args.out is not None:
        _check_writable_dir(args.out, "--out")
    # Evaluation batches are episodes x cases, a few hundred envs at most, which the
    # protocols step eager unless they choose otherwise: the small-batch thread count.
    apply_threads(threads, compiled=False, num_envs=1)
    results = run_evaluation(protocol, task.name, specs, config, args.device, not args.json)
    if args.out:
        report = protocol.write_report(results, config, Path(args.out))
    if args.json:
        payload = protocol.to_json(results, config)
        if len(results) == 1:  # one method: its numbers at the top level too
            payload = {**next(iter(payload["methods"].values())), **payload}
        print(json_text(payload))
    else:
        print(protocol.markdown(results, config))
        if args.out:
            print(f"\nreport: {report}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from uavrl.eval.throughput import measure_env_throughput

    if args.what != "env":
        raise UsageError(f"unknown benchmark {args.what!r}; known: env")
    task = get_task(args.task)
    _check_int_range(args.num_envs, "--num-envs", 1, MAX_NUM_ENVS)
    if not (math.isfinite(args.seconds) and 0 < args.seconds <= MAX_BENCH_SECONDS):
        raise UsageError(
            f"--seconds must be a finite number in (0, {MAX_BENCH_SECONDS:g}], got {args.seconds}"
        )
    _check_device(args.device)
    threads = _parse_threads(args.threads)
    overrides = {**_compile_kwargs(args.compile, task), **_env_overrides(args.env_set, task)}
    if args.out is not None:
        _check_writable_file(args.out, "--out")
    threads = fastpath.apply_threads_for_task(task, overrides, args.num_envs, args.device, threads)
    try:
        result = measure_env_throughput(
            task.name, args.num_envs, args.seconds, args.device, **overrides
        )
    except ValueError as exc:
        raise UsageError(_name_flag(task, str(exc))) from None
    if args.out is not None:
        Path(args.out).write_text(json_text(result.as_dict()) + "\n", encoding="utf-8")
    if args.json:
        print(json_text(result.as_dict()))
    else:
        print(
            f"{result.task}: {result.num_envs} envs, {result.steps_per_second:,.0f} agent "
            f"steps/s on {result.device} ({describe(result.compiled, result.threads)}), "
            f"peak RSS {result.peak_rss_mb:.0f} MiB"
        )
        if any(result.compiled.values()):
            print(
                f"first 10 steps: {result.warmup_s:.1f} s (compiling; inductor caches the "
                "kernels on disk, so later runs on this machine start faster)"
            )
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from uavrl.eval.protocol import DemoOptions

    train_first = os.environ.get("DEMO_TRAIN", "") not in ("", "0")
    if args.rounds < 1:
        raise UsageError(f"--rounds must be >= 1, got {args.rounds}")
    if args.train_steps < 1:
        raise UsageError(f"--train-steps must be >= 1, got {args.train_steps}")
    _check_device(args.device)
    _check_writable_dir(args.out, "--out")
    parts = []
    for task in all_tasks():
        protocol = task.evaluation_protocol() if task.evaluation else None
        if protocol is None or not hasattr(protocol, "demo"):
            continue
        options = DemoOptions(
            out_dir=Path(args.out) / task.name,
            device=args.device,
            rounds=args.rounds,
            train_first=train_first,
            train_steps=args.train_steps,
        )
        start = time.perf_counter()
        protocol.demo(options)
        parts.append((task.name, time.perf_counter() - start, options.out_dir))
    print("\n== Demo parts")
    for name, seconds, out_dir in parts:
        print(f"  {name:<16} {seconds:6.0f} s   {out_dir}/")
    print(f"  {'total':<16} {sum(s for _, s, _ in parts):6.0f} s")
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from uavrl.eval.policies import resolve_policy

    task = get_task(args.what)
    protocol = task.evaluation_protocol()
    if not hasattr(protocol, "score"):
        raise UsageError(f"task {task.name} has no score")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.out is not None and not args.out.strip():
        raise UsageError("--out is empty; give a folder")
    out = args.out or f"runs/score-{args.what}"
    threads = _parse_threads(args.threads)
    if not args.controller.strip():
        raise UsageError("--controller is empty; give pid, shipped:NAME or a checkpoint path")
    try:
        resolved = resolve_policy(args.controller, task.name, env_kwargs=None)
    except ValueError as exc:
        raise UsageError(f"--controller: {exc}") from None
    _check_writable_dir(out, "--out")
    extra = {"online": True} if args.online else {}
    apply_threads(threads, compiled=False, num_envs=args.episodes)
    try:
        payload = protocol.score(resolved, args.episodes, args.change, out, **extra)
    except ValueError as exc:  # raised before flying: the change preset, --online's learner
        message = str(exc)
        flag = "--change" if "change" in message else "--online" if args.online else None
        raise UsageError(f"{flag}: {message}" if flag else message) from None
    if args.json:
        print(json_text(payload))
        return 0
    print(f"{args.what} score of {args.controller}{' online' if args.online else ''} "
          f"({args.change or 'nominal'}, {args.episodes} episodes)")  # fmt: skip
    for key, cap in (("stabilization", 30), ("control_quality", 40), ("dispersal", 30)):
        print(f"  {key:<16} {payload[key]:6.1f} / {cap}")
    print(f"  {'total':<16} {payload['total']:6.1f} / 100")
    print(f"step responses and score.json: {out}/")
    return 0


def _play_args(args: argparse.Namespace, command: str) -> tuple[str | None, dict[str, Any]]:
    """Policy spec and task options of ``uavrl play`` / ``uavrl record``."""
    task = get_task(args.task)
    policy = args.policy or task.play_policy or "none"
    return (None if policy == "none" else policy), _task_options(args, task, command)


def cmd_play(args: argparse.Namespace) -> int:
    from uavrl.viewer.server import serve_play

    policy, options = _play_args(args, "play")
    serve_play(
        policy,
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

    policy, options = _play_args(args, "record")
    if args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    record_episodes(
        policy, args.episodes, args.out, seed=args.seed, task=args.task, options=options
    )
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

    if not args.aircraft.strip():
        raise UsageError("--aircraft is empty; give aerosonde, uav30 or a YAML path")
    try:
        report = trim_report(args.aircraft, args.airspeed)
    except (ValueError, OSError) as exc:
        message = str(exc)
        flag = "--airspeed" if message.startswith("airspeed") else "--aircraft"
        raise UsageError(f"{flag}: {message}") from None
    if args.json:
        print(json_text(report))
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
class _TaskFlag(argparse.Action):
    """A task flag (``store``, or a switch with ``nargs=0`` storing ``const``) that also
    records on the namespace that it was given (``given_task_flags``), so ``train --resume``
    can tell ``--density 40`` from the flag's default."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)
        given = tuple(getattr(namespace, "given_task_flags", ()))
        namespace.given_task_flags = (*given, self.dest)


def _add_task_parsers(
    command: argparse.ArgumentParser,
    name: str,
    tasks: list[TaskSpec],
    common: argparse.ArgumentParser,
    func,
    epilog,
    extra=None,
) -> None:
    """One sub-parser per task under ``command`` (``uavrl NAME TASK ...``), each with the
    ``common`` flags, the task's own flags for ``name`` (its :class:`~uavrl.tasks.registry.
    TaskOption` s), ``extra(task, parser)`` and ``epilog(task)`` below its help."""
    sub = command.add_subparsers(dest="task", required=True, metavar="TASK")
    for task in tasks:
        parser = sub.add_parser(task.name, parents=[common], help=task.summary, epilog=epilog(task))
        for option in task.options:
            if name not in option.defaults:
                continue
            kwargs: dict[str, Any] = {
                "dest": option.field,
                "help": option.help,
                "action": _TaskFlag,
            }
            if option.action == "store":
                kwargs.update(type=option.type, default=option.defaults[name])
            else:  # a switch: no value, stores True (store_true) or False (store_false)
                flag_value = option.action == "store_true"
                kwargs.update(nargs=0, const=flag_value, default=not flag_value)
            parser.add_argument(option.flag, **kwargs)
        if extra is not None:
            extra(task, parser)
        parser.set_defaults(func=func)


def _add_fast_path_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        default="auto",
        help="torch CPU threads: auto (the fastest for the path and batch: 1 for compiled "
        "kernels on up to 2 cores and for small batches, else all cores) or N",
    )
    parser.add_argument(
        "--compile",
        default="auto",
        choices=("auto", "on", "off"),
        help="torch.compile the task's kernels: auto (where it pays: large batches on a CPU "
        "with a C++ compiler), on, off; sets every compile_* field of the task",
    )


def build_parser() -> argparse.ArgumentParser:
    from uavrl import __version__

    tasks = all_tasks()
    parser = argparse.ArgumentParser(prog="uavrl", description="Deep RL for UAV flight control.")
    parser.add_argument("--version", action="version", version=f"uavrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--algo", required=True, help="the task's algorithms: see below")
    common.add_argument(
        "--preset", default=None, help="algorithm preset (default: the recipe's or 'tuned')"
    )
    common.add_argument("--num-envs", type=int, default=32, help="sub-envs simulated at once")
    common.add_argument("--steps", type=int, default=None, help="total env steps (transitions)")
    common.add_argument("--seed", type=int, default=None, help="training seed, 0 <= seed < 1000000")
    common.add_argument("--out", default=None, help="run folder (default runs/<task>-<algo>-...)")
    common.add_argument(
        "--resume",
        default=None,
        help="run folder or checkpoint directory to resume from: its config, with --set/--seed "
        "applied (or --preset's); a changed config needs --allow-config-change; --steps must be "
        "above its step",
    )
    common.add_argument(
        "--allow-config-change",
        action="store_true",
        help="--resume with a --preset/--set/--seed config, or task flags/--env-set env "
        "settings, that differ from the checkpoint's",
    )
    common.add_argument(
        "--overwrite",
        action="store_true",
        help="start afresh in an --out that already holds a checkpoint (its checkpoint and "
        "progress.csv are replaced); without it such a run is refused",
    )
    common.add_argument(
        "--set", action="append", metavar="NAME=VALUE", help="override a config field"
    )
    common.add_argument(
        "--env-set",
        action="append",
        metavar="NAME=VALUE",
        help="override a task config field (recorded with the checkpoint's env kwargs)",
    )
    common.add_argument(
        "--demonstrator",
        default=None,
        metavar="BASELINE",
        help="off-policy algorithms: a baseline of the task (e.g. autoland) flies the "
        "learning_starts warm-up steps instead of random actions (its flights seed the replay "
        "buffer; it sees the true state where the task reports one) and labels every stored "
        "transition with its action (DDPG's bc_weight clones them)",
    )
    common.add_argument(
        "--demonstrator-noise",
        type=float,
        default=0.1,
        help="std of the noise on its warm-up actions",
    )
    common.add_argument("--help-config", action="store_true", help="list config fields and exit")
    common.add_argument("--device", default="cpu")
    _add_fast_path_arguments(common)
    common.add_argument("--no-progress", action="store_true")
    train = sub.add_parser("train", help="train an agent on a task")
    _add_task_parsers(
        train,
        "train",
        [t for t in tasks if t.recipes],
        common,
        cmd_train,
        lambda task: f"algorithms: {', '.join(task.recipes)}",
    )

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--policy",
        required=True,
        help="PATH | shipped:NAME | a baseline of the task; comma-separated for several",
    )
    common.add_argument("--out", default=None, help="write report.md, CSV and PNG here")
    common.add_argument(
        "--json", action="store_true", help="one JSON object on stdout (NaN/inf as null)"
    )
    common.add_argument("--device", default="cpu")
    common.add_argument(
        "--threads",
        default="auto",
        help="torch CPU threads: auto (1 on up to 2 cores and for evaluation-sized batches) or N",
    )

    ev = sub.add_parser("eval", help="run a task's evaluation protocol")
    _add_task_parsers(
        ev,
        "eval",
        [t for t in tasks if t.evaluation],
        common,
        cmd_eval,
        lambda task: f"baselines: {', '.join(task.baselines) or 'none'}",
        lambda task, p: task.evaluation_protocol().add_arguments(p),
    )

    bench = sub.add_parser("bench", help="measure throughput")
    bench.add_argument("what", help="env")
    bench.add_argument("--task", default="urban-pursuit", help=", ".join(t.name for t in tasks))
    bench.add_argument("--num-envs", type=int, default=4096)
    bench.add_argument("--seconds", type=float, default=5.0)
    bench.add_argument(
        "--json", action="store_true", help="one JSON object on stdout (NaN/inf as null)"
    )
    bench.add_argument("--out", default=None, help="also write the JSON result to this file")
    bench.add_argument("--device", default="cpu")
    _add_fast_path_arguments(bench)
    bench.add_argument(
        "--env-set",
        action="append",
        metavar="NAME=VALUE",
        help="override a task config field, e.g. compile_physics=true",
    )
    bench.set_defaults(func=cmd_bench)

    score = sub.add_parser("score", help="the 100-point attitude score of a controller")
    score.add_argument("what", help="attitude")
    score.add_argument("--controller", default="pid", help="pid | shipped:NAME | PATH")
    score.add_argument("--episodes", type=int, default=50)
    score.add_argument("--change", default=None, help="change preset (nominal, aero_error, ...)")
    score.add_argument("--out", default=None, help="folder for plots and score.json")
    score.add_argument("--json", action="store_true")
    score.add_argument(
        "--threads", default="auto", help="torch CPU threads: auto (1 for the score's batches) or N"
    )
    score.add_argument(
        "--online", action="store_true", help="adapt while flying (online meta-learning)"
    )
    score.set_defaults(func=cmd_score)

    viewed = [t for t in tasks if t.viewer]
    for name, func, help_text in (
        ("play", cmd_play, "fly a policy in the browser viewer; take over with keys"),
        ("record", cmd_record, "record episodes of a policy to a replay file"),
    ):
        common = argparse.ArgumentParser(add_help=False)
        common.add_argument(
            "--policy", default=None, help="PATH | shipped:NAME | a baseline | none"
        )
        common.add_argument("--seed", type=int, default=0 if name == "record" else None)
        if name == "play":
            common.add_argument("--port", type=int, default=8765)
            common.add_argument("--host", default="127.0.0.1")
            common.add_argument("--open", action="store_true", help="open the page in a browser")
        else:
            common.add_argument("--episodes", type=int, default=3)
            common.add_argument("--out", required=True, help="recording file to write")
        command = sub.add_parser(name, help=help_text)
        _add_task_parsers(
            command,
            name,
            viewed,
            common,
            func,
            lambda task: f"default policy: {task.play_policy or 'none'}",
        )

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
        "demo", help="evaluate each line's shipped policies and baseline (DEMO_TRAIN=1 trains)"
    )
    demo.add_argument("--out", default="runs/demo")
    demo.add_argument("--rounds", type=int, default=10, help="urban pursuit: rounds of 20")
    demo.add_argument(
        "--train-steps", type=int, default=400_000, help="DEMO_TRAIN=1: env steps per policy"
    )
    demo.add_argument("--device", default="cpu")
    demo.set_defaults(func=cmd_demo)

    from uavrl.export import add_export_parser  # onnx is imported only when export runs

    add_export_parser(sub)

    from uavrl.scale.reproduce import add_reproduce_parser  # ray is imported only on use
    from uavrl.scale.sweep import add_sweep_parser

    add_reproduce_parser(sub)
    add_sweep_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    for item in argv:  # argparse turns "--flag=--" into an empty list that skips its type
        if item.startswith("--") and item.endswith("=--"):
            parser.exit(2, f"uavrl: error: argument {item[:-3]}: expected a value, got '--'\n")
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except ValueError as exc:
        # UsageError from this module, and invalid values caught at a boundary deeper down
        # (configs, files, options, policy specs).
        parser.exit(2, f"uavrl: error: {exc}\n")
    except MemoryError:
        parser.exit(2, "uavrl: error: out of memory; try a smaller --num-envs or network\n")
    except RuntimeError as exc:  # torch's allocators raise RuntimeError, not MemoryError
        text = str(exc)
        if "can't allocate memory" not in text and "out of memory" not in text.lower():
            raise
        tried = text[text.find("you tried") :].split(".")[0] if "you tried" in text else ""
        parser.exit(
            2,
            f"uavrl: error: out of memory{': ' + tried if tried else ''}; try a smaller "
            "--num-envs or smaller network sizes (--set ..._hidden)\n",
        )
    except KeyboardInterrupt:
        if args.command == "train":  # checkpoints are written atomically
            print("\ninterrupted; the last checkpoint (if any) is intact", file=sys.stderr)
        elif args.command != "record":  # record has said what its file holds
            print("\ninterrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
