"""``uavrl reproduce LINE|all``: a research line's shipped recipe over K seeds, its evaluation
protocol on each, one report with the mean and a 95 % confidence interval across seeds beside
the line's current table and published figures.

A *trial* is one seed of one line: train the line's recipe (the task's
:attr:`~uavrl.tasks.registry.TaskSpec.reproduce`) with that training
seed (``--budget-steps`` scales the run down), then run the task's evaluation protocol
(:meth:`uavrl.tasks.registry.TaskSpec.evaluation_protocol`, its default flags or
``--eval-args``) on the final checkpoint. With ``--eval-only`` nothing is trained: the line's
shipped policy (one checkpoint) is flown by the protocol K times, replicate ``k`` on the
protocol's own evaluation seeds shifted by ``k * EVAL_REPLICATE_STRIDE`` (replicate 0 is the
protocol exactly as ``uavrl eval`` runs it, so it reproduces the current table; the interval
is then over evaluation scenes, not training seeds).

Each trial writes ``OUT/trials/<id>/result.json`` atomically (a temporary file renamed into
place) when it has finished; the id holds the line, mode, seed and a hash of every setting
that changes the numbers. ``reproduce`` started again with the same ``--out`` skips every
trial whose ``result.json`` is there and runs only the rest; a trial interrupted mid-training
continues from the last checkpoint its run folder holds (``resumed_from_step`` in its
result). A trial that fails is reported with its error in the report and in
``OUT/trials/<id>/error.json``; the others go on, and the next run retries it.

Trials run on a backend (:mod:`uavrl.scale.backends`): a local process pool (default) or Ray.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import json
import math
import os
import shlex
import shutil
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavrl.scale.backends import BACKENDS, Resources, default_gpus_per_trial, make_backend
from uavrl.scale.stats import mean_ci
from uavrl.tasks.registry import ReproduceRecipe

MAX_SEEDS = 100
MAX_EVAL_REPLICATES = 10
EVAL_REPLICATE_STRIDE = 10_000
"""Evaluation replicate ``k`` adds ``k * EVAL_REPLICATE_STRIDE`` to every evaluation seed of
the protocol (a protocol's seeds span less than this, so replicates never share a scene and
stay inside the protocol's own block of :func:`uavrl.core.seeding.evaluation_seed`)."""
FIRST_TRAINING_SEED = 1
"""Training seeds are 1..K (the shipped policies were trained with seed 1)."""


# ---------------------------------------------------------------------- inputs
def line_names() -> list[str]:
    """Lines ``reproduce`` offers (the tasks whose spec has a ``reproduce`` recipe), in the
    order of the research lines."""
    from uavrl.tasks.registry import all_tasks

    return [spec.name for spec in all_tasks() if spec.reproduce is not None]


def line_recipe(name: str) -> ReproduceRecipe:
    """The reproduce recipe of line ``name`` (a task name)."""
    from uavrl.tasks.registry import get_task

    try:
        recipe = get_task(name).reproduce
    except ValueError:
        recipe = None
    if recipe is None:
        raise ValueError(f"unknown line {name!r}; known: {', '.join(line_names())}, all")
    return recipe


def resolve_lines(name: str, eval_only: bool) -> tuple[list[str], list[str]]:
    """``(lines to run, notes)`` for ``LINE`` or ``all``; ``ValueError`` for an unknown line
    or, with ``--eval-only``, a line without a shipped policy (``all`` skips it, with a
    note)."""
    known = line_names()
    if name == "all":
        chosen = known
    elif name in known:
        chosen = [name]
    else:
        raise ValueError(f"unknown line {name!r}; known: {', '.join(known)}, all")
    notes = []
    if eval_only:
        missing = [n for n in chosen if line_recipe(n).shipped is None]
        if missing and name != "all":
            raise ValueError(
                f"--eval-only: line {name!r} ships no trained policy yet; run it without "
                "--eval-only to train its recipe"
            )
        for n in missing:
            notes.append(f"{n}: skipped (--eval-only and no shipped policy)")
        chosen = [n for n in chosen if n not in missing]
    return chosen, notes


@dataclass(frozen=True)
class ReproduceOptions:
    """Everything a ``reproduce`` run is asked to do (one object, validated once)."""

    line: str
    seeds: int = 5
    eval_only: bool = False
    budget_steps: int | None = None
    num_envs: int | None = None
    eval_args: str = ""
    sets: tuple[str, ...] = ()
    out: str = "runs/reproduce"
    backend: str = "local"
    cpus: int | None = None
    cpus_per_trial: int = 1
    gpus_per_trial: float | None = None
    address: str | None = None
    device: str = "cpu"
    progress: bool = True

    def validate(self) -> ReproduceOptions:
        limit = MAX_EVAL_REPLICATES if self.eval_only else MAX_SEEDS
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int):
            raise ValueError(f"--seeds must be an integer, got {self.seeds!r}")
        if not 1 <= self.seeds <= limit:
            what = "evaluation replicates" if self.eval_only else "training seeds"
            raise ValueError(f"--seeds must be in [1, {limit}] ({what}), got {self.seeds}")
        if self.budget_steps is not None:
            if self.eval_only:
                raise ValueError("--budget-steps scales training; --eval-only trains nothing")
            if self.budget_steps < 1:
                raise ValueError(f"--budget-steps must be >= 1, got {self.budget_steps}")
        if self.num_envs is not None and not 1 <= self.num_envs <= 1 << 20:
            raise ValueError(f"--num-envs must be in [1, {1 << 20}], got {self.num_envs}")
        if self.sets and self.eval_only:
            raise ValueError("--set changes the training config; --eval-only trains nothing")
        if self.backend not in BACKENDS:
            raise ValueError(f"unknown --backend {self.backend!r}; known: {', '.join(BACKENDS)}")
        if not str(self.out).strip():
            raise ValueError("--out is empty; give a folder")
        if self.address is not None and self.backend != "ray":
            raise ValueError("--address joins a Ray cluster; use it with --backend ray")
        Resources(self.cpus or os.cpu_count() or 1, self.cpus_per_trial,
                  self.gpus_per_trial or 0.0).validate()  # fmt: skip
        return self


