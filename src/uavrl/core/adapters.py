"""Adapters from a :class:`~uavrl.core.env.BatchedEnv` to the APIs users already have.

* :class:`SingleEnv`: a numpy ``gymnasium.Env`` over one sub-env (what ``gymnasium.make`` gives).
  It never autoresets: when an episode ends, the true last observation is returned and the
  caller resets, as Gymnasium requires.
* :class:`SB3VecEnv`: a Stable-Baselines3 ``VecEnv`` over the whole batch (numpy at the edge),
  following SB3's convention of ``infos[i]["terminal_observation"]`` and
  ``infos[i]["TimeLimit.truncated"]``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from uavrl.core.env import BatchedEnv, detach_action
from uavrl.core.seeding import SEED_LIMIT, check_seed


def _real_array(name: str, value: Any, integer: bool = False) -> np.ndarray:
    """``value`` (a number, sequence, array or tensor) as a numpy array of real numbers, or
    ``ValueError`` naming ``name``: complex numbers (whose imaginary part a cast would drop),
    bools, strings and objects are refused, never cast."""
    value = detach_action(value)
    if isinstance(value, torch.Tensor):
        value = value.cpu().numpy()
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real numeric array, got {value!r}") from exc
    kind = array.dtype.kind
    allowed = "iu" if integer else "iuf"
    if kind not in allowed:
        what = "an integer" if integer else "a real numeric"
        raise ValueError(f"{name} must be {what} array, got dtype {array.dtype} ({value!r})")
    return array


def _numpy(obs: Any, row: int | None = None) -> Any:
    """An observation (a tensor or a dict of tensors, as the space) as numpy: the whole batch,
    or one ``row``."""
    if isinstance(obs, dict):
        return {key: _numpy(value, row) for key, value in obs.items()}
    return (obs if row is None else obs[row]).cpu().numpy()


def _to_numpy_info(info: dict[str, Any], row: int) -> dict[str, Any]:
    """Row ``row`` of a batched info dict, as Python/numpy scalars."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key in ("final_obs", "_episode"):
            continue
        if key == "episode":
            if bool(info["_episode"][row]):
                out["episode"] = {k: v[row].item() for k, v in value.items()}
            continue
        if isinstance(value, torch.Tensor):
            out[key] = value[row].cpu().numpy()
    return out


class SingleEnv(gym.Env):
    """One sub-env of a batched task, numpy in and out; passes ``check_env``.

    Args:
        make_batched: a callable ``(num_envs=1, **kwargs) -> BatchedEnv``.
        kwargs: forwarded to ``make_batched``.
    """

    metadata = {"render_modes": []}

    def __init__(self, make_batched: Callable[..., BatchedEnv], **kwargs: Any) -> None:
        super().__init__()
        self.batched = make_batched(num_envs=1, device="cpu", **kwargs)
        self.observation_space = self.batched.single_observation_space
        self.action_space = self.batched.single_action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            check_seed(seed)
        super().reset(seed=seed)
        if seed is None and not getattr(self, "_seeded", False):
            # Gymnasium semantics: an unseeded first reset draws from np_random's entropy.
            seed = int(self.np_random.integers(0, SEED_LIMIT))
        self._seeded = True
        obs, _ = self.batched.reset(seed=seed, options=options)
        return _numpy(obs, 0), {}

    def step(self, action):
        if isinstance(self.action_space, gym.spaces.Dict):
            if not isinstance(action, dict) or set(action) != set(self.action_space.spaces):
                raise ValueError(
                    f"action must be a dict with keys {sorted(self.action_space.spaces)}, "
                    f"got {action!r}"
                )
            batched_action = {
                key: _real_array(
                    f"action[{key!r}]",
                    value,
                    integer=not isinstance(self.action_space.spaces[key], gym.spaces.Box),
                )[None]
                for key, value in action.items()
            }
        else:
            action = _real_array("action", action).astype(np.float32)
            if action.shape != self.action_space.shape:
                raise ValueError(
                    f"action must have shape {self.action_space.shape}, got {action.shape}"
                )
            batched_action = action[None]
        obs, reward, terminated, truncated, info = self.batched.step(batched_action)
        done = bool(terminated[0] | truncated[0])
        return (
            _numpy(info["final_obs"] if done else obs, 0),
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            _to_numpy_info(info, 0),
        )


