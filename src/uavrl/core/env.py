"""The batched-env contract every uavrl task follows.

One :class:`BatchedEnv` simulates ``num_envs`` vehicles at once. All state lives in torch
tensors shaped ``(num_envs, ...)`` on ``self.device``. The public API is Gymnasium's vector API:

* ``reset(seed=None, options=None) -> (obs, info)``
* ``step(action) -> (obs, reward, terminated, truncated, info)``

with these uavrl-specific guarantees:

* **Same-step autoreset** (``metadata["autoreset_mode"] == AutoresetMode.SAME_STEP``): a
  sub-env whose episode ended in this step is reset inside ``step``; the returned ``obs`` row
  is its new first observation and ``info["final_obs"]`` (``(num_envs, *obs_shape)``, or a
  dict of such for a ``Dict`` space) holds the true last observation of every row (equal to
  ``obs`` for rows that did not finish).
* ``info["cost"]``: shape ``(num_envs,)``, the per-step constraint signal for safe RL.
* ``info["episode"]``: a dict of ``(num_envs,)`` tensors (``return``, ``length`` and the task's
  metrics) valid where ``info["_episode"]`` (bool, ``(num_envs,)``) is true, i.e. where an
  episode ended in this step.
* Randomness only from ``self.generator``, seeded in ``reset(seed)``: same seed, same
  trajectory, bit for bit, on the same device.
* Input is validated here, at the boundary; subclasses trust it.
* **No autograd**: an action tensor that carries autograd history (a policy output computed
  without ``torch.no_grad``) is detached, and ``reset``/``step`` run under ``torch.no_grad``,
  so observations, rewards and the env's state never hold a graph (the simulation is not
  differentiable; a graph kept across steps would grow without bound).

A task subclasses :class:`BatchedEnv` and implements four hooks: ``_reset_envs`` (draw new
initial states for a boolean mask), ``_advance`` (apply a validated action and integrate the
physics), ``_evaluate`` (reward, terminal flags, cost and metrics of the new state) and
``_observe``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from uavrl.core.seeding import check_seed


@dataclass(frozen=True)
class StepOutcome:
    """What a task's ``_evaluate`` hook returns for the state just reached.

    Attributes:
        reward: ``(num_envs,)`` float.
        terminated: ``(num_envs,)`` bool, the MDP reached a terminal state.
        cost: ``(num_envs,)`` float, the constraint signal (>= 0).
        metrics: per-episode metrics, each ``(num_envs,)``; reported when an episode ends.
    """

    reward: torch.Tensor
    terminated: torch.Tensor
    cost: torch.Tensor
    metrics: dict[str, torch.Tensor]


def where_rows(mask: torch.Tensor, new: Any, old: Any) -> Any:
    """Rows of ``new`` where ``mask`` (``(N,)`` bool), else of ``old``: tensors of any shape
    ``(N, ...)`` or dicts of them."""
    if isinstance(new, dict):
        return {key: where_rows(mask, new[key], old[key]) for key in new}
    return torch.where(mask.view(-1, *([1] * (new.dim() - 1))), new, old)


def resolve_device(device: str | torch.device | None) -> torch.device:
    """``None`` or ``"auto"`` picks CUDA when present, else the CPU; ``ValueError`` for a
    string that names no device, a device type torch was not built with, or a CUDA device
    that is not present."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if not isinstance(device, str | torch.device):
        raise ValueError(f"device must be a string such as 'cpu' or 'cuda:0', got {device!r}")
    try:
        resolved = torch.device(device)
    except (RuntimeError, ValueError, TypeError):
        raise ValueError(
            f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}"
        ) from None
    if resolved.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r}: CUDA is not available on this machine")
        if resolved.index is not None and resolved.index >= torch.cuda.device_count():
            raise ValueError(
                f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    elif resolved.type not in ("cpu", "mps"):
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    return resolved


def detach_action(action: Any) -> Any:
    """``action`` without autograd history: a tensor detached, a dict's tensors detached,
    anything else unchanged (validated later)."""
    if isinstance(action, torch.Tensor):
        return action.detach()
    if isinstance(action, dict):
        return {key: detach_action(value) for key, value in action.items()}
    return action


class BatchedEnv(gym.vector.VectorEnv):
    """Base class of every uavrl task: ``num_envs`` sub-envs simulated as one tensor program.

    Subclasses pass ``single_observation_space`` (a float32 Box) and ``single_action_space``
    to ``super().__init__`` and implement the four hooks described in the module docstring.
    :meth:`validate_action` handles Box action spaces; a task with another action space (the
    IoT task's Dict of a path Box and a MultiDiscrete allocation) overrides it.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}
    #: Keys that ``reset(options=...)`` accepts; a subclass extends this tuple.
    reset_option_keys: tuple[str, ...] = ()
    #: Size of the privileged true state a task reports (:meth:`_privileged_state`); 0: none.
    privileged_state_dim: int = 0

    def __init__(
        self,
        num_envs: int,
        single_observation_space: gym.spaces.Box,
        single_action_space: gym.spaces.Space,
        max_episode_steps: int,
        device: str | torch.device | None = "cpu",
    ) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not isinstance(max_episode_steps, int) or max_episode_steps < 1:
            raise ValueError(
                f"max_episode_steps must be an integer >= 1, got {max_episode_steps!r}"
            )
        self.num_envs = num_envs
        self.device = resolve_device(device)
        self.compiled: dict[str, bool] = {}
        """``{compile_* field: compiled?}`` (``uavrl.core.fastpath``); empty for a task that
        compiles nothing."""
        self.max_episode_steps = max_episode_steps
        self.single_observation_space = single_observation_space
        self.single_action_space = single_action_space
        self.observation_space = batch_space(single_observation_space, num_envs)
        self.action_space = batch_space(single_action_space, num_envs)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(int(np.random.SeedSequence().entropy % (2**63)))
        if isinstance(single_action_space, gym.spaces.Box):
            self._action_low = torch.as_tensor(single_action_space.low, device=self.device)
            self._action_high = torch.as_tensor(single_action_space.high, device=self.device)
        self.episode_return = torch.zeros(num_envs, device=self.device)
        self.episode_length = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self._needs_reset = True

    # ------------------------------------------------------------------ hooks for tasks
    def _reset_envs(self, mask: torch.Tensor, options: dict[str, Any]) -> None:
        """Draw new initial states for rows where ``mask`` (bool, ``(num_envs,)``) is true."""
        raise NotImplementedError

    def _advance(self, action: torch.Tensor) -> None:
        """Apply ``action`` (``(num_envs, act_dim)``, inside the action space) and integrate."""
        raise NotImplementedError

    def _evaluate(self) -> StepOutcome:
        """Reward, termination, cost and metrics of the state just reached."""
        raise NotImplementedError

    def _observe(self) -> Any:
        """Observation of every row as fresh tensors: ``(num_envs, *obs_shape)`` (float32, or
        uint8 images), or a dict of such tensors for a ``Dict`` observation space."""
        raise NotImplementedError

    def _privileged_state(self) -> torch.Tensor | None:
        """Optional: ``(num_envs, k)`` float32 true state of every row, reported as
        ``info["state"]`` and ``info["final_state"]`` (for asymmetric critics and classical
        baselines); None (the default) reports nothing."""
        return None

    # ------------------------------------------------------------------ public API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[torch.Tensor, dict[str, Any]]:
        """Reset every sub-env; ``seed`` (an integer in ``[0, 2**32)``, see
        :func:`~uavrl.core.seeding.check_seed`) reseeds ``self.generator``, ``options`` are
        per task."""
        if seed is not None:
            self.generator.manual_seed(check_seed(seed))
        options = self._validate_options(options)
        with torch.no_grad():
            return self._reset_all(options)

    def _reset_all(self, options: dict[str, Any]) -> tuple[torch.Tensor, dict[str, Any]]:
        self._apply_options(options)
        everyone = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset_envs(everyone, options)
        self.episode_return.zero_()
        self.episode_length.zero_()
        self._needs_reset = False
        state = self._privileged_state()
        return self._observe(), ({} if state is None else {"state": state})

    def step(
        self, action: torch.Tensor | np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        action = self.validate_action(detach_action(action))
        with torch.no_grad():
            return self._step_validated(action)

    def _step_validated(
        self, action: Any
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        self._advance(action)
        outcome = self._evaluate()
        self.episode_return += outcome.reward
        self.episode_length += 1
        terminated = outcome.terminated
        truncated = (self.episode_length >= self.max_episode_steps) & ~terminated
        done = terminated | truncated
        obs = self._observe()
        state = self._privileged_state()
        info: dict[str, Any] = {"cost": outcome.cost, "final_obs": obs}
        if state is not None:
            info["state"] = info["final_state"] = state
        if bool(done.any()):
            episode = {"return": self.episode_return.clone(), "length": self.episode_length.clone()}
            episode.update({k: v.clone() for k, v in outcome.metrics.items()})
            info["episode"] = episode
            info["_episode"] = done.clone()
            self._reset_envs(done, {})
            self.episode_return[done] = 0.0
            self.episode_length[done] = 0
            # _observe returns fresh tensors, so ``obs`` (now the final obs) stays as it was
            info["final_obs"], obs = obs, where_rows(done, self._observe(), obs)
            if state is not None:
                info["state"] = where_rows(done, self._privileged_state(), state)
        return obs, outcome.reward, terminated, truncated, info

    # ------------------------------------------------------------------ validation
    def validate_action(self, action: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Return ``action`` as a float32 tensor on the env's device, or raise ``ValueError``.

        Rejects a wrong shape, a non-numeric dtype, NaN or inf, and values outside the action
        space (actions are never clipped silently).
        """
        if isinstance(action, np.ndarray):
            if not np.issubdtype(action.dtype, np.number) or np.issubdtype(
                action.dtype, np.complexfloating
            ):
                raise ValueError(f"action must be a real numeric array, got dtype {action.dtype}")
            action = torch.from_numpy(np.ascontiguousarray(action))
        elif not isinstance(action, torch.Tensor):
            raise ValueError(
                f"action must be a torch.Tensor or numpy.ndarray, got {type(action).__name__}"
            )
        if action.dtype == torch.bool or action.is_complex():
            raise ValueError(f"action must be real-valued, got dtype {action.dtype}")
        expected = (self.num_envs, *self.single_action_space.shape)
        if tuple(action.shape) != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(action.shape)}")
        action = action.to(device=self.device, dtype=torch.float32)
        if not bool(torch.isfinite(action).all()):
            raise ValueError("action contains NaN or inf")
        tol = 1e-6
        if bool((action < self._action_low - tol).any() | (action > self._action_high + tol).any()):
            raise ValueError(
                f"action outside the action space [{self.single_action_space.low.min()}, "
                f"{self.single_action_space.high.max()}]; clip it before stepping"
            )
        return torch.clamp(action, self._action_low, self._action_high)

    def _validate_options(self, options: dict[str, Any] | None) -> dict[str, Any]:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"options must be a dict, got {type(options).__name__}")
        unknown = sorted(set(options) - set(self.reset_option_keys))
        if unknown:
            allowed = ", ".join(self.reset_option_keys) or "none"
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: {allowed}")
        return options

    def _apply_options(self, options: dict[str, Any]) -> None:
        """Hook: apply reset ``options`` that change the task (e.g. obstacle density)."""

    def close_extras(self, **kwargs: Any) -> None:
        pass
