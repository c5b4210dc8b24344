"""Env throughput measurement behind ``uavrl bench env``.

Steps any registered task with uniform random actions over its action space (a Box, or the
hybrid Dict of a path Box and a MultiDiscrete allocation) and reports agent steps per second
summed over sub-envs (one ``env.step`` of N envs counts N), after a warm-up, with the
process's peak resident memory.
"""

from __future__ import annotations

import math
import resource
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import torch

from uavrl.core.fastpath import cpu_info
from uavrl.tasks.registry import get_task


@dataclass(frozen=True)
class ThroughputResult:
    task: str
    num_envs: int
    steps_per_second: float
    peak_rss_mb: float
    device: str
    env_steps: int
    wall_s: float
    warmup_s: float = 0.0
    """Wall time of the 10 untimed warm-up steps: the compile, where kernels run compiled."""
    compiled: dict[str, bool] = field(default_factory=dict)
    """``{compile_* field: compiled?}`` as the env chose (``"auto"``) or was told."""
    threads: int = 0
    """torch's thread count during the measurement."""
    cpu_model: str = ""
    vector: str = ""
    """The CPU's widest vector extension (avx512, avx2, ...)."""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far (MiB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def make_task_env(task: str, num_envs: int, device: str = "cpu", **kwargs: Any):
    """The batched env of a registered task (CLI name or Gymnasium id)."""
    return get_task(task).make_env(num_envs=num_envs, device=device, **kwargs)


def random_actions(env: Any, gen: torch.Generator) -> Any:
    """A batch of uniform random actions over ``env``'s single action space (a Box in
    [-1, 1], or the hybrid Dict of a path Box and a MultiDiscrete allocation), drawn from
    ``gen`` on the env's device."""
    num_envs, space = env.num_envs, env.single_action_space

    def uniform(shape: tuple[int, ...]) -> torch.Tensor:
        return torch.rand(shape, generator=gen, device=env.device) * 2.0 - 1.0

    if isinstance(space, gym.spaces.Dict):
        nvec = torch.as_tensor(space["allocation"].nvec, device=env.device)
        choice = torch.rand((num_envs, len(nvec)), generator=gen, device=env.device)
        return {
            "path": uniform((num_envs, *space["path"].shape)),
            "allocation": (choice * nvec).long(),
        }
    return uniform((num_envs, *space.shape))


def measure_env_throughput(
    task: str,
    num_envs: int,
    seconds: float = 5.0,
    device: str = "cpu",
    seed: int = 0,
    **kwargs: Any,
) -> ThroughputResult:
    """Step ``task`` for about ``seconds`` after a 10-step warm-up; return the rate."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if not (math.isfinite(seconds) and seconds > 0):  # NaN would never end the loop
        raise ValueError(f"seconds must be finite and > 0, got {seconds}")
    env = make_task_env(task, num_envs, device, **kwargs)
    env.reset(seed=seed)
    gen = torch.Generator(device=env.device).manual_seed(seed)

    def act() -> Any:
        return random_actions(env, gen)

    warmup_start = time.perf_counter()
    for _ in range(10):
        env.step(act())
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    warmup_s = time.perf_counter() - warmup_start
    steps, start = 0, time.perf_counter()
    while True:
        env.step(act())
        steps += 1
        if steps % 10 == 0:
            if env.device.type == "cuda":
                torch.cuda.synchronize()
            if time.perf_counter() - start >= seconds:
                break
    wall = time.perf_counter() - start
    return ThroughputResult(
        task=task,
        num_envs=num_envs,
        steps_per_second=steps * num_envs / wall,
        peak_rss_mb=peak_rss_mb(),
        device=str(env.device),
        env_steps=steps * num_envs,
        wall_s=wall,
        warmup_s=warmup_s,
        compiled=dict(getattr(env, "compiled", {})),
        threads=torch.get_num_threads(),
        **cpu_info(),
    )
