"""Deep RL algorithms, batched-env native: DDPG (OU noise), TD3, SAC, PPO and hybrid-action
PPO (``hppo``: LSTM or MLP encoder, Gaussian path + masked categorical allocation heads).

``ALGORITHMS`` maps a name to ``(config class, train function)`` for the CLI::

    config_cls, train = ALGORITHMS["ddpg"]
    result = train(env, config_cls.tuned(), out_dir="runs/x")

``PRESETS`` maps an algorithm name to ``{preset name: config constructor}``. A checkpoint
directory is turned into a :class:`uavrl.core.policy.Policy` with :func:`load_policy`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from uavrl.algos import ddpg, hppo, ppo, sac, td3
from uavrl.algos.checkpoint import (
    CheckpointError,
    load_checkpoint_metadata,
    load_config,
    load_policy,
    save_checkpoint,
)
from uavrl.algos.ddpg import DDPGConfig
from uavrl.algos.hppo import HPPOConfig
from uavrl.algos.ppo import PPOConfig
from uavrl.algos.sac import SACConfig
from uavrl.algos.td3 import TD3Config
from uavrl.algos.training import TrainResult


class Algorithm(NamedTuple):
    config: type
    train: Callable[..., TrainResult]


ALGORITHMS: dict[str, Algorithm] = {
    "ddpg": Algorithm(DDPGConfig, ddpg.train),
    "td3": Algorithm(TD3Config, td3.train),
    "sac": Algorithm(SACConfig, sac.train),
    "ppo": Algorithm(PPOConfig, ppo.train),
    "hppo": Algorithm(HPPOConfig, hppo.train),
}

PRESETS: dict[str, dict[str, Callable[[], Any]]] = {
    "ddpg": ddpg.PRESETS,
    "td3": {"default": TD3Config},
    "sac": {"default": SACConfig},
    "ppo": ppo.PRESETS,
    "hppo": hppo.PRESETS,
}

__all__ = [
    "ALGORITHMS",
    "PRESETS",
    "Algorithm",
    "CheckpointError",
    "DDPGConfig",
    "HPPOConfig",
    "PPOConfig",
    "SACConfig",
    "TD3Config",
    "TrainResult",
    "load_checkpoint_metadata",
    "load_config",
    "load_policy",
    "save_checkpoint",
]
