"""The IoT data-collection protocol: data collected per device layout and method.

For each layout (A-D of the line, ``random``, or a procedural family of
:mod:`uavrl.tasks.iot_layouts`), ``episodes`` episodes run as one batch on a fixed evaluation
seed (disjoint from training seeds); every row runs exactly one episode. Per layout and method
the table gives the mean data collected (bits and % of the total), energy used, the rate of
reaching the destination and the limit violations; figures: a bar chart of data collected per
layout and method, the flight paths of the first episode of each layout with the devices and
the links, and (for methods that accept any ``N`` and ``K``, such as the planner) data
collected against the number of channels and of devices.

With ``reference="optimised"`` every evaluation scene also gets its optimised flight
(:mod:`uavrl.controllers.iot_reference`, cached per scene set), flown as the method
"optimised reference", and a second table gives every method's data as % of it (the mean over
episodes of the per-episode ratio), with the reference's own quality: how often it beats the
planner, how far its restarts disagree, and the relaxation bound. Layouts of the held-out
families (:data:`~uavrl.tasks.iot_layouts.HELDOUT_FAMILIES`) are marked in the tables.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from uavrl.core.config import config_to_dict
from uavrl.core.jsonio import write_json
from uavrl.core.policy import Policy, reset_state
from uavrl.core.progress import progress_bar
from uavrl.core.seeding import evaluation_seed
from uavrl.tasks.iot_collection import (
    FAMILY_LAYOUTS,
    FIXED_LAYOUTS,
    IoTCollectionConfig,
    IoTCollectionEnv,
    Layout,
    parse_config,
)
from uavrl.tasks.iot_layouts import HELDOUT_FAMILIES

DEFAULT_LAYOUTS = ("A", "B", "C", "D")
EVALUATION_LAYOUTS = tuple(m.value for m in (*FIXED_LAYOUTS, Layout.RANDOM, *FAMILY_LAYOUTS))
"""Layouts the protocol evaluates, in the order of their evaluation seeds."""
HELDOUT_LAYOUTS = frozenset(f.value for f in HELDOUT_FAMILIES)
REFERENCE_LABEL = "optimised reference"
PLANNER_LABEL = "planner (TSP + greedy)"
REFERENCES = ("none", "optimised")
GRID_DEVICES = (5, 10, 15, 20)
GRID_CHANNELS = (1, 2, 3, 4, 5)
METRICS = (
    "data_fraction",
    "data_collected_bits",
    "energy_used_j",
    "reached_destination",
    "flight_time_s",
    "speed_violations",
    "acceleration_violations",
    "below_reserve",
)


@dataclass(frozen=True)
class IoTEvalConfig:
    """Settings of the IoT protocol."""

    layouts: tuple[str, ...] = DEFAULT_LAYOUTS
    """Layouts to evaluate: A, B, C, D, random, uniform, clustered, line, s-curve, arc, ring."""
    episodes: int = 16
    """Episodes per layout (each on its own evaluation scene: jitter and data volumes)."""
    device: str = "cpu"
    """Torch device of the evaluation envs."""
    sweeps: bool = False
    """Reports: add the planner's data collected against channels and devices."""
    reference: str = "none"
    """none, or optimised: add the optimised reference and every method's % of it."""
    reference_generations: int = 120
    """CMA-ES generations of the optimised reference (fewer: a quicker, weaker reference)."""
    grid: bool = False
    """Reports: add the planner against the optimised reference over devices x channels."""
    grid_layout: str = "uniform"
    """The layout of the grid's scenes."""
    grid_devices: tuple[int, ...] = GRID_DEVICES
    """Device counts N of the grid."""
    grid_channels: tuple[int, ...] = GRID_CHANNELS
    """Channel counts K of the grid."""

    def validate(self) -> IoTEvalConfig:
        allowed = EVALUATION_LAYOUTS
        if self.reference not in REFERENCES:
            raise ValueError(f"reference must be one of {', '.join(REFERENCES)}, "
                             f"got {self.reference!r}")  # fmt: skip
        if (
            isinstance(self.reference_generations, bool)
            or not isinstance(self.reference_generations, int)
            or self.reference_generations < 1
        ):
            raise ValueError(
                f"reference_generations must be an integer >= 1, got {self.reference_generations!r}"
            )
        if self.grid_layout not in allowed:
            raise ValueError(
                f"unknown grid_layout {self.grid_layout!r}; allowed: {', '.join(allowed)}"
            )
        for name, low, high in (("grid_devices", 1, 256), ("grid_channels", 1, 32)):
            values = getattr(self, name)
            if not values or any(
                isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high
                for v in values
            ):
                raise ValueError(
                    f"{name} must be a non-empty list of integers in [{low}, {high}], "
                    f"got {values!r}"
                )
        if not self.layouts:
            raise ValueError("layouts must not be empty")
        for layout in self.layouts:
            if layout not in allowed:
                raise ValueError(f"unknown layout {layout!r}; allowed: {', '.join(allowed)}")
        if (
            isinstance(self.episodes, bool)
            or not isinstance(self.episodes, int)
            or self.episodes < 1
        ):
            raise ValueError(f"episodes must be an integer >= 1, got {self.episodes!r}")
        return self


