"""Soak: every registered task at 256 envs, flown with random and with bang-bang legal actions
in each of its modes, checked at every step (issue 12, item 5).

What is checked at every batched step of every run: the observation (and ``info["final_obs"]``,
and the landing task's privileged ``info["state"]`` / ``info["final_state"]``) has the space's
shape and dtype, is finite and lies inside the space's bounds (a vectorised form of
``space.contains``); the reward and ``info["cost"]`` are finite, ``(num_envs,)``, the cost
``>= 0``; ``terminated`` and ``truncated`` never both hold and ``info["_episode"]`` is exactly
their union. At the end: every row finished at least one episode, and each row's finished
episode lengths plus its running length add up to the steps flown (the autoreset restarted the
row in the step it finished, every time).

Actions (a fixed seed per run, :attr:`SoakRun.seed`). In every run rows ``[0, 128)`` fly
**random** legal actions (each Box entry uniform in its bounds, drawn afresh every step) and
rows ``[128, 256)`` fly **bang-bang** actions (each Box entry at its low or its high bound,
drawn at random every step), so both kinds share one batched env and the soak costs half what
two runs would. The IoT task's Dict action: its ``"path"`` Box is random or bang-bang by row
as above, and its ``"allocation"`` is uniform over ``[0, D]`` on every channel in both kinds
(``D`` is the idle value; several channels picking one device exercise the conflict rule).
The rows are independent, so each half is a soak of its own kind.

Runs (the "20k steps" of the issue, read per run: 256 envs x at least 80 batched steps, i.e.
at least 20,480 agent steps, and enough batched steps that every row ends an episode; where
the default episode is longer than that budget allows it is shortened, as listed):

=================  ====================================  =========================  =====
task               modes (one run each)                  episode, shortened from    steps
=================  ====================================  =========================  =====
urban-pursuit      control_mode velocity, raw            120 steps (4 s); 600       130
attitude-tracking  each ChangePreset (8)                 2.4 s = 120 steps, steps   130
                                                         at 0.6 / 1.4 s; 20 s
runway-landing     each ActionMode, each                 max_time 8 s = 80 steps;   90
                   ObservationMode (4 runs,              90 s
                   LANDING_MODES), camera 8 x 8,
                   compile off
iot-collection     each AllocationMode x layout mixed    max_flight_time 80 s = 80  90
                   (A-D, one per episode) and random     steps, energy 7200 J
                   (2 x 2)                               (reserve 720 J); 200 s,
                                                         18 kJ (1800 J)
=================  ====================================  =========================  =====

The IoT energy is scaled down with the flight time so that running out of energy (and the
reserve's cost) still happens within an episode. The truncation bound (or, for IoT, the
flight-time limit) guarantees that every row finishes within its first episode's steps; the
10 steps beyond it fly every row on after its autoreset. Physics, sensors and every other
field keep their defaults. torch runs on one intra-op thread here: the tensors are small and a
second thread on a loaded 2-core machine makes each step several times slower.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import uavrl
from uavrl.tasks.attitude_tracking import ChangePreset
from uavrl.tasks.iot_collection import AllocationMode, Layout
from uavrl.tasks.runway_landing import OBS_CLIP, STATE_DIM, ActionMode, ObservationMode
from uavrl.tasks.urban_pursuit import ControlMode

NUM_ENVS = 256
RANDOM_ROWS = slice(0, NUM_ENVS // 2)
BANG_BANG_ROWS = slice(NUM_ENVS // 2, NUM_ENVS)
SEED = 20_261_217
AFTER_LAST_END = 10
"""Batched steps flown beyond the longest possible episode."""


@dataclass(frozen=True)
class SoakRun:
    task: str
    mode: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    episode_steps: int = 0
    """The longest episode of this run's config, in agent steps."""

    @property
    def steps(self) -> int:
        return self.episode_steps + AFTER_LAST_END

    @property
    def id(self) -> str:
        return f"{self.task}-{self.mode}"

    @property
    def seed(self) -> int:
        """Fixed, and different for each run (so that modes that fly alike still see
        different starts and actions)."""
        return zlib.crc32(self.id.encode(), SEED)  # in [0, 2**32)