def _protocol_config(task_name: str, eval_args: str, device: str) -> Any:
    """The task's protocol config from its flags in ``eval_args`` (the defaults of ``uavrl
    eval TASK`` where absent); ``ValueError`` naming ``--eval-args``."""
    from uavrl.tasks.registry import get_task

    protocol = get_task(task_name).evaluation_protocol()
    parser = argparse.ArgumentParser(prog=f"--eval-args ({task_name})", add_help=False)
    protocol.add_arguments(parser)
    try:
        words = shlex.split(eval_args)
    except ValueError as exc:
        raise ValueError(f"--eval-args {eval_args!r}: {exc}") from None
    try:
        namespace, unknown = parser.parse_known_args(words)
    except SystemExit:
        raise ValueError(
            f"--eval-args {eval_args!r}: not flags of uavrl eval {task_name}"
        ) from None
    if unknown:
        raise ValueError(
            f"--eval-args: {' '.join(unknown)} is not a flag of uavrl eval {task_name}"
        )
    namespace.device = device
    try:
        return protocol.config_from_args(namespace)
    except (ValueError, TypeError, OverflowError) as exc:
        raise ValueError(f"--eval-args: {exc}") from None


def _train_config(name: str, seed: int, steps: int, sets: tuple[str, ...]) -> Any:
    """The recipe's config with the line's overrides, ``--set`` values, ``seed`` and ``steps``."""
    from uavrl.algos import ALGORITHMS
    from uavrl.core.config import parse_field_value
    from uavrl.tasks.registry import get_task

    line = line_recipe(name)
    recipe = get_task(name).recipes[line.recipe]
    config = ALGORITHMS[recipe.algorithm].make_config(recipe.preset)
    overrides: dict[str, Any] = dict(line.config_overrides)
    for item in sets:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}")
        if key not in {f.name for f in dataclasses.fields(config)}:
            raise ValueError(f"--set: {recipe.algorithm} has no config field {key!r}")
        try:
            overrides[key] = parse_field_value(type(config), key, raw.strip())
        except ValueError as exc:
            raise ValueError(f"--set: {exc}") from None
    overrides.update(seed=seed, steps=steps)
    try:
        return dataclasses.replace(config, **overrides)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--set: {exc}") from None