@dataclass
class LayoutResult:
    """Outcome of one method on one layout: metric means and the first episode's path."""

    layout: str
    means: dict[str, float]
    devices: list[list[float]] = field(default_factory=list)
    """The first episode's device positions, ``(D, 3)`` NED m (``env.device_position[0]``)."""
    path: list[list[float]] = field(default_factory=list)
    links: list[list[int]] = field(default_factory=list)
    config: IoTCollectionConfig | None = None
    """The env's config (region size, start and destination of the flight-path plot)."""
    data_fractions: list[float] = field(default_factory=list)
    """Each episode's data fraction, in the order of the evaluation scenes."""
    reference: dict[str, Any] | None = None
    """For the optimised reference only: its quality on this layout (see
    :func:`evaluate_reference`)."""


def layout_seed(layout: str) -> int:
    """The fixed evaluation seed of a layout (A-D and random keep their seeds of before the
    families: the families' seeds come after theirs)."""
    return evaluation_seed("iot", 1000 * EVALUATION_LAYOUTS.index(layout))


def evaluation_scenes(
    env_kwargs: dict[str, Any], layout: str, episodes: int, device: str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """The scenes :func:`run_layout` flies for ``layout``: device positions (episodes, D, 2)
    m and data volumes (episodes, D) bits, on CPU."""
    env = IoTCollectionEnv(num_envs=episodes, device=device, **{**env_kwargs, "layout": layout})
    env.reset(seed=layout_seed(layout))
    return env.device_position[..., :2].cpu().clone(), env.initial_data.cpu().clone()


def run_layout(
    policy: Policy,
    env_kwargs: dict[str, Any],
    layout: str,
    episodes: int,
    device: str = "cpu",
    seed: int | None = None,
) -> LayoutResult:
    """Run ``episodes`` episodes (one per row) of ``layout``; means over episodes."""
    env = IoTCollectionEnv(num_envs=episodes, device=device, **{**env_kwargs, "layout": layout})
    obs, _ = env.reset(seed=layout_seed(layout) if seed is None else seed)
    devices = env.device_position[0].tolist()
    state = policy.initial_state(episodes)
    done = torch.zeros(episodes, dtype=torch.bool, device=env.device)
    sums = {k: torch.zeros(episodes, dtype=torch.float64, device=env.device) for k in METRICS}
    path = [env.state.position[0, :2].tolist()]
    links: list[list[int]] = []
    for _ in range(env.config.max_steps + 1):
        action, state = policy.act(obs, state)
        obs, _, terminated, truncated, info = env.step(action)
        if not bool(done[0]):
            final = info["final_obs"][0]
            xy = (final[:2] * env.config.region_size).tolist()
            path.append(xy)
            links.append([int(d) for d in env.allocation[0].tolist() if d >= 0])
        if "episode" in info:
            first = info["_episode"] & ~done
            for key in METRICS:
                sums[key] = torch.where(first, info["episode"][key].double(), sums[key])
            done |= info["_episode"]
            state = reset_state(policy, state, info["_episode"])
        if bool(done.all()):
            break
    means = {k: float(v.mean()) for k, v in sums.items()}
    fractions = sums["data_fraction"].tolist()
    return LayoutResult(layout, means, devices, path, links, env.config, fractions)


def evaluate_layouts(
    policy: Policy,
    env_kwargs: dict[str, Any],
    config: IoTEvalConfig,
    label: str = "",
    progress: bool = True,
) -> dict[str, LayoutResult]:
    """The protocol for one method: ``{layout: LayoutResult}``."""
    config.validate()
    out = {}
    for layout in progress_bar(
        config.layouts, desc=label or "layouts", disable=not progress, leave=False
    ):
        out[layout] = run_layout(policy, env_kwargs, layout, config.episodes, config.device)
    return out


NOT_FOR_REFERENCE = frozenset(
    {
        "layout", "allocation_mode", "count_features", "collection_weight", "distance_weight",
        "distance_weight_min", "arrival_reward", "failure_penalty", "speed_penalty",
        "acceleration_penalty", "energy_penalty",
    }
)  # fmt: skip
"""Env kwargs that do not change what the reference can collect: the layout (set by the
protocol), how actions and observations are shaped, and the reward's weights (the reference
optimises data under the limits, not the reward)."""


def reference_env_kwargs(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The task a policy's env kwargs make, as the reference flies it: without
    :data:`NOT_FOR_REFERENCE`, so policies trained with other reward weights or observation
    layouts share one reference."""
    return {k: v for k, v in env_kwargs.items() if k not in NOT_FOR_REFERENCE}


def evaluate_reference(
    env_kwargs: dict[str, Any],
    config: IoTEvalConfig,
    progress: bool = True,
    cache_dir: str | Path | None = None,
) -> dict[str, LayoutResult]:
    """The optimised reference on every layout of ``config``: ``{layout: LayoutResult}``.

    Per layout the evaluation scenes are optimised (or read from the cache), and the
    schedules are flown by :func:`run_layout` like any method. Each result's ``reference``
    holds: ``beats_planner`` (scenes where it collects more than the planner, of
    ``scenes``), ``restart_spread`` (mean gap between restarts, fraction of all data),
    ``upper_bound`` (mean relaxation bound), ``at_bound`` (scenes where the reference
    reaches the bound: solved optimally), ``feasible`` (scenes whose best schedule keeps
    every limit and arrives), ``cache`` (the file) and ``cached``.
    """
    from uavrl.controllers.iot_reference import (
        IoTSchedulePolicy,
        ReferenceConfig,
        cached_reference,
    )

    search = ReferenceConfig(generations=config.reference_generations)
    out = {}
    for layout in progress_bar(
        config.layouts, desc="optimised reference", disable=not progress, leave=False
    ):
        positions, data = evaluation_scenes(env_kwargs, layout, config.episodes, config.device)
        found, file, cached = cached_reference(
            positions, data, env_kwargs, search, cache_dir, progress
        )
        policy = IoTSchedulePolicy.for_task(found.schedule, env_kwargs)
        result = run_layout(policy, env_kwargs, layout, config.episodes, config.device)
        flown = torch.tensor(result.data_fractions, dtype=torch.float64)
        planner = torch.tensor(found.planner_fraction, dtype=torch.float64)
        result.reference = {
            "beats_planner": int((flown > planner + 1e-9).sum()),
            "ties_planner": int(((flown - planner).abs() <= 1e-9).sum()),
            "scenes": len(found.planner_fraction),
            "planner_data_fraction": float(planner.mean()),
            "restart_spread": sum(found.restart_spread) / len(found.restart_spread),
            "upper_bound": sum(found.upper_bound) / len(found.upper_bound),
            "at_bound": int((flown >= torch.tensor(found.upper_bound) - 1e-6).sum()),
            "feasible": int(sum(found.feasible)),
            "cache": str(file),
            "cached": cached,
        }
        out[layout] = result
    return out


def evaluate_grid(
    config: IoTEvalConfig,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    policies: dict[str, tuple[Policy, dict[str, Any]]] | None = None,
) -> dict[tuple[int, int], dict[str, LayoutResult]]:
    """The planner, the optimised reference and every any-count policy of ``policies``
    (``{label: (policy, env_kwargs)}``, flown by :func:`~uavrl.controllers.iot_planner.
    for_counts`) on ``grid_layout`` for every (N, K) of the grid:
    ``{(num_devices, num_channels): {label: LayoutResult}}``."""
    from uavrl.controllers.iot_planner import IoTPlannerPolicy, for_counts

    layout = config.grid_layout
    one = replace(config, layouts=(layout,))
    cells = [(n, k) for n in config.grid_devices for k in config.grid_channels]
    out = {}
    for n, k in progress_bar(cells, desc="devices x channels", disable=not progress):
        kwargs = {"num_devices": n, "num_channels": k}
        reference = evaluate_reference(kwargs, one, progress, cache_dir)[layout]
        planner = IoTPlannerPolicy.for_task(kwargs)
        flown = run_layout(planner, kwargs, layout, config.episodes, config.device)
        out[(n, k)] = {REFERENCE_LABEL: reference, PLANNER_LABEL: flown}
        for label, (policy, base) in (policies or {}).items():
            cell_policy, cell_kwargs = for_counts(policy, base, n, k)
            out[(n, k)][label] = run_layout(
                cell_policy, cell_kwargs, layout, config.episodes, config.device
            )
    return out


def grid_table(grid: dict[tuple[int, int], dict[str, LayoutResult]], layout: str) -> str:
    """Each method's data as % of the reference per (N, K) (the reference's own data % in
    its table), with the destination reached."""
    devices = sorted({n for n, _ in grid})
    channels = sorted({k for _, k in grid})
    labels = list(next(iter(grid.values())))
    lines = []
    for label in labels:
        own = label == REFERENCE_LABEL
        what = "% of all data" if own else "% of the optimised reference"
        lines += [
            f"{label}, {what} (destination reached %), layout {layout}",
            "",
            "| devices N \\ channels K | " + " | ".join(str(k) for k in channels) + " |",
            "|---|" + "---|" * len(channels),
        ]
        for n in devices:
            cells = []
            for k in channels:
                cell = grid[(n, k)]
                r = cell[label]
                value = (
                    r.means["data_fraction"]
                    if own
                    else share_of_reference(r, cell[REFERENCE_LABEL])
                )
                cells.append(f"{100 * value:.1f} ({100 * r.means['reached_destination']:.0f})")
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()


def grid_to_json(grid: dict[tuple[int, int], dict[str, LayoutResult]]) -> list[dict[str, Any]]:
    """One entry per cell: N, K, and per method its means and share of the reference."""
    return [
        {
            "num_devices": n,
            "num_channels": k,
            "methods": {
                label: {
                    **r.means,
                    "share_of_reference": share_of_reference(r, cell[REFERENCE_LABEL]),
                }
                for label, r in cell.items()
            },
        }
        for (n, k), cell in grid.items()
    ]


def _grid_plot(grid, layout: str, file: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    devices = sorted({n for n, _ in grid})
    channels = sorted({k for _, k in grid})
    methods = [label for label in next(iter(grid.values())) if label != REFERENCE_LABEL]
    panels = [
        ([[100 * share_of_reference(grid[(n, k)][label], grid[(n, k)][REFERENCE_LABEL])
           for k in channels] for n in devices], f"{label}, % of the optimised reference")
        for label in methods
    ]  # fmt: skip
    data = [[100 * grid[(n, k)][REFERENCE_LABEL].means["data_fraction"] for k in channels]
            for n in devices]  # fmt: skip
    panels.append((data, "optimised reference, % of all data"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 4), squeeze=False)
    for ax, (values, title) in zip(axes.flat, panels, strict=True):
        image = ax.imshow(values, origin="lower", cmap="viridis", vmin=0, vmax=100,
                          aspect="auto")  # fmt: skip
        for i, row in enumerate(values):
            for j, value in enumerate(row):
                ax.text(j, i, f"{value:.0f}", ha="center", va="center",
                        color="w" if value < 60 else "k", fontsize=9)  # fmt: skip
        ax.set_xticks(range(len(channels)), [str(k) for k in channels])
        ax.set_yticks(range(len(devices)), [str(n) for n in devices])
        ax.set_xlabel("channels K")
        ax.set_ylabel("devices N")
        ax.set_title(title, fontsize=10)
        fig.colorbar(image, ax=ax, shrink=0.85)
    fig.suptitle(f"IoTCollection-v0, layout {layout}: devices x channels")
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)


def share_of_reference(method: LayoutResult, reference: LayoutResult) -> float:
    """Mean over episodes of ``method``'s data over the reference's on the same scene."""
    pairs = zip(method.data_fractions, reference.data_fractions, strict=True)
    ratios = [m / max(r, 1e-9) for m, r in pairs]
    return sum(ratios) / len(ratios)


def sweep(
    policy_factory,
    parameter: str,
    values: tuple[int, ...],
    layouts: tuple[str, ...],
    episodes: int,
    device: str = "cpu",
) -> dict[int, float]:
    """Mean data collected (bits) over ``layouts`` for each value of ``num_channels`` or
    ``num_devices``. ``policy_factory(env_kwargs) -> Policy`` builds a policy for that task."""
    if parameter not in ("num_channels", "num_devices"):
        raise ValueError(f"parameter must be num_channels or num_devices, got {parameter!r}")
    out = {}
    for value in values:
        kwargs = {parameter: int(value)}
        policy = policy_factory(kwargs)
        bits = [
            run_layout(policy, kwargs, layout, episodes, device).means["data_collected_bits"]
            for layout in layouts
        ]
        out[int(value)] = sum(bits) / len(bits)
    return out


# ---------------------------------------------------------------------------- reports
def results_to_json(results: dict[str, dict[str, LayoutResult]]) -> dict[str, Any]:
    """``{"methods": {label: {"layouts": {layout: means}}}}``; with the optimised reference
    every mean also has ``share_of_reference``, and the reference's layouts its
    ``reference`` quality."""
    reference = results.get(REFERENCE_LABEL)
    methods: dict[str, Any] = {}
    for label, per in results.items():
        layouts = {}
        for layout, r in per.items():
            entry: dict[str, Any] = dict(r.means)
            entry["data_fractions"] = r.data_fractions
            if reference is not None:
                entry["share_of_reference"] = share_of_reference(r, reference[layout])
            if r.reference is not None:
                entry["reference"] = r.reference
            layouts[layout] = entry
        methods[label] = {"layouts": layouts}
    return {"methods": methods, "held_out_layouts": sorted(HELDOUT_LAYOUTS)}


def layout_heading(layout: str) -> str:
    """A table's column heading: held-out families are marked."""
    return f"{layout} (held out)" if layout in HELDOUT_LAYOUTS else layout


def reference_table(results: dict[str, dict[str, LayoutResult]]) -> str:
    """Every method's data as % of the optimised reference (mean over episodes of the
    per-episode ratio), and the reference's quality per layout."""
    reference = results[REFERENCE_LABEL]
    layouts = list(reference)
    lines = [
        "Data collected, % of the optimised reference on the same scenes",
        "",
        "| method | " + " | ".join(layout_heading(x) for x in layouts) + " | mean |",
        "|---|" + "---|" * (len(layouts) + 1),
    ]
    for label, per in results.items():
        if label == REFERENCE_LABEL:
            continue
        shares = [share_of_reference(per[layout], reference[layout]) for layout in layouts]
        cells = " | ".join(f"{100 * x:.1f}" for x in shares)
        lines.append(f"| {label} | {cells} | {100 * sum(shares) / len(shares):.1f} |")
    lines += [
        "",
        "The reference: scenes where it beats / ties the planner; mean gap between its "
        "restarts; mean relaxation bound (% of all data no flight can exceed); scenes at the "
        "bound (solved optimally)",
        "",
        "| | " + " | ".join(layout_heading(x) for x in layouts) + " |",
        "|---|" + "---|" * len(layouts),
    ]
    quality = [reference[layout].reference or {} for layout in layouts]
    rows = (
        ("beats / ties planner", lambda q: f"{q['beats_planner']} / {q['ties_planner']} of "
                                           f"{q['scenes']}"),
        ("restart gap (pp)", lambda q: f"{100 * q['restart_spread']:.2f}"),
        ("upper bound %", lambda q: f"{100 * q['upper_bound']:.1f}"),
        ("at the bound", lambda q: f"{q['at_bound']} of {q['scenes']}"),
    )  # fmt: skip
    for name, cell in rows:
        lines.append(f"| {name} | " + " | ".join(cell(q) for q in quality) + " |")
    return "\n".join(lines)


def markdown_table(results: dict[str, dict[str, LayoutResult]]) -> str:
    """Data collected (% of the total) per layout and method, plus energy and arrival."""
    layouts = list(next(iter(results.values())))
    lines = [
        "Data collected, % of all devices' data (energy used kJ, destination reached %)",
        "",
        "| method | " + " | ".join(layout_heading(x) for x in layouts) + " | mean |",
        "|---|" + "---|" * (len(layouts) + 1),
    ]
    for label, per in results.items():
        cells = []
        for layout in layouts:
            m = per[layout].means
            cells.append(
                f"{100 * m['data_fraction']:.1f} ({m['energy_used_j'] / 1000:.1f} kJ, "
                f"{100 * m['reached_destination']:.0f} %)"
            )
        mean = sum(per[layout].means["data_fraction"] for layout in layouts) / len(layouts)
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {100 * mean:.1f} |")
    if REFERENCE_LABEL in results:
        lines += ["", reference_table(results)]
    return "\n".join(lines)


def _bar_chart(results, file: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layouts = list(next(iter(results.values())))
    width = 0.8 / len(results)
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (label, per) in enumerate(results.items()):
        xs = [j + (i - (len(results) - 1) / 2) * width for j in range(len(layouts))]
        ys = [per[layout].means["data_collected_bits"] / 1e6 for layout in layouts]
        ax.bar(xs, ys, width, label=label)
    ax.set_xticks(range(len(layouts)), [f"layout {layout}" for layout in layouts])
    ax.set_ylabel("data collected (Mbit)")
    ax.set_title("IoTCollection-v0: data collected per device layout")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)


def _paths(results, file: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layouts = list(next(iter(results.values())))
    cols = min(2, len(layouts))
    rows = math.ceil(len(layouts) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 5 * rows), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, layout in zip(axes.flat, layouts, strict=False):
        first = next(iter(results.values()))[layout]
        cfg = first.config
        devices = torch.tensor(first.devices)
        size = cfg.region_size
        for i, (label, per) in enumerate(results.items()):
            r = per[layout]
            pts = torch.tensor(r.path)
            colour = colours[i % len(colours)]
            ax.plot(pts[:, 1], pts[:, 0], color=colour, lw=1.5, label=label)
            for step, served in enumerate(r.links[::4]):  # every 4th step's links
                p = pts[min(4 * step + 1, len(pts) - 1)]
                for d in served:
                    ax.plot([p[1], devices[d, 1]], [p[0], devices[d, 0]], color=colour,
                            lw=0.3, alpha=0.4)  # fmt: skip
        ax.scatter(devices[:, 1], devices[:, 0], marker="s", color="k", s=25, label="devices",
                   zorder=3)  # fmt: skip
        ax.scatter(*cfg.start[::-1], marker="o", color="g", s=50, label="start", zorder=3)
        ax.scatter(*cfg.destination[::-1], marker="*", color="r", s=120,
                   label="destination", zorder=3)  # fmt: skip
        ax.set_xlim(-0.1 * size, 1.1 * size)
        ax.set_ylim(-0.1 * size, 1.1 * size)
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title(f"layout {layout}")
    for ax in list(axes.flat)[len(layouts) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)


def _sweep_plot(sweeps: dict[str, dict[int, float]], file: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sweeps), figsize=(5 * len(sweeps), 3.8), squeeze=False)
    for ax, (name, values) in zip(axes.flat, sweeps.items(), strict=True):
        xs = sorted(values)
        ax.plot(xs, [values[x] / 1e6 for x in xs], marker="o")
        ax.set_xlabel(name.replace("_", " "))
        ax.set_ylabel("data collected (Mbit, mean over layouts)")
        ax.grid(alpha=0.3)
    fig.suptitle("planner: data collected vs channels and devices")
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)


