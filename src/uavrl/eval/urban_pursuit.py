"""The urban-pursuit protocol: successes per 20 trials against obstacle density.

For each density, ``rounds x trials`` episodes (10 x 20 in the line) run as one batch on a
fixed evaluation seed (disjoint from training seeds, see :mod:`uavrl.core.seeding`); every row
runs exactly one episode. Per density the table gives, over rounds, the maximum, mean, median
and minimum number of successes per ``trials`` - the layout of the line's Tables 3 and 4 -
plus the collision rate and the mean time to target.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from uavrl.core.jsonio import write_json
from uavrl.core.policy import Policy, reset_state
from uavrl.core.progress import progress_bar
from uavrl.core.seeding import evaluation_seed
from uavrl.tasks.urban_pursuit import UrbanPursuitEnv

DEFAULT_DENSITIES = (0, 20, 40, 60, 80, 100)

#: The line's published training speeds (Unity ML-Agents, steps per second), Table 1.
PUBLISHED_TRAINING_SPEED = {"DDPG": 96.5, "PPO": 332.9, "SAC": 35.4}

#: The line's published successes per 20 (mean over 10 rounds), IEEE Access 2024, Tables 3-4.
PUBLISHED_MEAN = {
    "sensing DDPG (paper)": {20: 16.6, 40: 15.2, 60: 9.9, 80: 8.6, 100: 7.3},
    "linear DDPG (paper)": {20: 14.0, 40: 8.6, 60: 5.5, 80: 2.7, 100: 1.6},
}


@dataclass(frozen=True)
class PursuitEvalConfig:
    """Settings of the urban-pursuit protocol."""

    densities: tuple[int, ...] = DEFAULT_DENSITIES
    """Obstacle densities to evaluate (percent, 0-100)."""
    rounds: int = 10
    """Rounds per density."""
    trials: int = 20
    """Trials per round; results are successes per this many trials."""
    device: str = "cpu"
    """Torch device of the evaluation envs."""
    simulated_operator: bool = False
    """``uavrl eval``: also evaluate each sensing policy with the simulated operator blended
    in (:mod:`uavrl.eval.hitl`), as an extra row."""

    def validate(self) -> PursuitEvalConfig:
        if not self.densities:
            raise ValueError("densities must not be empty")
        for d in self.densities:
            check_density(d)
        if self.rounds < 1 or self.trials < 1:
            raise ValueError(f"rounds and trials must be >= 1, got {self.rounds}, {self.trials}")
        return self


@dataclass
class DensityResult:
    """Outcome of one method at one density."""

    density: int
    successes_per_round: list[int]
    collision_rate: float
    mean_time_to_target_s: float
    mean_path_length_m: float
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def summary(self) -> dict[str, float]:
        values = sorted(self.successes_per_round)
        n = len(values)
        median = values[n // 2] if n % 2 else 0.5 * (values[n // 2 - 1] + values[n // 2])
        return {
            "max": float(values[-1]),
            "mean": sum(values) / n,
            "median": float(median),
            "min": float(values[0]),
        }


def run_episodes(
    policy: Policy,
    env: UrbanPursuitEnv,
    seed: int,
    density: float,
    progress: Any = None,
) -> dict[str, torch.Tensor]:
    """Run exactly one episode in every row of ``env``; return each row's episode metrics.

    Returns a dict of ``(num_envs,)`` tensors: ``success``, ``collision``, ``too_far``,
    ``time_to_target``, ``path_length``, ``return``, ``length``. ``progress``: a progress bar
    (:func:`uavrl.core.progress.progress_bar`) advanced by one per finished episode, or None.
    """
    obs, _ = env.reset(seed=seed, options={"density": density})
    state = policy.initial_state(env.num_envs)
    finished = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)
    results: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        while not bool(finished.all()):
            action, state = policy.act(obs, state)
            obs, _, terminated, truncated, info = env.step(action.clamp(-1.0, 1.0))
            done = terminated | truncated
            if "episode" in info:
                first = done & ~finished
                for key, value in info["episode"].items():
                    store = results.setdefault(
                        key, torch.full_like(value, math.nan, dtype=torch.float32)
                    )
                    store[first] = value[first].float()
                finished |= done
                if progress is not None:
                    progress.update(int(first.sum()))
            state = reset_state(policy, state, done)
    return results


def evaluate_density_sweep(
    policy: Policy,
    env_kwargs: dict[str, Any],
    config: PursuitEvalConfig,
    label: str = "policy",
    progress: bool = True,
) -> list[DensityResult]:
    """Run the protocol for one policy; ``env_kwargs`` must match what it was trained on."""
    config.validate()
    env = UrbanPursuitEnv(
        num_envs=config.rounds * config.trials, device=config.device, **env_kwargs
    )
    total = len(config.densities) * config.rounds * config.trials
    bar = progress_bar(
        total=total, desc=f"eval {label}", unit="ep", disable=not progress, leave=False
    )
    out = []
    for density in config.densities:
        # Seeded by the density itself, so a density's scenes do not depend on which other
        # densities are evaluated alongside it.
        seed = evaluation_seed("urban-pursuit", int(round(density)))
        metrics = run_episodes(policy, env, seed, density, bar)
        success = metrics["success"].view(config.rounds, config.trials)
        reached = metrics["success"] > 0.5
        times = metrics["time_to_target"][reached]
        out.append(
            DensityResult(
                density=int(density),
                successes_per_round=[int(s) for s in success.sum(dim=1).round().tolist()],
                collision_rate=float(metrics["collision"].mean()),
                mean_time_to_target_s=float(times.mean()) if times.numel() else math.nan,
                mean_path_length_m=float(metrics["path_length"].mean()),
            )
        )
    bar.close()
    return out


# ---------------------------------------------------------------------- reports
def results_to_json(results: dict[str, list[DensityResult]]) -> dict[str, Any]:
    """``{"methods": {label: {"success_per_20": {density: summary}, ...}}}``."""
    methods = {}
    for label, rows in results.items():
        methods[label] = {
            "success_per_20": {str(r.density): r.summary for r in rows},
            "successes_per_round": {str(r.density): r.successes_per_round for r in rows},
            "collision_rate": {str(r.density): r.collision_rate for r in rows},
            "mean_time_to_target_s": {str(r.density): r.mean_time_to_target_s for r in rows},
        }
    return {"methods": methods}


def markdown_table(results: dict[str, list[DensityResult]], trials: int) -> str:
    """Mean (min-max) successes per ``trials`` by density, one row per method."""
    densities = sorted({r.density for rows in results.values() for r in rows})
    head = "| method | " + " | ".join(f"{d} %" for d in densities) + " |"
    lines = [head, "|---" * (len(densities) + 1) + "|"]
    for label, rows in results.items():
        by_density = {r.density: r.summary for r in rows}
        cells = []
        for d in densities:
            s = by_density.get(d)
            cells.append("-" if s is None else f"{s['mean']:.1f} ({s['min']:.0f}-{s['max']:.0f})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if trials == 20:
        for label, published in PUBLISHED_MEAN.items():
            cells = [f"{published[d]:.1f}" if d in published else "-" for d in densities]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_report(
    results: dict[str, list[DensityResult]],
    out_dir: str | Path,
    trials: int,
    notes: str = "",
    learning_curves: dict[str, Path] | None = None,
) -> Path:
    """Also a training-speed table when ``learning_curves`` name runs with ``progress.csv``."""
    """Write ``report.md``, ``results.csv``, ``results.json`` and ``success_vs_density.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(
            ["method", "density", "max", "mean", "median", "min", "collision_rate",
             "mean_time_to_target_s", "mean_path_length_m", "successes_per_round"]
        )  # fmt: skip
        for label, rows in results.items():
            for r in rows:
                s = r.summary
                writer.writerow(
                    [label, r.density, s["max"], s["mean"], s["median"], s["min"],
                     f"{r.collision_rate:.4f}", f"{r.mean_time_to_target_s:.3f}",
                     f"{r.mean_path_length_m:.2f}", " ".join(map(str, r.successes_per_round))]
                )  # fmt: skip
    write_json(out / "results.json", results_to_json(results))
    plot_success_vs_density(results, out / "success_vs_density.png", trials)
    figures = ["![success vs density](success_vs_density.png)"]
    if learning_curves:
        plot_learning_curves(learning_curves, out / "learning_curves.png")
        figures.append("![learning curves](learning_curves.png)")
        figures += ["", training_speed_table(learning_curves)]
    report = [
        f"# Urban pursuit: successes per {trials} trials vs obstacle density",
        "",
        "Mean over rounds, (min-max) in brackets. Evaluation seeds are disjoint from training.",
        "",
        markdown_table(results, trials),
        "",
        *figures,
        "",
        notes,
    ]
    (out / "report.md").write_text("\n".join(report) + "\n")
    return out / "report.md"