def _env_kwargs(name: str) -> dict[str, Any]:
    from uavrl.tasks.registry import get_task

    line = line_recipe(name)
    task = get_task(name)
    return {**task.recipes[line.recipe].env_kwargs, **line.env_kwargs}


# ---------------------------------------------------------------------- trials
def build_specs(options: ReproduceOptions, lines: list[str]) -> list[dict[str, Any]]:
    """One JSON-ready trial spec per line and seed (validated here, before any work)."""
    out = Path(options.out).resolve()
    specs = []
    for name in lines:
        line = line_recipe(name)
        _protocol_config(name, options.eval_args, options.device)  # bad flags: now
        steps = options.budget_steps or line.steps
        if not options.eval_only:
            _train_config(name, FIRST_TRAINING_SEED, steps, options.sets)
        for k in range(options.seeds):
            seed = k if options.eval_only else FIRST_TRAINING_SEED + k
            settings = {
                "line": name,
                "mode": "eval" if options.eval_only else "train",
                "seed": seed,
                "steps": None if options.eval_only else steps,
                "num_envs": options.num_envs or line.num_envs,
                "eval_args": options.eval_args,
                "sets": list(options.sets),
                "device": options.device,
                "policy": line.shipped if options.eval_only else None,
            }
            digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()
            trial_id = f"{name}-{settings['mode']}-s{seed}-{digest[:8]}"
            specs.append({**settings, "id": trial_id, "dir": str(out / "trials" / trial_id)})
    return specs


def result_path(spec: Mapping[str, Any]) -> Path:
    return Path(spec["dir"]) / "result.json"


def write_json_atomic(path: Path, payload: Any) -> None:
    """``payload`` as strict JSON (NaN/inf as null) at ``path``, via a temporary file renamed
    into place: a reader sees the old file or the whole new one, never a part."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(_finite(payload), allow_nan=False, indent=1) + "\n", "utf-8")
    os.replace(tmp, path)


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def flatten_numbers(payload: Any, prefix: str = "") -> dict[str, float]:
    """Every number (not bool) in nested dicts as ``{"a/b/c": value}``; lists are left out."""
    out: dict[str, float] = {}
    if isinstance(payload, Mapping):
        for key, value in payload.items():
            out.update(flatten_numbers(value, f"{prefix}{key}/"))
    elif isinstance(payload, int | float) and not isinstance(payload, bool):
        out[prefix[:-1]] = float(payload)
    elif payload is None and prefix:
        out[prefix[:-1]] = math.nan
    return out


@contextlib.contextmanager
def shifted_evaluation_seeds(protocol: Any, offset: int) -> Iterator[None]:
    """While open, the protocol's module draws its evaluation seeds ``offset`` higher
    (replicate ``k`` of ``--eval-only``). Offset 0 changes nothing."""
    module = sys.modules[type(protocol).__module__]
    original = getattr(module, "evaluation_seed", None)
    if offset == 0 or original is None:
        yield
        return
    module.evaluation_seed = lambda name, index: original(name, index) + offset
    try:
        yield
    finally:
        module.evaluation_seed = original


def _resumable_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    """``(checkpoint, its step)`` of the checkpoint an interrupted attempt of a trial left in
    ``run_dir`` (the trainer checkpoints every ``checkpoint_every`` steps and when interrupted;
    at ``steps`` or beyond, the attempt was cut during its evaluation); None: start the trial
    from scratch (the partial folder is removed)."""
    from uavrl.algos.checkpoint import (
        TRAIN_STATE_FILE,
        load_checkpoint_metadata,
        recover_checkpoint,
    )
    from uavrl.algos.training import CHECKPOINT_DIR

    checkpoint = run_dir / CHECKPOINT_DIR
    if run_dir.is_dir():
        recover_checkpoint(checkpoint)
        try:
            step = int(load_checkpoint_metadata(checkpoint)["step"])
            if (checkpoint / TRAIN_STATE_FILE).is_file() and step > 0:
                return checkpoint, step
        except Exception:  # noqa: BLE001 - no checkpoint, or one cut short: start again
            pass
        shutil.rmtree(run_dir)
    return None


def _train_trial(
    spec: Mapping[str, Any], line: ReproduceRecipe, task: Any, run_dir: Path
) -> dict[str, Any]:
    """Train the line's recipe for one trial into ``run_dir``, continuing an interrupted
    attempt from its checkpoint; returns the trial's training facts."""
    from uavrl.algos import ALGORITHMS

    recipe = task.recipes[line.recipe]
    train_config = _train_config(task.name, spec["seed"], spec["steps"], tuple(spec["sets"]))
    env_kwargs = _env_kwargs(task.name)
    resume, resumed_from = _resumable_checkpoint(run_dir) or (None, None)
    if resumed_from is not None and resumed_from >= spec["steps"]:  # trained, not evaluated
        return {"env_steps": resumed_from, "train_wall_s": None, "checkpoint": str(resume),
                "resumed_from_step": resumed_from}  # fmt: skip
    env = task.make_env(num_envs=spec["num_envs"], device=spec["device"], **env_kwargs)
    extra = {}
    if line.demonstrator is not None:
        from uavrl.algos.off_policy import Demonstrator
        from uavrl.eval.policies import resolve_policy

        guide = resolve_policy(line.demonstrator, task.name, spec["device"], env_kwargs=env_kwargs)
        extra["demonstrator"] = Demonstrator(guide.policy, line.demonstrator_noise)
    result = ALGORITHMS[recipe.algorithm].train(
        env,
        train_config,
        out_dir=run_dir,
        progress=False,
        resume_from=resume,
        env_id=task.env_id,
        env_kwargs=env_kwargs,
        **extra,
    )
    return {
        "env_steps": result.env_steps,
        "train_wall_s": result.wall_time_s,
        "checkpoint": str(result.checkpoint),
        "resumed_from_step": resumed_from,
    }