def write_report(
    results: dict[str, dict[str, LayoutResult]],
    out_dir: str | Path,
    sweeps: dict[str, dict[int, float]] | None = None,
    grid: dict[tuple[int, int], dict[str, LayoutResult]] | None = None,
    grid_layout: str = "uniform",
) -> Path:
    """report.md, results.csv, results.json, data_per_layout.png, flight_paths.png (and
    planner_sweeps.png with ``sweeps``, devices_x_channels.png with ``grid``) in ``out_dir``;
    returns the report path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        reference = results.get(REFERENCE_LABEL)
        extra = ["share_of_reference"] if reference is not None else []
        writer.writerow(["method", "layout", *METRICS, *extra])
        for label, per in results.items():
            for layout, r in per.items():
                shares = [f"{share_of_reference(r, reference[layout]):.6g}"] if extra else []
                writer.writerow([label, layout, *(f"{r.means[k]:.6g}" for k in METRICS), *shares])
    payload = results_to_json(results)
    if sweeps:
        payload["planner_sweeps"] = sweeps
    if grid:
        payload["grid"] = {"layout": grid_layout, "cells": grid_to_json(grid)}
    write_json(out / "results.json", payload)
    _bar_chart(results, out / "data_per_layout.png")
    _paths(results, out / "flight_paths.png")
    text = ["# IoTCollection-v0 evaluation", "", markdown_table(results), ""]
    text += ["![data per layout](data_per_layout.png)", "", "![flight paths](flight_paths.png)"]
    if sweeps:
        _sweep_plot(sweeps, out / "planner_sweeps.png")
        text += ["", "![planner sweeps](planner_sweeps.png)"]
    if grid:
        _grid_plot(grid, grid_layout, out / "devices_x_channels.png")
        text += ["", grid_table(grid, grid_layout), "",
                 "![devices x channels](devices_x_channels.png)"]  # fmt: skip
    (out / "report.md").write_text("\n".join(text) + "\n")
    return out / "report.md"


# ---------------------------------------------------------------------- the task's protocol
def planner_sweeps(layouts: tuple[str, ...], episodes: int, device: str = "cpu"):
    """The planner's mean data collected against ``num_channels`` (1-5) and ``num_devices``
    (5-20) over ``layouts``: ``{parameter: {value: bits}}``."""
    from uavrl.controllers.iot_planner import IoTPlannerPolicy

    factory = IoTPlannerPolicy.for_task
    return {
        "num_channels": sweep(factory, "num_channels", (1, 2, 3, 4, 5), layouts, episodes, device),
        "num_devices": sweep(factory, "num_devices", (5, 10, 15, 20), layouts, episodes, device),
    }


def _integers(text: str, flag: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated integers, got {text!r}") from None


class LayoutProtocol:
    """``uavrl eval iot-collection``: data collected per device layout
    (:class:`uavrl.eval.protocol.EvalProtocol`)."""

    def add_arguments(self, parser) -> None:
        parser.add_argument(
            "--layouts",
            default="A,B,C,D",
            help="comma-separated: A,B,C,D,random, or the families uniform,clustered,line,"
            "s-curve,arc,ring (arc and ring are held out of training)",
        )
        parser.add_argument("--episodes", type=int, default=16, help="episodes per layout")
        parser.add_argument(
            "--sweeps",
            action="store_true",
            help="add the planner's data vs channels and vs devices figure to the report",
        )
        parser.add_argument(
            "--reference",
            default="none",
            choices=REFERENCES,
            help="optimised: optimise a flight per evaluation scene (cached) and report every "
            "method as %% of it",
        )
        parser.add_argument(
            "--reference-generations",
            type=int,
            default=120,
            help="CMA-ES generations of the optimised reference",
        )
        parser.add_argument(
            "--grid",
            action="store_true",
            help="add the planner against the optimised reference over devices x channels "
            "(a heat map; one reference per cell, cached)",
        )
        parser.add_argument("--grid-layout", default="uniform", help="layout of the grid")
        parser.add_argument(
            "--grid-devices", default="5,10,15,20", help="device counts N of the grid"
        )
        parser.add_argument(
            "--grid-channels", default="1,2,3,4,5", help="channel counts K of the grid"
        )

    def config_from_args(self, args) -> IoTEvalConfig:
        layouts = tuple(v.strip() for v in args.layouts.split(",") if v.strip())
        return IoTEvalConfig(
            layouts=layouts,
            episodes=args.episodes,
            device=args.device,
            sweeps=args.sweeps,
            reference=args.reference,
            reference_generations=args.reference_generations,
            grid=args.grid,
            grid_layout=args.grid_layout,
            grid_devices=_integers(args.grid_devices, "--grid-devices"),
            grid_channels=_integers(args.grid_channels, "--grid-channels"),
        ).validate()

    def __init__(self) -> None:
        self._references: dict[Any, dict[str, LayoutResult]] = {}
        self._any_count: dict[str, tuple[Policy, dict[str, Any]]] = {}

    def evaluate(self, policy, config: IoTEvalConfig, progress: bool) -> dict[str, Any]:
        """The policy on every layout; with ``reference="optimised"`` also the optimised
        reference for the policy's task (computed once per task and config, first in the
        results)."""
        own = evaluate_layouts(policy.policy, policy.env_kwargs, config, policy.label, progress)
        if getattr(policy.policy, "any_counts", False):  # flown on every cell of --grid
            self._any_count[policy.label] = (policy.policy, dict(policy.env_kwargs))
        if config.reference == "none":
            return {policy.label: own}
        kwargs = reference_env_kwargs(policy.env_kwargs)
        task = config_to_dict(parse_config(kwargs))
        key = (config, json.dumps(task, sort_keys=True, default=str))
        if key not in self._references:
            self._references[key] = evaluate_reference(kwargs, config, progress)
        return {REFERENCE_LABEL: self._references[key], policy.label: own}

    def markdown(self, results, config: IoTEvalConfig) -> str:
        return markdown_table(results)

    def to_json(self, results, config: IoTEvalConfig) -> dict[str, Any]:
        return results_to_json(results)

    def write_report(self, results, config: IoTEvalConfig, out_dir) -> Path:
        sweeps = None
        if config.sweeps:
            sweeps = planner_sweeps(config.layouts, config.episodes, config.device)
        labels = set(results)
        mine = {k: v for k, v in self._any_count.items() if k in labels}
        grid = evaluate_grid(config, policies=mine) if config.grid else None
        return write_report(results, out_dir, sweeps, grid, config.grid_layout)

    def demo(self, options) -> Path:
        """The planner and the shipped hybrid policies on layouts A-D."""
        from uavrl.eval.policies import shipped_names
        from uavrl.eval.protocol import run_evaluation

        names = [n for n in ("lstm-hppo", "mlp-hppo", "ddpg-greedy") if n in shipped_names()]
        specs = ["planner", *(f"shipped:{n}" for n in names)]
        config = IoTEvalConfig(device=options.device)
        print(f"\n== IoT data collection: {', '.join(specs)} on layouts A-D, {config.episodes} "
              "episodes each")  # fmt: skip
        results = run_evaluation(self, "iot-collection", specs, config, options.device)
        report = write_report(results, options.out_dir)
        print(markdown_table(results))
        print(f"\nreport, CSV and plots: {report.parent}/")
        return report


PROTOCOL = LayoutProtocol()