URBAN = dict(max_episode_steps=120)
ATTITUDE = dict(episode_time=2.4, first_step_time=0.6, second_step_time=1.4)
LANDING = dict(max_time=8.0, camera_width=8, camera_height=8)
#: Each ActionMode and each ObservationMode, the state observation under both action maps.
#: The observation mode does not change the flight (the true state is checked in every mode
#: as ``info["state"]``), so the rest of the 2 x 3 product would repeat the same physics.
LANDING_MODES = (
    (ActionMode.TRIM, ObservationMode.IMAGE),
    (ActionMode.ABSOLUTE, ObservationMode.IMAGE_PROPRIO),
    (ActionMode.TRIM, ObservationMode.STATE),
    (ActionMode.ABSOLUTE, ObservationMode.STATE),
)
IOT = dict(max_flight_time=80.0, initial_energy=7_200.0, energy_reserve=720.0)

RUNS = (
    [SoakRun("urban-pursuit", m.value, {**URBAN, "control_mode": m}, 120) for m in ControlMode]
    + [SoakRun("attitude-tracking", c.value, {**ATTITUDE, "change": c}, 120) for c in ChangePreset]
    + [
        SoakRun(
            "runway-landing",
            f"{a.value}-{o.value}",
            {**LANDING, "action_mode": a, "observation": o},
            80,
        )
        for a, o in LANDING_MODES
    ]
    + [
        SoakRun(
            "iot-collection",
            f"{m.value}-{layout.value}",
            {**IOT, "allocation_mode": m, "layout": layout},
            80,
        )
        for m in AllocationMode
        for layout in (Layout.MIXED, Layout.RANDOM)  # mixed flies A-D, one per episode
    ]
)


def test_soak_runs_cover_every_task():
    """Smoke test of the table above: every registered task has a run."""
    assert {run.task for run in RUNS} == {task.name for task in uavrl.all_tasks()}


pytestmark = pytest.mark.usefixtures("single_torch_thread")


# ---------------------------------------------------------------------- actions
def _box_action(space: gym.spaces.Box, rng: np.random.Generator, n: int) -> torch.Tensor:
    """Random rows then bang-bang rows (module docstring) of the Box ``space``."""
    low = np.broadcast_to(space.low, (n, *space.shape)).astype(np.float64)
    high = np.broadcast_to(space.high, (n, *space.shape)).astype(np.float64)
    u = rng.random((n, *space.shape))
    action = low + (high - low) * u
    action[BANG_BANG_ROWS] = np.where(u < 0.5, low, high)[BANG_BANG_ROWS]
    return torch.from_numpy(np.clip(action, low, high).astype(space.dtype))


def _action(space: gym.spaces.Space, rng: np.random.Generator, n: int) -> Any:
    if isinstance(space, gym.spaces.Box):
        return _box_action(space, rng, n)
    if isinstance(space, gym.spaces.MultiDiscrete):
        return torch.from_numpy(rng.integers(0, space.nvec, size=(n, *space.shape)))
    if isinstance(space, gym.spaces.Dict):
        return {key: _action(sub, rng, n) for key, sub in space.spaces.items()}
    raise TypeError(f"no soak actions for {space}")


# ---------------------------------------------------------------------- checks
def _kind(row: int) -> str:
    return "random" if row < BANG_BANG_ROWS.start else "bang-bang"


def _rows(bad: torch.Tensor) -> str:
    rows = bad.nonzero().squeeze(-1)[:5].tolist()
    return ", ".join(f"{r} ({_kind(r)})" for r in rows)


def _check_box(x: Any, space: gym.spaces.Box, what: str, step: int) -> None:
    """``space.contains`` for each row of the batch ``x``, vectorised, with a message naming
    the rows, their action kind, the entries and their bounds."""
    assert isinstance(x, torch.Tensor), f"{what} at step {step}: {type(x).__name__}"
    assert tuple(x.shape) == (NUM_ENVS, *space.shape), f"{what} at step {step}: {x.shape}"
    assert x.dtype == torch.from_numpy(np.zeros(0, space.dtype)).dtype, (
        f"{what} at step {step}: dtype {x.dtype}, space {space.dtype}"
    )
    flat = x.reshape(NUM_ENVS, -1)
    if flat.dtype.is_floating_point:
        finite = torch.isfinite(flat)
        assert bool(finite.all()), (
            f"{what} not finite at step {step}, rows {_rows(~finite.all(-1))}, entries "
            f"{(~finite).any(0).nonzero().squeeze(-1).tolist()[:8]}"
        )
    low = torch.from_numpy(np.broadcast_to(space.low, space.shape).reshape(-1).copy())
    high = torch.from_numpy(np.broadcast_to(space.high, space.shape).reshape(-1).copy())
    inside = (flat >= low.to(flat.dtype)) & (flat <= high.to(flat.dtype))
    if not bool(inside.all()):
        row = int((~inside.all(-1)).nonzero()[0])
        cols = (~inside[row]).nonzero().squeeze(-1)[:8]
        detail = ", ".join(
            f"[{c}]={float(flat[row, c]):.6g} not in [{float(low[c]):.6g}, {float(high[c]):.6g}]"
            for c in cols.tolist()
        )
        raise AssertionError(
            f"{what} outside its space at step {step}, rows {_rows(~inside.all(-1))}; "
            f"row {row}: {detail}"
        )


