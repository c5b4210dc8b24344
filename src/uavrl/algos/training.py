"""Bookkeeping shared by the train loops: env checks, seeding, logging, progress bar,
checkpoints and the :class:`TrainResult`. The loops use them: the off-policy loop of DDPG, TD3
and SAC is :mod:`uavrl.algos.off_policy`; PPO and HPPO have theirs in their modules.

Step counting: a *step* is one transition of one sub-env. One call of ``env.step`` on a batched
env with ``num_envs`` sub-envs advances the count by ``num_envs``, so ``steps``,
``learning_starts``, ``log_every`` and ``checkpoint_every`` are all in transitions (like
Stable-Baselines3's ``total_timesteps``), and a run stops at the first multiple of
``num_envs`` (PPO: of the rollout size) that reaches ``steps``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from uavrl.algos.checkpoint import recover_checkpoint, save_checkpoint
from uavrl.algos.logger import EpisodeStats, RunLogger
from uavrl.core.config import check_field_types
from uavrl.core.progress import progress_bar

CHECKPOINT_DIR = "checkpoint"
SNAPSHOT_DIR = "snapshots"


@dataclass(frozen=True)
class TrainResult:
    """What ``train`` returns.

    Attributes:
        checkpoint: path of the final checkpoint directory, or ``None`` without ``out_dir``.
        env_steps: total env steps (transitions) trained, including those before a resume.
        wall_time_s: wall time of this call.
        env_steps_per_s: env steps of this call divided by its wall time.
        rows: the logged rows (as in ``progress.csv``).
    """

    checkpoint: Path | None
    env_steps: int
    wall_time_s: float
    env_steps_per_s: float
    rows: list[dict[str, float]] = field(default_factory=list)


def env_dims(env: Any) -> tuple[int, int]:
    """``(obs_dim, act_dim)`` of a batched env with flat Box spaces."""
    obs_space, act_space = env.single_observation_space, env.single_action_space
    for name, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"the env's single {name} space must be a 1-D Box, got {space}")
    if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
        raise ValueError(f"the action space must be bounded, got {act_space}")
    return int(obs_space.shape[0]), int(act_space.shape[0])


def env_device(env: Any) -> torch.device:
    return torch.device(getattr(env, "device", "cpu"))


def action_bounds(env: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """The single action space's ``(low, high)`` as tensors on the env's device.

    Agents act in ``[-1, 1]``; the train loops clip to these bounds before ``env.step`` (the env
    rejects out-of-range actions). uavrl tasks use ``[-1, 1]`` action spaces.
    """
    space = env.single_action_space
    device = env_device(env)
    low = torch.as_tensor(space.low, dtype=torch.float32, device=device)
    high = torch.as_tensor(space.high, dtype=torch.float32, device=device)
    return low, high


def make_generator(seed: int, device: torch.device) -> torch.Generator:
    generator = torch.Generator(device=device)
    generator.manual_seed(seed)
    return generator


def _next_multiple(step: int, every: int) -> int:
    """The smallest multiple of ``every`` above ``step``."""
    return (step // every + 1) * every


def check_config(
    config: Any,
    positive: tuple[str, ...] = (),
    unit: tuple[str, ...] = (),
    non_negative: tuple[str, ...] = (),
) -> None:
    """Raise ``ValueError`` naming the first field whose value is not of its annotated type
    (:func:`uavrl.core.config.check_field_types`), or not > 0 (``positive``), in ``[0, 1]``
    (``unit``) or >= 0 (``non_negative``)."""
    check_field_types(config)
    for name in non_negative:
        if not getattr(config, name) >= 0:
            raise ValueError(
                f"{type(config).__name__}.{name} must be >= 0, got {getattr(config, name)}"
            )
    for name in positive:
        if not getattr(config, name) > 0:
            raise ValueError(
                f"{type(config).__name__}.{name} must be > 0, got {getattr(config, name)}"
            )
    for name in unit:
        if not 0.0 <= getattr(config, name) <= 1.0:
            raise ValueError(
                f"{type(config).__name__}.{name} must be in [0, 1], got {getattr(config, name)}"
            )
    if getattr(config, "seed", 0) < 0:
        raise ValueError(f"{type(config).__name__}.seed must be >= 0")


def optimizer_kwargs() -> dict[str, Any]:
    """Adam options: the fused implementation (one kernel for all parameters; CPU and CUDA).
    On the 6 tensors of a 128-128 critic, one CPU thread: 134 us a step against 348 us for the
    multi-tensor (``foreach``) one, about 10 % of a DDPG update (benchmarks/
    bench_train_step.py). A checkpoint written with either loads into the other."""
    return {"fused": True}


class TrainingRun:
    """Counts steps, collects episode statistics, logs rows, drives the progress bar and writes
    checkpoints into ``out_dir/checkpoint``. The train loop calls :meth:`record` after every
    ``env.step``, :meth:`checkpoint_due` / :meth:`save` when it wants, and :meth:`finish`.

    A run folder is append-only history: starting (or resuming at ``start_step``) removes the
    temporaries a killed save left (:func:`~uavrl.algos.checkpoint.recover_checkpoint`) and
    keeps the ``progress.csv`` rows up to ``start_step`` (those past it were logged after the
    checkpoint the run resumes from, by a run that was then killed).
    """

    def __init__(
        self,
        *,
        algo: str,
        config: Any,
        obs_dim: int,
        act_dim: int,
        num_envs: int,
        start_step: int,
        total_steps: int,
        log_every: int,
        checkpoint_every: int,
        out_dir: str | Path | None,
        progress: bool,
        env_id: str | None,
        env_kwargs: dict[str, Any] | None,
        snapshot_every: int = 0,
        obs_shape: tuple[int, ...] | None = None,
    ) -> None:
        try:  # reject unserialisable kwargs before training, not at the first checkpoint
            json.dumps(env_kwargs or {}, allow_nan=False)
        except (TypeError, ValueError) as err:  # ValueError: NaN/inf, not strict JSON
            raise ValueError(f"env_kwargs must be JSON-serialisable: {err}") from err
        self.algo, self.config = algo, config
        self.obs_dim, self.act_dim, self.num_envs = obs_dim, act_dim, num_envs
        self.obs_shape = obs_shape
        self.env_id, self.env_kwargs = env_id, dict(env_kwargs or {})
        self.step = self.start_step = start_step
        self.total_steps = total_steps
        self.log_every, self.checkpoint_every = log_every, checkpoint_every
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.checkpoint_path = self.out_dir / CHECKPOINT_DIR if self.out_dir is not None else None
        self.saved: Path | None = None
        if self.checkpoint_path is not None:
            recover_checkpoint(self.checkpoint_path)
            snapshots = self.out_dir / SNAPSHOT_DIR
            if snapshots.is_dir():
                for snapshot in {p.name.split(".tmp-")[0].split(".old-")[0].lstrip(".")
                                 for p in snapshots.glob(".*")}:  # fmt: skip
                    recover_checkpoint(snapshots / snapshot)
        self.logger = RunLogger(self.out_dir, keep_until=start_step)
        self.stats = EpisodeStats()
        self.metrics: dict[str, torch.Tensor | float] = {}
        self.start_time = time.perf_counter()
        self.next_log = start_step + log_every
        self.next_checkpoint = start_step + checkpoint_every if checkpoint_every > 0 else math.inf
        # Snapshots fall on multiples of snapshot_every, so a resumed run keeps the same grid.
        self.snapshot_every = snapshot_every
        self.next_snapshot = (
            _next_multiple(start_step, snapshot_every) if snapshot_every > 0 else math.inf
        )
        self.bar = progress_bar(
            total=total_steps,
            initial=start_step,
            unit="step",
            disable=not progress,
            dynamic_ncols=True,
            desc=algo,
        )

    def record(self, info: dict[str, Any], metrics: dict[str, Any] | None = None) -> None:
        """Account one batched ``env.step`` (``num_envs`` env steps) and its ``info``."""
        self.step += self.num_envs
        self.stats.update(info)
        if metrics:
            self.metrics = metrics
        self.bar.update(self.num_envs)
        if self.step >= self.next_log:
            self.log_row()
            self.next_log += self.log_every * math.ceil(
                (self.step - self.next_log + 1) / self.log_every
            )

    def log_row(self) -> None:
        elapsed = time.perf_counter() - self.start_time
        row: dict[str, float] = {
            "step": self.step,
            "wall_time_s": elapsed,
            "env_steps_per_s": (self.step - self.start_step) / max(elapsed, 1e-9),
            "episodes": self.stats.total_episodes,
        }
        means = self.stats.pop_means()
        row["episode_return"] = means.pop("episode_return", math.nan)
        row["episode_length"] = means.pop("episode_length", math.nan)
        row.update(means)
        row.update({f"train/{k}": float(v) for k, v in self.metrics.items()})
        self.logger.log(row)
        postfix = {"ret": f"{self.stats.recent_mean('return'):.3g}"}
        if "success" in self.stats.recent:
            postfix["success"] = f"{self.stats.recent_mean('success'):.2f}"
        self.bar.set_postfix(postfix, refresh=False)

    def checkpoint_due(self) -> bool:
        """Whether the loop should call :meth:`save` now: a checkpoint or a snapshot is due
        (a snapshot needs a save, whatever ``checkpoint_every`` is)."""
        due = self.step >= self.next_snapshot
        if self.step >= self.next_checkpoint:
            self.next_checkpoint += self.checkpoint_every * math.ceil(
                (self.step - self.next_checkpoint + 1) / self.checkpoint_every
            )
            due = True
        return due and self.checkpoint_path is not None

    def save(self, modules: dict[str, nn.Module], train_state: dict[str, Any]) -> Path | None:
        """Write the checkpoint (no-op without ``out_dir``); when a snapshot is due, also a
        copy of the weights (no train state) in ``out_dir/snapshots/step_<step>``."""
        if self.checkpoint_path is None:
            return None
        common = {
            "algo": self.algo,
            "config": self.config,
            "modules": modules,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "step": self.step,
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "obs_shape": self.obs_shape,
        }
        self.saved = save_checkpoint(self.checkpoint_path, train_state=train_state, **common)
        if self.step >= self.next_snapshot:
            snapshot = self.checkpoint_path.parent / SNAPSHOT_DIR / f"step_{self.step:09d}"
            save_checkpoint(snapshot, **common)
            self.next_snapshot = _next_multiple(self.step, self.snapshot_every)
        return self.saved

    def close(self) -> None:
        self.bar.close()
        self.logger.close()

    def finish(self) -> TrainResult:
        if not self.logger.rows or self.logger.rows[-1]["step"] != self.step:
            self.log_row()
        self.close()
        elapsed = time.perf_counter() - self.start_time
        return TrainResult(
            checkpoint=self.saved,
            env_steps=self.step,
            wall_time_s=elapsed,
            env_steps_per_s=(self.step - self.start_step) / max(elapsed, 1e-9),
            rows=list(self.logger.rows),
        )


def rng_state(generator: torch.Generator) -> dict[str, torch.Tensor]:
    """RNG states to resume from: the loop's generator and torch's global CPU RNG."""
    return {"generator": generator.get_state(), "torch": torch.get_rng_state()}


def restore_rng_state(generator: torch.Generator, state: dict[str, torch.Tensor]) -> None:
    generator.set_state(state["generator"])
    torch.set_rng_state(state["torch"])


def resume_seed(seed: int, step: int) -> int:
    """Env reset seed on resume: episodes running at save time are not restored; the env is
    reset with a seed derived from the config seed and the step so it does not replay the
    initial states of the first run."""
    return int(np.random.SeedSequence([seed, step]).generate_state(1)[0])


def load_for_resume(
    path: str | Path, algo: str, obs_dim: int, act_dim: int, modules: dict[str, nn.Module]
) -> dict[str, Any]:
    """Check that checkpoint ``path`` fits this run, load its weights into ``modules`` and
    return its ``train_state``."""
    from uavrl.algos.checkpoint import (
        WEIGHTS_FILE,
        CheckpointError,
        load_checkpoint_metadata,
        load_modules,
        load_train_state,
        load_weights,
    )

    metadata = load_checkpoint_metadata(path)
    if metadata["algo"] != algo:
        raise CheckpointError(f"cannot resume {algo} from a {metadata['algo']} checkpoint ({path})")
    if (metadata["obs_dim"], metadata["act_dim"]) != (obs_dim, act_dim):
        raise CheckpointError(
            f"checkpoint {path} has obs_dim={metadata['obs_dim']}, act_dim={metadata['act_dim']}"
            f"; the env has obs_dim={obs_dim}, act_dim={act_dim}"
        )
    load_modules(load_weights(path), modules, Path(path) / WEIGHTS_FILE)
    return load_train_state(path)


def resume_state(
    resume_from: str | Path | None,
    algo: str,
    seed: int,
    obs_dim: int,
    act_dim: int,
    modules: dict[str, nn.Module],
    optimizers: dict[str, torch.optim.Optimizer],
    generator: torch.Generator,
    *,
    buffer: Any = None,
) -> tuple[dict[str, Any], int, int]:
    """Restore a run from checkpoint ``resume_from``: weights into ``modules``, then the
    ``optimizers``, the RNG states and the replay ``buffer`` (when given and the checkpoint
    saved it).

    Returns ``(train_state, start_step, reset_seed)``; without ``resume_from`` that is
    ``({}, 0, seed)``. Algorithm-specific fields (exploration noise, update counters) are read
    by the caller from ``train_state``.
    """
    if resume_from is None:
        return {}, 0, seed
    state = load_for_resume(resume_from, algo, obs_dim, act_dim, modules)
    for name, optimizer in optimizers.items():
        optimizer.load_state_dict(state["optimizers"][name])
    restore_rng_state(generator, state["rng"])
    if buffer is not None and "buffer" in state:
        buffer.load_state_dict(state["buffer"])
    start_step = int(state["step"])
    return state, start_step, resume_seed(seed, start_step)


def start_run(
    algo: str,
    config: Any,
    env: Any,
    start_step: int,
    *,
    out_dir: str | Path | None,
    progress: bool,
    env_id: str | None,
    env_kwargs: dict[str, Any] | None,
) -> TrainingRun:
    """The :class:`TrainingRun` of a ``train`` call: dims and ``num_envs`` from ``env``; total
    steps, log and checkpoint intervals from ``config``."""
    obs_dim, act_dim = env_dims(env)
    return TrainingRun(
        algo=algo,
        config=config,
        obs_dim=obs_dim,
        act_dim=act_dim,
        num_envs=env.num_envs,
        start_step=start_step,
        total_steps=config.steps,
        log_every=config.log_every,
        checkpoint_every=config.checkpoint_every,
        out_dir=out_dir,
        progress=progress,
        env_id=env_id,
        env_kwargs=env_kwargs,
        snapshot_every=config.snapshot_every,
    )


@contextmanager
def save_on_interrupt(run: TrainingRun, save: Callable[[], object]) -> Iterator[None]:
    """Wrap a train loop: on KeyboardInterrupt, write a checkpoint with ``save()``, close
    ``run`` (progress bar, logs) and re-raise."""
    try:
        yield
    except KeyboardInterrupt:
        save()
        run.close()
        raise