SB3_METRICS_KEY = "uavrl_episode"
"""Where the SB3 adapter puts a finished episode's uavrl metrics (success, collision, ...):
``info["episode"]`` is SB3's Monitor record (``r``, ``l``, ``t``)."""


def make_sb3_vec_env(batched: BatchedEnv):
    """Wrap ``batched`` as a Stable-Baselines3 ``VecEnv`` (imports SB3 lazily).

    It follows SB3's conventions, so SB3's algorithms and loggers work with no other wrapper:
    when an episode ends its info holds ``"episode": {"r": return, "l": length, "t": seconds
    since the adapter was made}`` (what SB3's ``Monitor`` / ``VecMonitor`` write; a
    ``VecMonitor`` around it overwrites them with the same values), uavrl's own episode
    metrics under ``"uavrl_episode"``, ``"terminal_observation"`` (the true last observation)
    and ``"TimeLimit.truncated"``. Actions are clipped to the action space (SB3's convention
    for its Box actions). A Dict action space (the hybrid path + allocation action of IoT
    collection) is refused: SB3 has no algorithm for it.
    """
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    if isinstance(batched.single_action_space, gym.spaces.Dict):
        raise ValueError(
            "Stable-Baselines3 has no algorithm for a Dict action space (this task's hybrid "
            f"action {list(batched.single_action_space.spaces)}: continuous path + discrete "
            "allocation); train it with uavrl's hppo"
        )

    class SB3VecEnv(VecEnv):
        """Stable-Baselines3 view of a uavrl batched env (numpy at the edge)."""

        def __init__(self, env: BatchedEnv) -> None:
            self.env = env
            super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
            self._actions: np.ndarray | None = None
            self._seed: int | None = None
            self._start = time.time()
            self._returns = np.zeros(env.num_envs)
            self._lengths = np.zeros(env.num_envs, dtype=np.int64)

        def reset(self):
            obs, _ = self.env.reset(seed=self._seed)
            self._seed = None
            self._returns[:] = 0.0
            self._lengths[:] = 0
            return _numpy(obs)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self):
            low, high = self.action_space.low, self.action_space.high
            actions = np.clip(np.asarray(self._actions, dtype=np.float32), low, high)
            obs, reward, terminated, truncated, info = self.env.step(actions)
            reward_np = reward.cpu().numpy()
            done = (terminated | truncated).cpu().numpy()
            final_obs = info["final_obs"]
            truncated_np = truncated.cpu().numpy()
            terminated_np = terminated.cpu().numpy()
            self._returns += reward_np
            self._lengths += 1
            infos = []
            for i in range(self.num_envs):
                row = _to_numpy_info(info, i)
                metrics = row.pop("episode", None)
                if done[i]:
                    row["episode"] = {
                        "r": float(self._returns[i]),
                        "l": int(self._lengths[i]),
                        "t": round(time.time() - self._start, 6),
                    }
                    if metrics is not None:
                        row[SB3_METRICS_KEY] = metrics
                    row["terminal_observation"] = _numpy(final_obs, i)
                    row["TimeLimit.truncated"] = bool(truncated_np[i] and not terminated_np[i])
                    self._returns[i], self._lengths[i] = 0.0, 0
                infos.append(row)
            return _numpy(obs), reward_np, done, infos

        def seed(self, seed: int | None = None):
            self._seed = seed
            return [seed]

        def close(self) -> None:
            self.env.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(self.env, attr_name)] * len(self._indices(indices))

        def set_attr(self, attr_name, value, indices=None) -> None:
            setattr(self.env, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self.env, method_name)(*args, **kwargs)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._indices(indices))

        def _indices(self, indices):
            if indices is None:
                return range(self.num_envs)
            if isinstance(indices, int):
                return [indices]
            return indices

    return SB3VecEnv(batched)