def _check_obs(x: Any, space: gym.spaces.Space, what: str, step: int) -> None:
    if isinstance(space, gym.spaces.Dict):
        assert isinstance(x, dict) and set(x) == set(space.spaces), f"{what} keys at {step}"
        for key, sub in space.spaces.items():
            _check_obs(x[key], sub, f"{what}[{key!r}]", step)
    else:
        _check_box(x, space, what, step)


def _check_signal(x: Any, what: str, step: int) -> None:
    assert isinstance(x, torch.Tensor) and tuple(x.shape) == (NUM_ENVS,), f"{what} at {step}"
    assert x.dtype.is_floating_point, f"{what} at step {step}: dtype {x.dtype}"
    finite = torch.isfinite(x)
    assert bool(finite.all()), f"{what} not finite at step {step}, rows {_rows(~finite)}"


# ---------------------------------------------------------------------- the soak
@pytest.mark.slow
@pytest.mark.parametrize("run", RUNS, ids=lambda run: run.id)
def test_soak(run: SoakRun):
    env = uavrl.get_task(run.task).env_class(num_envs=NUM_ENVS, **run.kwargs)
    assert env.max_episode_steps >= run.episode_steps  # IoT: one above its flight-time limit
    obs_space, act_space = env.single_observation_space, env.single_action_space
    state_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (STATE_DIM,), dtype=np.float32)
    rng = np.random.default_rng(run.seed)
    obs, info = env.reset(seed=run.seed)
    _check_obs(obs, obs_space, "first obs", 0)

    finished = torch.zeros(NUM_ENVS, dtype=torch.long)
    finished_length = torch.zeros(NUM_ENVS, dtype=torch.long)
    terminations = torch.zeros(NUM_ENVS, dtype=torch.long)
    for step in range(1, run.steps + 1):
        obs, reward, terminated, truncated, info = env.step(_action(act_space, rng, NUM_ENVS))
        _check_obs(obs, obs_space, "obs", step)
        _check_obs(info["final_obs"], obs_space, 'info["final_obs"]', step)
        if "state" in info:
            _check_box(info["state"], state_space, 'info["state"]', step)
            _check_box(info["final_state"], state_space, 'info["final_state"]', step)
        _check_signal(reward, "reward", step)
        cost = info["cost"]
        _check_signal(cost, 'info["cost"]', step)
        assert bool((cost >= 0).all()), f"negative cost at step {step}, rows {_rows(cost < 0)}"
        both = terminated & truncated
        assert not bool(both.any()), f"terminated and truncated at step {step}: {_rows(both)}"
        done = terminated | truncated
        if "_episode" in info:
            assert torch.equal(info["_episode"], done), f"_episode != done at step {step}"
            length = info["episode"]["length"]
            _check_signal(info["episode"]["return"], 'episode["return"]', step)
            finished_length += torch.where(done, length, 0)
        else:
            assert not bool(done.any()), f"episodes ended without info['_episode'] at {step}"
        finished += done.long()
        terminations += terminated.long()

    assert bool((finished > 0).all()), f"rows that never finished: {_rows(finished == 0)}"
    # same-step autoreset: every finished episode's steps plus the running one are all steps
    accounted = finished_length + env.episode_length.cpu()
    assert bool((accounted == run.steps).all()), (
        f"lost steps in rows {_rows(accounted != run.steps)}"
    )
    for kind, rows in (("random", RANDOM_ROWS), ("bang-bang", BANG_BANG_ROWS)):
        print(
            f"SOAK {run.id} {kind}: {run.steps} steps x {rows.stop - rows.start} envs, "
            f"{int(finished[rows].sum())} episodes ({int(terminations[rows].sum())} terminated)"
        )
