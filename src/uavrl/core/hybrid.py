"""The hybrid-action contract: a continuous path command plus a discrete channel allocation.

A hybrid task's ``single_action_space`` is ``Dict({"path": Box(-1, 1, (P,)), "allocation":
MultiDiscrete([C + 1] * K)})``: ``K`` slots (radio channels), each choosing one of ``C``
items (devices) or the value ``C`` for "none". Its observation ends with ``C`` entries that are
1 where item ``c`` can usefully be chosen now and 0 where not (the availability mask), so an
agent can mask its categorical heads without knowing the task's observation layout.

Actions cross this boundary as ``{"path": (N, P) float, "allocation": (N, K) int64}``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch


@dataclass(frozen=True)
class HybridSpec:
    """Sizes of a hybrid action space.

    Attributes:
        path_dim: P, size of the continuous path command (in [-1, 1]).
        num_slots: K, categorical decisions per step (channels).
        num_choices: C, items per slot excluding "none" (the value C).
    """

    path_dim: int
    num_slots: int
    num_choices: int

    @property
    def none(self) -> int:
        """The allocation value that leaves a slot empty."""
        return self.num_choices


def hybrid_spec(space: gym.spaces.Space) -> HybridSpec:
    """The :class:`HybridSpec` of a hybrid Dict action space, or ``ValueError``."""
    if not isinstance(space, gym.spaces.Dict) or set(space.spaces) != {"path", "allocation"}:
        raise ValueError(
            f"a hybrid action space is Dict(path=Box, allocation=MultiDiscrete), got {space}"
        )
    path, allocation = space["path"], space["allocation"]
    if not isinstance(path, gym.spaces.Box) or len(path.shape) != 1:
        raise ValueError(f"the path space must be a 1-D Box, got {path}")
    if not isinstance(allocation, gym.spaces.MultiDiscrete) or allocation.nvec.ndim != 1:
        raise ValueError(f"the allocation space must be a 1-D MultiDiscrete, got {allocation}")
    nvec = np.asarray(allocation.nvec)
    if not np.all(nvec == nvec[0]) or nvec[0] < 2:
        raise ValueError(f"every allocation slot must have the same >= 2 choices, got {nvec}")
    return HybridSpec(int(path.shape[0]), int(nvec.shape[0]), int(nvec[0]) - 1)


def availability_mask(obs: torch.Tensor, spec: HybridSpec) -> torch.Tensor:
    """The availability mask at the end of a hybrid task's observation, ``(N, C)`` bool."""
    return obs[:, obs.shape[1] - spec.num_choices :] > 0.5


def devices_to_allocation(devices: torch.Tensor, spec: HybridSpec) -> torch.Tensor:
    """``(N, K)`` item indices with -1 for none -> the action's values (none = C)."""
    return torch.where(devices < 0, spec.none, devices).long()