def _where() -> dict[str, Any]:
    """Where this trial ran: the host, and the Ray node id under the Ray backend."""
    import socket

    node = None
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        node = ray.get_runtime_context().get_node_id()
    return {"host": socket.gethostname(), "ray_node_id": node}


def run_trial(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one trial (in a worker): train (or take the shipped policy), evaluate, write
    ``result.json`` atomically; returns the result. Already finished: returns the file."""
    done = result_path(spec)
    if done.is_file():
        return json.loads(done.read_text("utf-8"))
    from uavrl.eval.policies import resolve_policy
    from uavrl.tasks.registry import get_task

    start = time.perf_counter()
    line = line_recipe(spec["line"])
    task = get_task(spec["line"])
    trial_dir = Path(spec["dir"])
    trial_dir.mkdir(parents=True, exist_ok=True)
    (trial_dir / "error.json").unlink(missing_ok=True)
    if spec.get("fail"):  # tests: a trial that fails before any work
        raise RuntimeError(str(spec["fail"]))
    protocol = task.evaluation_protocol()
    config = _protocol_config(task.name, spec["eval_args"], spec["device"])
    train_info: dict[str, Any] = {}
    if spec["mode"] == "train":
        train_info = _train_trial(spec, line, task, trial_dir / "run")
        policy_spec = train_info["checkpoint"]
        offset = 0
    else:
        policy_spec = f"shipped:{spec['policy']}"
        offset = spec["seed"] * EVAL_REPLICATE_STRIDE
    resolved = resolve_policy(policy_spec, task.name, spec["device"])
    with shifted_evaluation_seeds(protocol, offset):
        results = protocol.evaluate(resolved, config, False)
    payload = protocol.to_json(results, config)
    method = payload["methods"][resolved.label]
    out = {
        "id": spec["id"],
        "status": "ok",
        "spec": {k: v for k, v in spec.items() if k != "fail"},
        "metrics": flatten_numbers(method),
        "protocol_json": method,
        "eval_seed_offset": offset,
        **train_info,
        **_where(),
        "wall_s": time.perf_counter() - start,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    write_json_atomic(done, out)
    return out


# ---------------------------------------------------------------------- the run
def reproduce(options: ReproduceOptions, specs_hook=None) -> dict[str, Any]:
    """Run every trial of ``options`` not finished yet, then write the report.

    Returns ``{"report": path, "ran": [ids], "skipped": [ids], "failed": {id: error},
    "summary": {...}}``. ``specs_hook(specs) -> specs`` lets a test alter the specs."""
    options.validate()
    lines, notes = resolve_lines(options.line, options.eval_only)
    specs = build_specs(options, lines)
    if specs_hook is not None:
        specs = specs_hook(specs)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    probe = out / f".uavrl-write-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"--out {options.out!r} cannot be written: {exc.strerror}") from None
    finished = {s["id"]: json.loads(result_path(s).read_text("utf-8")) for s in specs
                if result_path(s).is_file()}  # fmt: skip
    todo = [s for s in specs if s["id"] not in finished]
    cpus = options.cpus or os.cpu_count() or 1
    gpus = options.gpus_per_trial
    if gpus is None:
        parallel = max(1, cpus // options.cpus_per_trial)
        gpus = default_gpus_per_trial(parallel) if options.device.startswith("cuda") else 0.0
    resources = Resources(cpus, options.cpus_per_trial, gpus).validate()
    ran: dict[str, dict] = {}
    if todo:
        backend = make_backend(options.backend, resources, options.address)
        try:
            if options.progress:
                print(
                    f"reproduce {', '.join(lines)}: {len(todo)} trial(s) to run, "
                    f"{len(finished)} finished before; {backend.describe()}",
                    flush=True,
                )

            def report_one(result: dict) -> None:
                if result.get("status") != "ok":
                    spec = next(s for s in todo if s["id"] == result["id"])
                    write_json_atomic(Path(spec["dir"]) / "error.json", result)
                if options.progress:
                    state = "ok" if result.get("status") == "ok" else f"FAILED: {result['error']}"
                    print(f"  {result['id']}: {state}", flush=True)

            ran = backend.run(run_trial, todo, report_one)
        finally:
            backend.close()
    results = {**finished, **ran}
    failed = {i: r.get("error", "?") for i, r in results.items() if r.get("status") != "ok"}
    summary = summarize(options, lines, specs, results)
    report = write_report(options, lines, summary, failed, notes)
    return {
        "report": str(report),
        "ran": sorted(ran),
        "skipped": sorted(finished),
        "failed": failed,
        "summary": summary,
    }


def summarize(
    options: ReproduceOptions, lines: list[str], specs: list[dict], results: dict[str, dict]
) -> dict[str, Any]:
    """Per line: every metric's mean and 95 % t-interval over its finished trials; the
    headline metrics beside the current table's and the published numbers."""
    out: dict[str, Any] = {}
    for name in lines:
        line = line_recipe(name)
        ok = [results[s["id"]] for s in specs if s["line"] == name
              and results.get(s["id"], {}).get("status") == "ok"]  # fmt: skip
        keys = sorted({k for r in ok for k in r["metrics"]})
        metrics = {k: mean_ci([r["metrics"].get(k, math.nan) for r in ok]) for k in keys}
        headline = []
        for h in line.headline:
            stats = mean_ci([r["metrics"].get(h.key, math.nan) * h.scale for r in ok])
            headline.append({"key": h.key, "label": h.label, "scale": h.scale,
                             "current": h.current, "published": h.published,
                             "values": [r["metrics"].get(h.key, math.nan) * h.scale for r in ok],
                             **stats})  # fmt: skip
        out[name] = {
            "task": name,
            "recipe": line.recipe,
            "mode": "eval-only" if options.eval_only else "train",
            "policy": f"shipped:{line.shipped}" if options.eval_only else None,
            "trials": [s["id"] for s in specs if s["line"] == name],
            "finished": [r["id"] for r in ok],
            "seeds": [r["spec"]["seed"] for r in ok],
            "steps": None if options.eval_only else (options.budget_steps or line.steps),
            "headline": headline,
            "metrics": metrics,
        }
    return out


def write_report(
    options: ReproduceOptions,
    lines: list[str],
    summary: dict[str, Any],
    failed: dict[str, str],
    notes: list[str],
) -> Path:
    """``report.md``, ``summary.csv``, ``summary.json`` and ``LINE.png`` in ``--out``."""
    out = Path(options.out)
    kind = (
        "evaluation replicates of the shipped policy (replicate k: the protocol's evaluation "
        f"seeds + k x {EVAL_REPLICATE_STRIDE}; replicate 0 = `uavrl eval` exactly)"
        if options.eval_only
        else "training seeds (each trained, then evaluated on the protocol's fixed seeds)"
    )
    md = [
        "# uavrl reproduce",
        "",
        f"Seeds: {options.seeds} {kind}. Mean and 95 % confidence interval across them: "
        "Student-t interval, mean +/- t(0.975, n-1) s / sqrt(n) with the sample standard "
        "deviation s (undefined for n = 1).",
        "",
    ]
    if options.eval_args:
        md += [f"Protocol flags: `{options.eval_args}`.", ""]
    rows = []
    for name in lines:
        s = summary[name]
        line = line_recipe(name)
        steps = "" if s["steps"] is None else f", {s['steps']:,} env steps per seed"
        md += [
            f"## {name}",
            "",
            f"Recipe `{line.recipe}` ({s['mode']}{steps}); shipped command: `{line.command}`.",
            f"Finished trials: {len(s['finished'])} of {len(s['trials'])} (seeds {s['seeds']}).",
            "",
            "| metric | mean | 95 % CI | n | current table | published |",
            "|---|---|---|---|---|---|",
        ]
        for h in s["headline"]:
            ci = "-" if math.isnan(h["half_width"]) else f"{h['ci_low']:.2f} - {h['ci_high']:.2f}"
            mean = "-" if math.isnan(h["mean"]) else f"{h['mean']:.2f}"
            cur = "-" if h["current"] is None else f"{h['current']:g}"
            pub = "-" if h["published"] is None else f"{h['published']:g}"
            md.append(f"| {h['label']} | {mean} | {ci} | {h['n']} | {cur} | {pub} |")
        md += ["", f"Current table: {line.source}. {line.note}".strip(), ""]
        if s["finished"]:
            md += [f"![{name}]({name}.png)", ""]
            _plot_line(name, s, out / f"{name}.png")
        for key, stats in s["metrics"].items():
            rows.append({"line": name, "metric": key, "headline": False, **stats})
        for h in s["headline"]:
            rows.append({"line": name, "metric": h["key"], "headline": True, "label": h["label"],
                         "scale": h["scale"], "current": h["current"],
                         "published": h["published"],
                         **{k: h[k] for k in ("n", "mean", "std", "ci_low", "ci_high",
                                              "half_width")}})  # fmt: skip
    if failed:
        md += ["## Failed trials", "", "Rerun the same command to retry them.", ""]
        md += [f"- `{i}`: {error}" for i, error in sorted(failed.items())]
        md.append("")
    if notes:
        md += ["## Notes", "", *(f"- {n}" for n in notes), ""]
    report = out / "report.md"
    report.write_text("\n".join(md), "utf-8")
    fields = ["line", "metric", "headline", "label", "scale", "n", "mean", "std", "ci_low",
              "ci_high", "half_width", "current", "published"]  # fmt: skip
    with open(out / "summary.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k, "") for k in fields})
    write_json_atomic(
        out / "summary.json",
        {
            "seeds": options.seeds,
            "eval_only": options.eval_only,
            "interval": "student-t 95 %",
            "lines": summary,
            "failed": failed,
            "notes": notes,
        },  # fmt: skip
    )
    return report


def _plot_line(name: str, s: dict[str, Any], path: Path) -> None:
    """Headline metrics: each seed's value (dots), mean and 95 % CI (bar), current (x) and
    published (diamond) numbers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    heads = s["headline"]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(heads)), 3.2))
    for i, h in enumerate(heads):
        values = [v for v in h["values"] if v is not None and math.isfinite(v)]
        ax.plot([i] * len(values), values, "o", color="0.6", ms=4, zorder=1)
        if not math.isnan(h["mean"]):
            err = 0.0 if math.isnan(h["half_width"]) else h["half_width"]
            ax.errorbar(i, h["mean"], yerr=err, fmt="s", color="C0", capsize=4, zorder=2,
                        label="mean, 95 % CI" if i == 0 else None)  # fmt: skip
        if h["current"] is not None:
            ax.plot(i + 0.15, h["current"], "x", color="C2", ms=7,
                    label="current table" if i == 0 else None)  # fmt: skip
        if h["published"] is not None:
            ax.plot(i + 0.3, h["published"], "D", color="C3", ms=5,
                    label="published" if not any(x["published"] is not None
                                                 for x in heads[:i]) else None)  # fmt: skip
    ax.set_xticks(range(len(heads)), [h["label"] for h in heads], rotation=25, ha="right",
                  fontsize=7)  # fmt: skip
    ax.set_title(f"{name}: {len(s['finished'])} seed(s), {s['mode']}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------- CLI
def add_reproduce_parser(subparsers) -> argparse.ArgumentParser:
    """``uavrl reproduce LINE|all ...`` under ``subparsers`` (``func=cmd_reproduce``)."""
    p = subparsers.add_parser(
        "reproduce",
        help="a line's recipe over K seeds with its protocol: mean and 95 %% CI per number",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("line", help=f"{', '.join(line_names())} or all")
    p.add_argument(
        "--seeds", type=int, default=5, help="training seeds 1..K (eval-only: replicates)"
    )
    p.add_argument(
        "--eval-only", action="store_true", help="evaluate the shipped policy, no training"
    )
    p.add_argument("--budget-steps", type=int, default=None, help="env steps per training trial")
    p.add_argument(
        "--num-envs", type=int, default=None, help="sub-envs per trial (default: the recipe's)"
    )
    p.add_argument("--eval-args", default="", help="flags of `uavrl eval TASK`, e.g. '--rounds 2'")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a training config field")  # fmt: skip
    p.add_argument("--out", default="runs/reproduce", help="report and trials/ (resumable)")
    p.add_argument("--backend", default="local", choices=BACKENDS, help="local process pool or ray")
    p.add_argument("--cpus", type=int, default=None, help="CPUs to use (default: all)")
    p.add_argument("--cpus-per-trial", type=int, default=1, help="CPUs (torch threads) per trial")
    p.add_argument(
        "--gpus-per-trial",
        type=float,
        default=None,
        help="GPU share per trial (default: 1/parallel trials with --device cuda)",
    )
    p.add_argument("--address", default=None, help="ray: auto or HOST:PORT of a cluster head")
    p.add_argument("--device", default="cpu", help="torch device of each trial")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_reproduce)
    return p


def options_from_args(args: argparse.Namespace) -> ReproduceOptions:
    return ReproduceOptions(
        line=args.line,
        seeds=args.seeds,
        eval_only=args.eval_only,
        budget_steps=args.budget_steps,
        num_envs=args.num_envs,
        eval_args=args.eval_args,
        sets=tuple(args.set or ()),
        out=args.out,
        backend=args.backend,
        cpus=args.cpus,
        cpus_per_trial=args.cpus_per_trial,
        gpus_per_trial=args.gpus_per_trial,
        address=args.address,
        device=args.device,
        progress=not args.json,
    ).validate()


def cmd_reproduce(args: argparse.Namespace) -> int:
    """The ``reproduce`` command: 0 when every trial finished, 1 when some failed."""
    from uavrl.core.env import resolve_device

    options = options_from_args(args)
    try:
        resolve_device(options.device)
    except ValueError as exc:
        raise ValueError(f"--device: {exc}") from None
    outcome = reproduce(options)
    if args.json:
        print(json.dumps(_finite(outcome), allow_nan=False))
    else:
        print(Path(outcome["report"]).read_text("utf-8"))
        print(f"report, CSV, JSON and PNG: {Path(outcome['report']).parent}/")
    return 1 if outcome["failed"] else 0
