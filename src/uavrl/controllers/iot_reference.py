"""A near-optimal reference for ``uavrl/IoTCollection-v0``: a flight schedule optimised per scene.

"95 % of the planner" says little when the learned policy already beats the planner on some
layouts. This module gives every evaluation scene (device positions and data volumes) its own
optimised flight, so that every method can be reported as a fraction of what is achievable
under the task's dynamics, limits and energy.

What is optimised. A *schedule* per scene: which devices to visit and in what order, how long
to circle each one (its dwell time, s), and where the circle's centre sits relative to the
device (a shift of up to ``shift_scale`` m, so that one circle can serve two devices). The
schedule is flown by :class:`IoTSchedulePolicy`: the planner's guidance
(:mod:`uavrl.controllers.iot_planner`: the same steering, speeds, homing rule and greedy
channel allocation, inside every mission limit), with the planner's tour and give-up rule
replaced by the schedule. It acts through the task's own observation and action, with the
task's data visibility, so it flies exactly what an agent could fly; only its plan was made
offline with the scene known.

How. CMA-ES (:mod:`uavrl.algos.cmaes`) over ``4 D`` numbers per scene: a sort key per device
(the order), a dwell parameter per device (``<= 0``: skip the device; else
``dwell_scale * u`` s) and a 2-D shift per device. The search starts at the planner's tour
(2-opt, :func:`~uavrl.controllers.iot_planner.plan_tour`) with ``initial_dwell`` s per device
and no shift. Every candidate is flown in the real env: all scenes x restarts x population in
one batched :class:`~uavrl.tasks.iot_collection.IoTCollectionEnv` (reset option ``scene``),
and its cost is ``-data_fraction`` plus penalties for not reaching the destination, for any
limit violation and for falling below the energy reserve, so the reference is a feasible
flight. The best candidate seen over all generations and restarts is the reference.

How close to optimal. A black-box search gives no certificate; two measures are reported
with every result (:class:`ReferenceResult`): ``restart_spread``, the gap in data fraction
between independent restarts (searches that agree suggest the optimum of this schedule
family is found), and ``upper_bound``, a relaxation no flight can beat: each device can give
at most its data, and at most ``rate_max * (W - t_in - t_out)`` where ``t_in`` (``t_out``) is
the least time to fly from the start into its link range (from its link range to the
destination) at the airframe's top speed; all together at most ``K rate_max W``. ``W`` is the
longest flight the limits allow: the flight time, or the energy above the reserve (plus the
kinetic energy that slowing to the minimum speed returns) over the least level-flight power,
whichever is shorter. The bound is loose where travel limits the data (it knows nothing of
the tour), and exact where the reference collects everything: a scene at the bound is solved
optimally, and the reports count those scenes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavrl.algos.cmaes import cmaes_ask, cmaes_init, cmaes_tell, default_population
from uavrl.controllers.iot_planner import IoTPlannerPolicy, PlannerConfig, plan_tour
from uavrl.core.jsonio import write_json
from uavrl.core.policy import reset_state
from uavrl.core.progress import progress_bar
from uavrl.sensors.radio import achievable_rate
from uavrl.tasks.iot_collection import IoTCollectionConfig, IoTCollectionEnv, IoTScene, parse_config


@dataclass(frozen=True)
class ReferenceConfig:
    """Settings of the reference optimisation."""

    generations: int = 120
    """CMA-ES generations per search."""
    population: int | None = None
    """Candidates per generation; None = CMA-ES's default 4 + 3 ln(4 D)."""
    restarts: int = 2
    """Independent searches per scene (run side by side); their agreement is reported."""
    sigma0: float = 0.25
    """Initial CMA-ES step size, in the units of the parameters (keys, dwell, shift)."""
    initial_dwell: float = 20.0
    """Dwell time per device of the starting schedule (s)."""
    dwell_scale: float = 40.0
    """Seconds of dwell per unit of the dwell parameter."""
    shift_scale: float = 200.0
    """Largest shift of a circle's centre from its device (m); below the link range's
    horizontal reach at the task's altitude, so the device is in range at the centre."""
    miss_penalty: float = 2.0
    """Cost added for not reaching the destination (data fractions are in [0, 1])."""
    limit_penalty: float = 1.0
    """Cost added for any limit violation or for falling below the energy reserve."""
    seed: int = 0
    """Seed of the searches' random draws."""

    def validate(self) -> ReferenceConfig:
        for name in ("generations", "restarts"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.population is not None and (
            isinstance(self.population, bool)
            or not isinstance(self.population, int)
            or self.population < 2
        ):
            raise ValueError(f"population must be None or an integer >= 2, got {self.population!r}")
        for name in ("sigma0", "initial_dwell", "dwell_scale", "shift_scale"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        return self


# ---------------------------------------------------------------------------- schedules
@dataclass(frozen=True)
class Schedule:
    """Flight schedules of ``N`` scenes with ``D`` devices.

    ``order`` (N, D) int64: device indices in visit order, -1 padded (skipped devices are not
    listed); ``dwell`` (N, D) s each device may be circled; ``shift`` (N, D, 2) m (north,
    east) from each device to its circle's centre.
    """

    order: torch.Tensor
    dwell: torch.Tensor
    shift: torch.Tensor

    def to_json(self) -> dict[str, Any]:
        return {
            "order": self.order.tolist(),
            "dwell": self.dwell.tolist(),
            "shift": self.shift.tolist(),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Schedule:
        return cls(
            torch.tensor(data["order"], dtype=torch.long),
            torch.tensor(data["dwell"], dtype=torch.float32),
            torch.tensor(data["shift"], dtype=torch.float32),
        )


def decode(params: torch.Tensor, config: ReferenceConfig) -> Schedule:
    """Schedules from search parameters ``(N, 4 D)``: keys ``[0:D]`` (lower first), dwell
    parameters ``[D:2D]`` (``<= 0`` skips the device), shifts ``[2D:4D]`` (device-major
    north/east, scaled by ``shift_scale`` and limited to that norm)."""
    n, width = params.shape
    d = width // 4
    keys, u = params[:, :d], params[:, d : 2 * d]
    raw = params[:, 2 * d :].reshape(n, d, 2)
    visited = u > 0
    order = torch.where(visited, keys, math.inf).argsort(dim=1, stable=True)
    listed = torch.arange(d)[None, :] < visited.sum(dim=1, keepdim=True)
    shift = config.shift_scale * raw / raw.norm(dim=-1, keepdim=True).clamp_min(1.0)
    return Schedule(
        order=torch.where(listed, order, -1),
        dwell=(u.clamp_min(0.0) * config.dwell_scale).float(),
        shift=shift.float(),
    )


def initial_params(
    positions: torch.Tensor, task: IoTCollectionConfig, config: ReferenceConfig
) -> torch.Tensor:
    """The search's start for each scene ``(S, D, 2)``: the planner's tour as sort keys, the
    initial dwell on every device, no shifts; ``(S, 4 D)`` float64."""
    s, d = positions.shape[:2]
    out = torch.zeros(s, 4 * d, dtype=torch.float64)
    start, end = np.asarray(task.start), np.asarray(task.destination)
    for row in range(s):
        tour = plan_tour(start, positions[row].double().numpy(), end)
        out[row, torch.as_tensor(tour)] = torch.arange(d, dtype=torch.float64) / d
    out[:, d : 2 * d] = config.initial_dwell / config.dwell_scale
    return out


class IoTSchedulePolicy(IoTPlannerPolicy):
    """The planner's guidance flying a given :class:`Schedule`, row ``i`` of the batch on
    schedule ``i`` (a :class:`~uavrl.core.policy.Policy` for ``N`` sub-envs)."""

    def __init__(self, schedule: Schedule, config: PlannerConfig | None = None) -> None:
        super().__init__(config)
        d = self.task.num_devices
        if schedule.order.shape[1] != d:
            raise ValueError(
                f"the schedule is for {schedule.order.shape[1]} devices, the task has {d}"
            )
        self.schedule = schedule

    @classmethod
    def for_task(cls, schedule: Schedule, env_kwargs: Mapping[str, Any] | None = None):
        return cls(schedule, PlannerConfig(config=parse_config(env_kwargs or {})))

    def initial_state(self, num_envs: int):
        if num_envs != self.schedule.order.shape[0]:
            raise ValueError(
                f"this policy flies {self.schedule.order.shape[0]} schedules, one per "
                f"sub-env; got {num_envs} sub-envs"
            )
        return super().initial_state(num_envs)

    def _plan(self, known, parts, rows: torch.Tensor, order: torch.Tensor) -> None:
        order[rows] = self.schedule.order[rows]

    def _dwell_limit(self, share: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return self.schedule.dwell.gather(1, target[:, None]).squeeze(1)

    def _loiter_shift(self, target: torch.Tensor) -> torch.Tensor:
        rows = torch.arange(target.shape[0])
        return self.schedule.shift[rows, target]


# ---------------------------------------------------------------------------- flying
EPISODE_KEYS = (
    "data_fraction",
    "reached_destination",
    "speed_violations",
    "acceleration_violations",
    "below_reserve",
    "energy_used_j",
)


def fly_policy(
    make_policy: Callable[[IoTCollectionConfig], Any],
    positions: torch.Tensor,
    data_bits: torch.Tensor,
    env_kwargs: Mapping[str, Any],
) -> dict[str, torch.Tensor]:
    """Fly ``make_policy(task config)`` on each scene (``positions`` (N, D, 2) m,
    ``data_bits`` (N, D)) for one episode in one batched env; the episode metrics
    ``{key: (N,)}`` of :data:`EPISODE_KEYS`."""
    n = positions.shape[0]
    env = IoTCollectionEnv(num_envs=n, **env_kwargs)
    obs, _ = env.reset(seed=0, options={"scene": IoTScene(positions, data_bits)})
    policy = make_policy(env.config)
    state = policy.initial_state(n)
    done = torch.zeros(n, dtype=torch.bool)
    out = {key: torch.zeros(n, dtype=torch.float64) for key in EPISODE_KEYS}
    for _ in range(env.config.max_steps + 1):
        action, state = policy.act(obs, state)
        obs, _, _, _, info = env.step(action)
        if "episode" in info:
            first = info["_episode"] & ~done
            for key in EPISODE_KEYS:
                out[key] = torch.where(first, info["episode"][key].double(), out[key])
            done |= info["_episode"]
            state = reset_state(policy, state, info["_episode"])
        if bool(done.all()):
            break
    return out


def fly(
    schedule: Schedule,
    positions: torch.Tensor,
    data_bits: torch.Tensor,
    env_kwargs: Mapping[str, Any],
) -> dict[str, torch.Tensor]:
    """Fly each row's schedule on its scene (see :func:`fly_policy`)."""
    return fly_policy(
        lambda task: IoTSchedulePolicy(schedule, PlannerConfig(config=task)),
        positions,
        data_bits,
        env_kwargs,
    )


def schedule_cost(metrics: Mapping[str, torch.Tensor], config: ReferenceConfig) -> torch.Tensor:
    """Cost to minimise (N,): ``-data_fraction``, plus ``miss_penalty`` without arrival and
    ``limit_penalty`` for any violation or time below the energy reserve."""
    violated = (
        (metrics["speed_violations"] > 0)
        | (metrics["acceleration_violations"] > 0)
        | (metrics["below_reserve"] > 0)
    )
    return (
        -metrics["data_fraction"]
        + config.miss_penalty * (1.0 - metrics["reached_destination"])
        + config.limit_penalty * violated.double()
    )


# ---------------------------------------------------------------------------- optimising
@dataclass(frozen=True)
class ReferenceResult:
    """The optimised reference of ``S`` scenes."""

    schedule: Schedule
    """The best schedule of each scene."""
    data_fraction: list[float]
    """Its data fraction per scene (flown in the search's batch)."""
    restart_fractions: list[list[float]]
    """(S, restarts): the best feasible data fraction of each restart (nan if none)."""
    feasible: list[bool]
    """Whether the best schedule reaches the destination within every limit."""
    upper_bound: list[float]
    """The relaxation bound of the module docstring, per scene (fraction of all data)."""
    planner_fraction: list[float]
    """The planner's data fraction on the same scenes (its own tour and dwell rule)."""
    config: dict[str, Any]
    """The :class:`ReferenceConfig` that made it."""

    @property
    def restart_spread(self) -> list[float]:
        """Gap between the best and the worst restart, per scene (fraction of all data)."""
        return [max(r) - min(r) for r in self.restart_fractions]

    def to_json(self) -> dict[str, Any]:
        return {
            "schedule": self.schedule.to_json(),
            "data_fraction": self.data_fraction,
            "restart_fractions": self.restart_fractions,
            "feasible": self.feasible,
            "upper_bound": self.upper_bound,
            "planner_fraction": self.planner_fraction,
            "config": self.config,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ReferenceResult:
        return cls(
            Schedule.from_json(data["schedule"]),
            list(data["data_fraction"]),
            [list(r) for r in data["restart_fractions"]],
            list(data["feasible"]),
            list(data["upper_bound"]),
            list(data["planner_fraction"]),
            dict(data["config"]),
        )


def upper_bound(
    positions: torch.Tensor, data_bits: torch.Tensor, task: IoTCollectionConfig
) -> torch.Tensor:
    """The relaxation bound of the module docstring: (S,) fraction of all data no flight can
    exceed. ``rate_max`` is the single-channel rate directly above a device; ``t_in`` and
    ``t_out`` use the horizontal link reach and the airframe's top speed, with no turns."""
    from uavrl.physics.kinematic import load_kinematic_params, min_power

    aircraft = load_kinematic_params(task.aircraft)
    kinetic = 0.5 * aircraft.mass * (task.initial_speed**2 - aircraft.min_speed**2)
    energy_time = (task.initial_energy - task.energy_reserve + kinetic) / min_power(aircraft)
    longest = min(task.max_flight_time, energy_time)
    overhead = torch.tensor([[0.0, 0.0, -task.altitude]])
    rate_max = float(achievable_rate(overhead, torch.zeros(1, 1, 3), task.radio)[0, 0])
    reach = math.sqrt(max(task.max_link_distance**2 - task.altitude**2, 0.0))
    start = torch.tensor(task.start, dtype=torch.float64)
    end = torch.tensor(task.destination, dtype=torch.float64)
    xy = positions.double()
    t_in = ((xy - start).norm(dim=-1) - reach).clamp_min(0.0) / aircraft.max_speed
    # reaching the destination means coming within destination_radius of it
    t_out = ((xy - end).norm(dim=-1) - reach - task.destination_radius).clamp_min(0.0)
    t_out = t_out / aircraft.max_speed
    window = (longest - t_in - t_out).clamp_min(0.0)
    per_device = torch.minimum(data_bits.double(), rate_max * window)
    total = data_bits.double().sum(dim=1)
    channels = task.num_channels * rate_max * longest
    return torch.minimum(per_device.sum(dim=1), torch.full_like(total, channels)) / total


def planner_fractions(
    positions: torch.Tensor, data_bits: torch.Tensor, env_kwargs: Mapping[str, Any]
) -> torch.Tensor:
    """The planner's data fraction on each scene (S,), flown in one batch."""
    metrics = fly_policy(
        lambda task: IoTPlannerPolicy(PlannerConfig(config=task)), positions, data_bits, env_kwargs
    )
    return metrics["data_fraction"]


def optimise_reference(
    positions: torch.Tensor,
    data_bits: torch.Tensor,
    env_kwargs: Mapping[str, Any] | None = None,
    config: ReferenceConfig | None = None,
    progress: bool = True,
) -> ReferenceResult:
    """Optimise a schedule for each scene (``positions`` (S, D, 2) m, ``data_bits`` (S, D)).

    All ``S x restarts`` searches advance together; each generation flies
    ``S x restarts x population`` candidates in one batched env.
    """
    config = (config or ReferenceConfig()).validate()
    env_kwargs = dict(env_kwargs or {})
    task = parse_config(env_kwargs)
    positions = torch.as_tensor(positions, dtype=torch.float32)
    data_bits = torch.as_tensor(data_bits, dtype=torch.float64)
    s, d = positions.shape[:2]
    r = config.restarts
    population = config.population or default_population(4 * d)
    start = initial_params(positions, task, config).repeat_interleave(r, dim=0)  # (S r, 4 D)
    state = cmaes_init(start, config.sigma0, population)
    gen = torch.Generator().manual_seed(config.seed)
    # every candidate row flies its scene: problem p = scene p // r
    row_positions = positions.repeat_interleave(r * population, dim=0)
    row_data = data_bits.repeat_interleave(r * population, dim=0)

    # the starting schedule is the first best: the reference is never worse than its start
    flown = fly(decode(start, config), positions.repeat_interleave(r, 0),
                data_bits.repeat_interleave(r, 0), env_kwargs)  # fmt: skip
    best_cost = schedule_cost(flown, config)
    best_params = start.clone()
    for _ in progress_bar(
        range(config.generations), desc="reference", disable=not progress, leave=False
    ):
        candidates = cmaes_ask(state, gen)  # (S r, lambda, 4 D)
        flat = candidates.reshape(-1, 4 * d)
        cost = schedule_cost(fly(decode(flat, config), row_positions, row_data, env_kwargs),
                             config).reshape(s * r, population)  # fmt: skip
        state = cmaes_tell(state, candidates, cost)
        gen_best, index = cost.min(dim=1)
        better = gen_best < best_cost
        best_cost = torch.where(better, gen_best, best_cost)
        chosen = candidates[torch.arange(s * r), index]
        best_params = torch.where(better[:, None], chosen, best_params)

    per_restart = best_cost.reshape(s, r)
    winner = per_restart.argmin(dim=1)
    params = best_params.reshape(s, r, -1)[torch.arange(s), winner]
    schedule = decode(params, config)
    metrics = fly(schedule, positions, data_bits, env_kwargs)
    feasible = schedule_cost(metrics, config) <= -metrics["data_fraction"] + 1e-12
    # a restart's best cost is -fraction when feasible; otherwise it has no feasible flight
    restart_fractions = torch.where(per_restart <= 0, -per_restart, math.nan)
    return ReferenceResult(
        schedule=schedule,
        data_fraction=metrics["data_fraction"].tolist(),
        restart_fractions=restart_fractions.tolist(),
        feasible=feasible.tolist(),
        upper_bound=upper_bound(positions, data_bits, task).tolist(),
        planner_fraction=planner_fractions(positions, data_bits, env_kwargs).tolist(),
        config=asdict(config),
    )


# ---------------------------------------------------------------------------- cache
def default_cache_dir() -> Path:
    """``$UAVRL_CACHE/iot_reference`` or ``~/.cache/uavrl/iot_reference``."""
    root = os.environ.get("UAVRL_CACHE") or Path.home() / ".cache" / "uavrl"
    return Path(root) / "iot_reference"


def cache_key(
    positions: torch.Tensor,
    data_bits: torch.Tensor,
    env_kwargs: Mapping[str, Any],
    config: ReferenceConfig,
) -> str:
    """A hash of everything the reference depends on: the scenes, the task and the search."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(positions.float().numpy()).tobytes())
    digest.update(np.ascontiguousarray(data_bits.double().numpy()).tobytes())
    task = parse_config(env_kwargs)
    digest.update(json.dumps(asdict(task), sort_keys=True, default=str).encode())
    digest.update(json.dumps(asdict(config), sort_keys=True).encode())
    return digest.hexdigest()[:24]


def cached_reference(
    positions: torch.Tensor,
    data_bits: torch.Tensor,
    env_kwargs: Mapping[str, Any] | None = None,
    config: ReferenceConfig | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> tuple[ReferenceResult, Path, bool]:
    """:func:`optimise_reference`, computed once per scenes, task and settings and kept in
    ``cache_dir`` (default :func:`default_cache_dir`): ``(result, file, was_cached)``."""
    config = (config or ReferenceConfig()).validate()
    env_kwargs = dict(env_kwargs or {})
    positions = torch.as_tensor(positions, dtype=torch.float32)
    data_bits = torch.as_tensor(data_bits, dtype=torch.float64)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    file = folder / f"{cache_key(positions, data_bits, env_kwargs, config)}.json"
    if file.exists():
        return ReferenceResult.from_json(json.loads(file.read_text())), file, True
    result = optimise_reference(positions, data_bits, env_kwargs, config, progress)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(file, result.to_json())
    return result, file, False