def training_speed_table(curves: dict[str, Path]) -> str:
    """Env steps per second of each training run (last ``progress.csv`` row) beside the line's."""
    lines = [
        "Training speed (env steps per second over the whole run, this machine):",
        "",
        "| run | env steps | wall time (s) | env steps/s |",
        "|---|---|---|---|",
    ]
    for label, csv_path in curves.items():
        if not Path(csv_path).exists():
            continue
        with open(csv_path) as fh:
            rows = list(csv.DictReader(fh))
        if rows:
            last = rows[-1]
            lines.append(
                f"| {label} | {int(float(last['step'])):,} | {float(last['wall_time_s']):.0f} "
                f"| {float(last['env_steps_per_s']):,.0f} |"
            )
    for algo, speed in PUBLISHED_TRAINING_SPEED.items():
        lines.append(f"| {algo} (paper, Unity ML-Agents) | - | - | {speed} |")
    return "\n".join(lines)


def plot_success_vs_density(
    results: dict[str, list[DensityResult]], path: Path, trials: int
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    densities = sorted({r.density for rows in results.values() for r in rows})
    series = {
        label: {r.density: r.summary["mean"] for r in rows} for label, rows in results.items()
    }
    if trials == 20:
        series.update(PUBLISHED_MEAN)
    width = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=120)
    for i, (label, values) in enumerate(series.items()):
        xs = [
            j + (i - (len(series) - 1) / 2) * width for j, d in enumerate(densities) if d in values
        ]
        ys = [values[d] for d in densities if d in values]
        hatch = "//" if "(paper)" in label else None
        ax.bar(xs, ys, width=width, label=label, hatch=hatch, alpha=0.9 if hatch is None else 0.5)
    ax.set_xticks(range(len(densities)), [f"{d} %" for d in densities])
    ax.set_xlabel("obstacle density")
    ax.set_ylabel(f"successes per {trials} trials (mean over rounds)")
    ax.set_ylim(0, trials * 1.05)
    ax.legend(fontsize=8, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _float_or_nan(text: str | None) -> float:
    return float(text) if text not in (None, "", "nan") else math.nan


def _episode_weighted_mean(values: list[float], weights: list[float], window: int) -> list[float]:
    """Trailing mean over ``window`` log rows, each row weighted by its finished episodes."""
    out = []
    for i in range(len(values)):
        lo = max(0, i - window + 1)
        pairs = [
            (v, w)
            for v, w in zip(values[lo : i + 1], weights[lo : i + 1], strict=True)
            if not math.isnan(v) and w > 0
        ]
        total = sum(w for _, w in pairs)
        out.append(sum(v * w for v, w in pairs) / total if total else math.nan)
    return out


def plot_learning_curves(curves: dict[str, Path], path: Path, smoothing_rows: int = 20) -> None:
    """Success rate and return vs env steps from each run's ``progress.csv``: every log row
    faintly, and a trailing mean over ``smoothing_rows`` rows weighted by finished episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
    for label, csv_path in curves.items():
        if not Path(csv_path).exists():
            continue
        with open(csv_path) as fh:
            rows = list(csv.DictReader(fh))
        if not rows:
            continue
        steps = [float(r["step"]) for r in rows]
        episodes = [float(r.get("episodes") or 0.0) for r in rows]
        finished = [b - a for a, b in zip([0.0, *episodes[:-1]], episodes, strict=True)]
        for ax, key in zip(axes, ("episode_success", "episode_return"), strict=True):
            values = [_float_or_nan(r.get(key)) for r in rows]
            (line,) = ax.plot(steps, values, alpha=0.2, linewidth=0.8)
            smooth = _episode_weighted_mean(values, finished, smoothing_rows)
            ax.plot(steps, smooth, color=line.get_color(), label=label)
    axes[0].set_ylabel("success rate (training episodes)")
    axes[1].set_ylabel("episode return")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------- the task's protocol
DENSITY_STEP = 10
"""Densities are whole multiples of this (percent): the env places ``round(d / 10)``
corridor buildings, so 25 % would fly 30 %'s buildings under another label."""

DENSITY_RULE = f"whole percents from 0 to 100 in steps of {DENSITY_STEP} (0, 10, ..., 100)"


def check_density(value: Any) -> int:
    """``value`` as a protocol density (an int in 0, 10, ..., 100); ``ValueError`` naming
    the rule for a fraction (12.7 is not 12), NaN, infinity, out of range or off the step."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"a density must be a number, got {value!r}; use {DENSITY_RULE}")
    if not math.isfinite(value) or value != int(value):
        raise ValueError(f"density {value!r} is not a whole percent; use {DENSITY_RULE}")
    density = int(value)
    if not 0 <= density <= 100 or density % DENSITY_STEP:
        raise ValueError(f"density {density} is not offered; use {DENSITY_RULE}")
    return density


def parse_densities(text: str) -> tuple[int, ...]:
    """``"0,20,40"`` -> ``(0, 20, 40)``; ``ValueError`` naming ``--densities`` and the allowed
    values for anything else: an empty list or item, a word, a fraction (``12.7`` is refused,
    not truncated), NaN or infinity, a value outside 0-100 or off the step of 10, a repeat."""
    items = [v.strip() for v in text.split(",")]
    if not any(items):
        raise ValueError(f"--densities names no density; give {DENSITY_RULE}, e.g. 0,20,40")
    values = []
    for item in items:
        try:
            number = float(item)  # NaN, inf and 1e400 parse; check_density refuses them
        except ValueError:
            raise ValueError(
                f"--densities: {item!r} in {text!r} is not a number; give {DENSITY_RULE}, "
                "comma-separated"
            ) from None
        try:
            values.append(check_density(number))
        except ValueError as exc:
            raise ValueError(f"--densities {text!r}: {exc}") from None
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise ValueError(f"--densities {text!r} repeats {repeated}; give each density once")
    return tuple(values)


class DensityProtocol:
    """``uavrl eval urban-pursuit``: successes per ``trials`` against obstacle density
    (:class:`uavrl.eval.protocol.EvalProtocol`)."""

    def add_arguments(self, parser) -> None:
        parser.add_argument(
            "--densities", default="0,20,40,60,80,100", help="comma-separated percents"
        )
        parser.add_argument("--rounds", type=int, default=10, help="rounds per density")
        parser.add_argument("--trials", type=int, default=20, help="trials per round")
        parser.add_argument(
            "--hitl", default=None, help="simulated: add each policy with a simulated operator"
        )

    def config_from_args(self, args) -> PursuitEvalConfig:
        if args.hitl not in (None, "simulated"):
            raise ValueError(f"unknown --hitl {args.hitl!r}; known: simulated")
        return PursuitEvalConfig(
            densities=parse_densities(args.densities),
            rounds=args.rounds,
            trials=args.trials,
            device=args.device,
            simulated_operator=args.hitl == "simulated",
        ).validate()

    def evaluate(self, policy, config: PursuitEvalConfig, progress: bool) -> dict[str, Any]:
        out = {
            policy.label: evaluate_density_sweep(
                policy.policy, policy.env_kwargs, config, policy.label, progress=progress
            )
        }
        if not config.simulated_operator:
            return out
        if policy.env_kwargs.get("sensing") is False:
            print(f"(no HITL row for {policy.label}: the operator watches the rays)")
            return out
        from uavrl.eval.hitl import evaluate_density_sweep_with_operator

        label = f"{policy.label} + simulated operator"
        out[label] = evaluate_density_sweep_with_operator(
            policy.policy, policy.env_kwargs, config, label=label, progress=progress
        )
        return out

    def markdown(self, results, config: PursuitEvalConfig) -> str:
        return markdown_table(results, config.trials)

    def to_json(self, results, config: PursuitEvalConfig) -> dict[str, Any]:
        return results_to_json(results)

    def write_report(self, results, config: PursuitEvalConfig, out_dir) -> Path:
        return write_report(results, out_dir, config.trials)

    def demo(self, options) -> Path:
        """The shipped DDPG policies (sensing and linear; SAC and PPO too), the potential-field
        baseline and the line's published rows, ``options.rounds`` x 20 per density; with
        ``options.train_first`` both DDPG variants are trained first (in parallel, one core
        each) and evaluated instead of the shipped ones."""
        from uavrl.eval.policies import SHIPPED_DIR, shipped_names

        out = Path(options.out_dir)
        if options.train_first:
            specs, curves = _train_demo_policies(out / "train", options.train_steps)
        else:
            missing = {"ddpg-sensing", "ddpg-linear"} - set(shipped_names())
            if missing:
                raise ValueError(
                    f"shipped policies {sorted(missing)} are missing; run DEMO_TRAIN=1 make demo"
                )
            names = ["ddpg-sensing", "ddpg-linear"]
            names += [n for n in ("sac-sensing", "ppo-sensing") if n in shipped_names()]
            specs = [f"shipped:{n}" for n in names]
            curves = {n: SHIPPED_DIR / n / "progress.csv" for n in names}
        specs.append("baseline")
        print(f"== evaluating {', '.join(specs)}: {options.rounds} rounds x 20 trials per density")
        config = PursuitEvalConfig(rounds=options.rounds, trials=20, device=options.device)
        from uavrl.eval.protocol import run_evaluation

        results = run_evaluation(self, "urban-pursuit", specs, config, options.device)
        sources = {label: spec for label, spec in zip(results, specs, strict=True)}
        notes = "Policies: " + "; ".join(f"{k} = `{v}`" for k, v in sources.items())
        report = write_report(results, out, 20, notes=notes, learning_curves=curves)
        print()
        print(markdown_table(results, 20))
        print(f"\nreport, CSV and plots: {report.parent}/")
        return report


def _train_demo_policies(out: Path, steps: int) -> tuple[list[str], dict[str, Path]]:
    """Train ``ddpg-sensing`` and ``ddpg-linear`` (``uavrl train``, tuned preset, 16 envs,
    seed 1, densities at random) at once, one core each; their checkpoints and curves."""
    import os
    import subprocess
    import sys
    import time

    jobs, specs, curves = [], [], {}
    for variant, sensing in (("ddpg-sensing", True), ("ddpg-linear", False)):
        run = out / variant
        # --overwrite: a demo run again trains again, in its own folder
        argv = ["train", "urban-pursuit", "--algo", "ddpg", "--preset", "tuned",
                "--steps", str(steps), "--num-envs", "16", "--seed", "1",
                "--randomize-density", "--no-progress", "--out", str(run),
                "--overwrite"]  # fmt: skip
        argv += [] if sensing else ["--no-sensing"]
        print(f"== training {variant}: uavrl {' '.join(argv)}")
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
        command = [sys.executable, "-m", "uavrl.cli", *argv]
        jobs.append((variant, subprocess.Popen(command, env=env)))
        specs.append(str(run / "checkpoint"))
        curves[variant] = run / "progress.csv"
    with progress_bar(total=2 * steps, desc="training", unit="step") as bar:
        while any(job.poll() is None for _, job in jobs):
            time.sleep(2.0)
            bar.update(sum(_logged_steps(curves[v]) for v, _ in jobs) - bar.n)
    failed = [v for v, job in jobs if job.returncode != 0]
    if failed:
        raise ValueError(f"training failed for {failed}; see the messages above")
    return specs, curves


def _logged_steps(progress_csv: Path) -> int:
    """Env steps of the last row of a run's ``progress.csv`` (0 before the first row)."""
    try:
        lines = progress_csv.read_text().strip().splitlines()
    except OSError:
        return 0
    if len(lines) < 2:
        return 0
    return int(float(lines[-1].split(",", 1)[0]))


PROTOCOL = DensityProtocol()
