"""The runway-landing protocol: landing success and touchdown errors per start case.

For each start case (1 aligned, 2 parallel with a small offset, 3 perpendicular with a large
offset), ``episodes`` episodes run as one batch on a fixed evaluation seed (disjoint from
training seeds); every row runs exactly one episode. Per case and method: the success rate,
the median and 95th percentile of the touchdown lateral error, and the medians of the sink
rate and the heading error at touchdown (over the episodes that touched down), the crash,
loss-of-control and left-the-approach rates. Figures: the flight paths seen from above and
their height profiles against the glide path, and a strip of camera frames along the first
approach of each case.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavrl.core.jsonio import write_json
from uavrl.core.policy import reset_state
from uavrl.core.progress import progress_bar
from uavrl.core.seeding import evaluation_seed
from uavrl.tasks.runway_landing import RunwayLandingEnv, StartCase, Turbulence

DEG = math.pi / 180.0
CASES = tuple(c.value for c in StartCase if c is not StartCase.RANDOM)
CASE_NAMES = {"1": "aligned", "2": "parallel, small offset", "3": "perpendicular, large offset"}
STRIP_FRAMES = 6


@dataclass(frozen=True)
class LandingEvalConfig:
    """Settings of the landing protocol."""

    cases: tuple[str, ...] = CASES
    """Start cases to evaluate (1, 2, 3)."""
    episodes: int = 50
    """Episodes per case."""
    crosswind: float = 0.0
    """Steady crosswind, m/s from the runway's right."""
    turbulence: str = "none"
    """Dryden turbulence level: none, light, moderate, severe."""
    device: str = "cpu"
    compile: bool = True
    """Fly compiled physics and camera (torch.compile: 30-60 s once per process, then each
    case about 10x faster than eager on a CPU); False: eager."""

    def validate(self) -> LandingEvalConfig:
        if not self.cases:
            raise ValueError("--cases must name at least one case")
        for case in self.cases:
            if case not in CASES:
                raise ValueError(f"unknown case {case!r}; allowed: {', '.join(CASES)}")
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int):
            raise ValueError(f"--episodes must be an integer >= 1, got {self.episodes!r}")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {self.episodes}")
        if not math.isfinite(self.crosswind):
            raise ValueError(f"--crosswind must be finite, got {self.crosswind}")
        allowed = [t.value for t in Turbulence]
        if self.turbulence not in allowed:
            raise ValueError(f"--turbulence must be one of {allowed}, got {self.turbulence!r}")
        return self


@dataclass
class CaseResult:
    """One method on one start case."""

    case: str
    episodes: int
    metrics: dict[str, np.ndarray]
    """Per episode (``(episodes,)``): the env's episode metrics (NaN where not defined)."""
    paths: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    """``(episodes, T, 3)`` runway frame (x_r, y_r, h) m along each flight, NaN after its end."""
    strip: list[np.ndarray] = field(default_factory=list)
    """Camera frames (H, W) uint8 along the first episode's approach."""

    def _touched(self, key: str) -> np.ndarray:
        values = self.metrics[key]
        return values[np.isfinite(values)]

    def summary(self) -> dict[str, float]:
        lateral = self._touched("lateral_error_m")
        sink = self._touched("sink_rate_mps")
        heading = self._touched("heading_error_deg")

        def stat(values: np.ndarray, q: float) -> float:
            return float(np.percentile(values, q)) if values.size else math.nan

        return {
            "success_rate": float(np.mean(self.metrics["success"])),
            "touchdown_rate": float(np.mean(self.metrics["touchdown"])),
            "crash_rate": float(np.mean(self.metrics["crash"])),
            "loss_of_control_rate": float(np.mean(self.metrics["loss_of_control"])),
            "left_approach_rate": float(np.mean(self.metrics["left_approach"])),
            "lateral_error_m_median": stat(lateral, 50),
            "lateral_error_m_p95": stat(lateral, 95),
            "sink_rate_mps_median": stat(sink, 50),
            "heading_error_deg_median": stat(heading, 50),
            "distance_past_threshold_m_median": stat(
                self._touched("distance_past_threshold_m"), 50
            ),
            "mean_envelope_violations": float(np.mean(self.metrics["envelope_violations"])),
        }


def case_seed(case: str) -> int:
    """The fixed evaluation seed of a start case."""
    return evaluation_seed("landing", int(case))


def run_case(
    policy,
    env_kwargs: dict[str, Any],
    case: str,
    config: LandingEvalConfig,
    seed: int | None = None,
) -> CaseResult:
    """Run ``config.episodes`` episodes of ``case`` (one per row) and collect their metrics,
    flight paths and a camera strip of the first. ``seed``: the env's reset seed (default:
    the case's evaluation seed; validation passes training-range seeds)."""
    kwargs = {"crosswind": config.crosswind, "turbulence": config.turbulence, **env_kwargs}
    chosen = {"case": case, "compile_physics": config.compile, "compile_camera": config.compile}
    env = RunwayLandingEnv(config.episodes, device=config.device, **{**kwargs, **chosen})
    n = config.episodes
    obs, _ = env.reset(seed=case_seed(case) if seed is None else seed)
    state = policy.initial_state(n)
    done = torch.zeros(n, dtype=torch.bool, device=env.device)
    metrics: dict[str, torch.Tensor] = {}
    path = [_runway_point(env)]
    poses = [(env.fw.position[0].clone(), env.fw.quaternion[0].clone())]
    with torch.no_grad():
        for _ in range(env.config.max_episode_steps + 1):
            action, state = policy.act(obs, state)
            before = _runway_point(env)
            obs, _, terminated, truncated, info = env.step(action.clamp(-1.0, 1.0))
            ended = terminated | truncated
            # the point reached in this step (the reset rows' new start is not part of it)
            point = torch.where(ended[:, None], _final_point(env, info, before), _runway_point(env))
            path.append(torch.where(done[:, None], torch.full_like(point, math.nan), point))
            if not bool(done[0] | ended[0]):  # row 0's pose (its last step reset it)
                poses.append((env.fw.position[0].clone(), env.fw.quaternion[0].clone()))
            if "episode" in info:
                first = info["_episode"] & ~done
                for key, value in info["episode"].items():
                    store = metrics.setdefault(key, torch.full((n,), math.nan))
                    store[first.cpu()] = value[first].float().cpu()
                done |= info["_episode"]
                state = reset_state(policy, state, info["_episode"])
            if bool(done.all()):
                break
    paths = torch.stack(path, 1).cpu().numpy()
    return CaseResult(
        case=case,
        episodes=n,
        metrics={k: v.numpy() for k, v in metrics.items()},
        paths=paths,
        strip=_camera_strip(env, poses),
    )


def _runway_point(env: RunwayLandingEnv) -> torch.Tensor:
    """``(N, 3)`` (x_r, y_r, gear height) m of every row now."""
    return torch.cat([env.runway_coordinates(), env.gear_height()[:, None]], -1)


def _final_point(env, info, before) -> torch.Tensor:
    """The last point of rows that just finished, from the true final state."""
    s = info.get("final_state")
    if s is None:
        return before
    return torch.stack([s[:, 0] * 1000.0, s[:, 1] * 100.0, s[:, 2] * 100.0], -1)


def _camera_strip(env: RunwayLandingEnv, poses) -> list[np.ndarray]:
    """Camera frames at ``STRIP_FRAMES`` evenly spaced points of row 0's first approach, up to
    its last step before touchdown (the task's camera, rendered from the recorded poses,
    whatever the policy observed)."""
    from uavrl.sensors.camera import render

    if len(poses) < 2:
        return []
    picks = np.linspace(0, len(poses) - 1, STRIP_FRAMES).round().astype(int)
    position = torch.stack([poses[i][0] for i in picks])
    quaternion = torch.stack([poses[i][1] for i in picks])
    frames = render(position, quaternion, env.camera, env.world)
    return [f.cpu().numpy() for f in frames]


def evaluate_cases(
    policy, env_kwargs: dict[str, Any], config: LandingEvalConfig, label: str = "", progress=True
) -> dict[str, CaseResult]:
    """The protocol for one method: ``{case: CaseResult}``."""
    config.validate()
    out = {}
    for case in progress_bar(
        config.cases, desc=label or "cases", disable=not progress, leave=False
    ):
        out[case] = run_case(policy, env_kwargs, case, config)
    return out


# ---------------------------------------------------------------------- reports
def results_to_json(results: dict[str, dict[str, CaseResult]]) -> dict[str, Any]:
    """``{"methods": {label: {"cases": {case: summary}}}}``."""
    return {
        "methods": {
            label: {"cases": {case: r.summary() for case, r in per.items()}}
            for label, per in results.items()
        }
    }


def _fmt(value: float, digits: int = 1) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(results: dict[str, dict[str, CaseResult]]) -> str:
    """Success rate and touchdown errors per method and case."""
    lines = [
        "Success % and touchdown errors (median lateral / p95 lateral m, median sink m/s, "
        "median heading deg)",
        "",
        "| method | case | success | lateral median | lateral p95 | sink median | heading "
        "median | crash | lost / left |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, per in results.items():
        for case, r in per.items():
            s = r.summary()
            lines.append(
                f"| {label} | {case} ({CASE_NAMES[case]}) | {100 * s['success_rate']:.0f} % | "
                f"{_fmt(s['lateral_error_m_median'], 2)} | {_fmt(s['lateral_error_m_p95'], 2)} | "
                f"{_fmt(s['sink_rate_mps_median'], 2)} | {_fmt(s['heading_error_deg_median'])} | "
                f"{100 * s['crash_rate']:.0f} % | {100 * s['loss_of_control_rate']:.0f} / "
                f"{100 * s['left_approach_rate']:.0f} % |"
            )
    return "\n".join(lines)


def plot_paths(results: dict[str, dict[str, CaseResult]], config, file: Path) -> None:
    """Top view and height profile of every flight, per case (rows) and method (colours)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uavrl.tasks.runway_landing import parse_config

    task = parse_config({})
    cases = list(next(iter(results.values())))
    fig, axes = plt.subplots(len(cases), 2, figsize=(12, 3.4 * len(cases)), dpi=110,
                             squeeze=False)  # fmt: skip
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, case in enumerate(cases):
        top, side = axes[row]
        for i, (label, per) in enumerate(results.items()):
            paths = per[case].paths
            for e in range(paths.shape[0]):
                kw = {"color": colours[i % len(colours)], "lw": 0.6, "alpha": 0.5}
                if e == 0:
                    kw["label"] = label
                top.plot(paths[e, :, 1], paths[e, :, 0], **kw)
                side.plot(paths[e, :, 0], paths[e, :, 2], **kw)
        w, length = task.runway_width, task.runway_length
        top.fill([-w / 2, w / 2, w / 2, -w / 2], [0, 0, length, length], color="0.4", alpha=0.5,
                 label="runway")  # fmt: skip
        xs = np.linspace(-1000.0, task.aim_distance, 50)
        gs = np.tan(task.glide_slope_deg * DEG) * (task.aim_distance - xs)
        side.plot(xs, gs, "k--", lw=0.8, label="glide path")
        top.set_title(f"case {case} ({CASE_NAMES[case]}): top view")
        top.set_xlabel("y_r (m, right of the centreline)")
        top.set_ylabel("x_r (m, from the threshold)")
        side.set_title(f"case {case}: height profile")
        side.set_xlabel("x_r (m)")
        side.set_ylabel("gear height (m)")
        for ax in (top, side):
            ax.grid(alpha=0.3)
        top.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(file)
    plt.close(fig)


def plot_strips(results: dict[str, dict[str, CaseResult]], file: Path) -> None:
    """The camera strip of the first method's first approach per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    label, per = next(iter(results.items()))
    cases = [c for c, r in per.items() if r.strip]
    if not cases:
        return
    fig, axes = plt.subplots(len(cases), STRIP_FRAMES, figsize=(1.8 * STRIP_FRAMES,
                             2.0 * len(cases)), dpi=110, squeeze=False)  # fmt: skip
    for row, case in enumerate(cases):
        for j, ax in enumerate(axes[row]):
            ax.axis("off")
            if j < len(per[case].strip):
                ax.imshow(per[case].strip[j], cmap="gray", vmin=0, vmax=255)
        axes[row][0].set_title(f"case {case}", fontsize=8, loc="left")
    fig.suptitle(f"camera frames along the first approach ({label})", fontsize=9)
    fig.tight_layout()
    fig.savefig(file)
    plt.close(fig)


def write_report(results: dict[str, dict[str, CaseResult]], config, out_dir) -> Path:
    """report.md, results.csv, results.json, flight_paths.png, camera_strips.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(next(iter(next(iter(results.values())).values())).summary())
    with open(out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["method", "case", *keys])
        for label, per in results.items():
            for case, r in per.items():
                s = r.summary()
                writer.writerow([label, case, *(f"{s[k]:.6g}" for k in keys)])
    write_json(out / "results.json", results_to_json(results))
    plot_paths(results, config, out / "flight_paths.png")
    plot_strips(results, out / "camera_strips.png")
    text = ["# RunwayLanding-v0 evaluation", "", markdown_table(results), ""]
    text += ["![flight paths](flight_paths.png)", "", "![camera frames](camera_strips.png)"]
    (out / "report.md").write_text("\n".join(text) + "\n")
    return out / "report.md"


# ---------------------------------------------------------------------- the task's protocol
class LandingProtocol:
    """``uavrl eval runway-landing`` (:class:`uavrl.eval.protocol.EvalProtocol`)."""

    def add_arguments(self, parser) -> None:
        parser.add_argument("--cases", default="1,2,3", help="comma-separated start cases")
        parser.add_argument("--episodes", type=int, default=50, help="episodes per case")
        parser.add_argument(
            "--crosswind", type=float, default=0.0, help="m/s from the runway's right"
        )
        parser.add_argument("--turbulence", default="none", help="none | light | moderate | severe")
        parser.add_argument(
            "--eager",
            action="store_true",
            help="fly eager physics and camera (default: torch.compile, ~10x faster after "
            "30-60 s of compiling)",
        )

    def config_from_args(self, args) -> LandingEvalConfig:
        cases = tuple(v.strip() for v in args.cases.split(",") if v.strip())
        return LandingEvalConfig(
            cases, args.episodes, args.crosswind, args.turbulence, args.device, not args.eager
        ).validate()

    def evaluate(self, policy, config: LandingEvalConfig, progress: bool) -> dict[str, Any]:
        return {
            policy.label: evaluate_cases(
                policy.policy, policy.env_kwargs, config, policy.label, progress
            )
        }

    def markdown(self, results, config) -> str:
        return markdown_table(results)

    def to_json(self, results, config) -> dict[str, Any]:
        return results_to_json(results)

    def write_report(self, results, config, out_dir) -> Path:
        return write_report(results, config, out_dir)

    def demo(self, options) -> Path:
        """The autoland and the shipped image policy (if any) on the three cases."""
        from uavrl.eval.policies import shipped_names
        from uavrl.eval.protocol import run_evaluation

        specs = ["autoland"] + [f"shipped:{n}" for n in shipped_names("runway-landing")]
        config = LandingEvalConfig(episodes=20, device=options.device)
        print(f"\n== Runway landing: {', '.join(specs)} on cases 1-3, {config.episodes} "
              "episodes each")  # fmt: skip
        results = run_evaluation(self, "runway-landing", specs, config, options.device)
        report = write_report(results, config, options.out_dir)
        print(markdown_table(results))
        print(f"\nreport, CSV and plots: {report.parent}/")
        return report


PROTOCOL = LandingProtocol()
