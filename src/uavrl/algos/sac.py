"""SAC (Haarnoja et al., 2018) with twin critics and automatic entropy tuning.

Trained by the shared off-policy loop (:mod:`uavrl.algos.off_policy`) like
:mod:`uavrl.algos.ddpg` (same buffer, bootstrapping and step counting); explores by sampling
its policy. Read top to bottom: config -> agent -> losses -> update -> what the loop needs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from uavrl.algos.buffers import Batch
from uavrl.algos.networks import (
    CriticQ,
    SquashedGaussianActor,
    encoded_input,
    frozen_copy,
    make_obs_normalizer,
    soft_update,
    update_obs_normalizer,
)
from uavrl.algos.off_policy import (
    Demonstrator,
    EnvSpec,
    Learner,
    critic_input,
    train_off_policy,
    update_inputs,
)
from uavrl.algos.policies import ActorPolicy
from uavrl.algos.training import TrainResult, check_config, optimizer_kwargs

ALGO = "sac"


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters; defaults follow Haarnoja et al. (2018) / CleanRL."""

    seed: int = 0
    """Seed of torch (network init, sampling, noise) and of the env's first reset."""
    steps: int = 1_000_000
    """Total env steps = transitions, summed over sub-envs (one env.step adds num_envs)."""
    learning_starts: int = 5_000
    """Env steps of uniform random actions before the policy acts and updates begin."""
    buffer_size: int = 1_000_000
    """Replay buffer capacity in transitions."""
    batch_size: int = 256
    """Transitions per gradient step."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Soft target update rate: target <- (1 - tau) target + tau online."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the two critics."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log(alpha) when autotune is on."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor trunk (ReLU)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic (ReLU; linear Q output)."""
    critic_action_layer: int = 0
    """Hidden layer after which the action joins the critics (0 = at the input)."""
    critic_layer_norm: bool = False
    """LayerNorm between each hidden layer of the critics and its ReLU (steadier Q targets)."""
    updates_per_step: float = 1.0
    """Gradient steps per env.step call (i.e. per num_envs transitions)."""
    alpha: float = 0.2
    """Initial (or, without autotune, fixed) entropy temperature."""
    autotune: bool = True
    """Tune alpha so the policy entropy tracks target_entropy_scale * -act_dim."""
    target_entropy_scale: float = 1.0
    """Target entropy = -target_entropy_scale * act_dim."""
    normalize_obs: bool = False
    """Normalise observations with running mean/std (saved with the weights)."""
    save_buffer: bool = False
    """Store the replay buffer in train_state.pt (exact resume, larger checkpoints)."""
    log_every: int = 10_000
    """Env steps between progress.csv rows."""
    checkpoint_every: int = 100_000
    """Env steps between checkpoints (0 = only at the end); needs out_dir."""
    snapshot_every: int = 0
    """Env steps between kept copies of the weights in out_dir/snapshots/step_N, for
    choosing a checkpoint afterwards (0 = keep none); the latest is always in checkpoint/."""
    encoder_channels: tuple[int, ...] = (16, 32, 32, 32)
    """Image observations: conv widths of the CNN encoder in front of the actor (and of the
    critics unless asymmetric_critic); each conv halves the image."""
    encoder_features: int = 64
    """Image observations: features out of the CNN encoder."""
    asymmetric_critic: bool = False
    """The critics see the env's privileged true state (info["state"]) instead of the
    observation, in training only; the actor still sees the observation."""
    image_shift: int = 0
    """Image observations: random-shift augmentation of every sampled batch by up to this many
    pixels (DrQ); 0 = none."""

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "steps",
                "buffer_size",
                "batch_size",
                "tau",
                "actor_lr",
                "critic_lr",
                "alpha_lr",
                "alpha",
                "log_every",
            ),
            unit=("gamma", "tau"),
            non_negative=(
                "updates_per_step",
                "learning_starts",
                "checkpoint_every",
                "snapshot_every",
                "image_shift",
            ),
        )

    @classmethod
    def image(cls) -> SACConfig:
        """End-to-end from camera frames on 2 CPU cores, as DDPG's ``image`` preset: CNN
        encoder, asymmetric critics on the true state, random-shift augmentation, buffer
        100k, batch 128."""
        return cls(
            steps=500_000,
            learning_starts=5_000,
            buffer_size=100_000,
            batch_size=128,
            encoder_channels=(16, 32, 32),
            asymmetric_critic=True,
            image_shift=2,
            log_every=5_000,
            checkpoint_every=25_000,
        )


PRESETS: dict[str, Callable[[], SACConfig]] = {"default": SACConfig, "image": SACConfig.image}


class Temperature(nn.Module):
    """The entropy temperature as a learnable ``log_alpha`` (checkpoint key ``alpha.log_alpha``)."""

    def __init__(self, alpha: float) -> None:
        super().__init__()
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha)))

    def forward(self) -> torch.Tensor:
        return self.log_alpha.exp()


@dataclass
class SACAgent:
    actor: SquashedGaussianActor
    critic1: CriticQ
    critic2: CriticQ
    critic1_target: CriticQ
    critic2_target: CriticQ
    alpha: Temperature
    obs_norm: nn.Module
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    alpha_optimizer: torch.optim.Optimizer
    target_entropy: float

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic1": self.critic1,
            "critic2": self.critic2,
            "critic1_target": self.critic1_target,
            "critic2_target": self.critic2_target,
            "alpha": self.alpha,
            "obs_norm": self.obs_norm,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {
            "actor": self.actor_optimizer,
            "critic": self.critic_optimizer,
            "alpha": self.alpha_optimizer,
        }


def make_agent(
    obs_dim: int,
    act_dim: int,
    config: SACConfig,
    device: str | torch.device = "cpu",
    obs_shape: tuple[int, ...] | None = None,
    state_dim: int = 0,
) -> SACAgent:
    """As :func:`uavrl.algos.ddpg.make_agent`, with two critics and a temperature."""
    actor_in, actor_encoder = encoded_input(obs_dim, obs_shape, config)
    actor = SquashedGaussianActor(actor_in, act_dim, config.actor_hidden, encoder=actor_encoder).to(
        device
    )
    critics = []
    for _ in range(2):
        critic_in, critic_encoder = critic_input(obs_dim, obs_shape, state_dim, config)
        critic = CriticQ(
            critic_in, act_dim, config.critic_hidden, config.critic_action_layer,
            encoder=critic_encoder, layer_norm=config.critic_layer_norm,
        )  # fmt: skip
        critics.append(critic.to(device))
    images = actor_encoder is not None
    alpha = Temperature(config.alpha).to(device)
    return SACAgent(
        actor=actor,
        critic1=critics[0],
        critic2=critics[1],
        critic1_target=frozen_copy(critics[0]),
        critic2_target=frozen_copy(critics[1]),
        alpha=alpha,
        obs_norm=make_obs_normalizer(obs_dim, config.normalize_obs and not images).to(device),
        actor_optimizer=torch.optim.Adam(
            actor.parameters(), lr=config.actor_lr, **optimizer_kwargs()
        ),
        critic_optimizer=torch.optim.Adam(
            [p for c in critics for p in c.parameters()], lr=config.critic_lr, **optimizer_kwargs()
        ),
        alpha_optimizer=torch.optim.Adam(alpha.parameters(), lr=config.alpha_lr),
        target_entropy=-config.target_entropy_scale * act_dim,
    )


def make_policy(
    obs_dim: int, act_dim: int, config: SACConfig, obs_shape: tuple[int, ...] | None = None
) -> ActorPolicy:
    """Evaluation policy: ``tanh`` of the Gaussian mean."""
    actor_in, encoder = encoded_input(obs_dim, obs_shape, config)
    return ActorPolicy(
        SquashedGaussianActor(actor_in, act_dim, config.actor_hidden, encoder=encoder),
        make_obs_normalizer(obs_dim, config.normalize_obs and encoder is None),
    )


# ---------------------------------------------------------------------------- losses
@torch.no_grad()
def critic_target(
    agent: SACAgent,
    next_obs: torch.Tensor,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    gamma: float,
    generator: torch.Generator | None = None,
    next_critic_obs: torch.Tensor | None = None,
) -> torch.Tensor:
    """``y = r + gamma (1 - terminated) (min_i Q_i'(s', a') - alpha log pi(a'|s'))``,
    ``a' ~ pi(.|s')``; the critics see ``next_critic_obs`` where given."""
    next_action, next_log_prob = agent.actor(next_obs, generator)
    seen = next_obs if next_critic_obs is None else next_critic_obs
    next_q = torch.minimum(
        agent.critic1_target(seen, next_action), agent.critic2_target(seen, next_action)
    )
    return reward + gamma * (1.0 - terminated) * (next_q - agent.alpha() * next_log_prob)


def critic_loss(
    critic1: nn.Module,
    critic2: nn.Module,
    obs: torch.Tensor,
    action: torch.Tensor,
    target: torch.Tensor,
) -> torch.Tensor:
    """Sum of both critics' mean squared TD errors."""
    return F.mse_loss(critic1(obs, action), target) + F.mse_loss(critic2(obs, action), target)


def actor_loss(
    agent: SACAgent,
    obs: torch.Tensor,
    generator: torch.Generator | None = None,
    critic_obs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``mean(alpha log pi(a|s) - min_i Q_i(s, a))`` with ``a ~ pi(.|s)`` reparameterised
    (the critics see ``critic_obs`` where given); also returns the log-probabilities (for the
    temperature loss)."""
    action, log_prob = agent.actor(obs, generator)
    seen = obs if critic_obs is None else critic_obs
    q = torch.minimum(agent.critic1(seen, action), agent.critic2(seen, action))
    return (agent.alpha().detach() * log_prob - q).mean(), log_prob.detach()


def alpha_loss(alpha: Temperature, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """``-mean(alpha (log pi + target_entropy))``: raises alpha when entropy is below target."""
    return -(alpha() * (log_prob + target_entropy)).mean()


def update(
    agent: SACAgent, batch: Batch, config: SACConfig, generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    """Critic step, actor step, temperature step (if autotune) and soft target updates."""
    obs, next_obs, critic_obs, next_critic_obs = update_inputs(
        agent.obs_norm(batch.obs), agent.obs_norm(batch.next_obs), batch, config, generator
    )
    target = critic_target(
        agent, next_obs, batch.reward, batch.terminated, config.gamma, generator, next_critic_obs
    )
    q_loss = critic_loss(agent.critic1, agent.critic2, critic_obs, batch.action, target)
    agent.critic_optimizer.zero_grad(set_to_none=True)
    q_loss.backward()
    agent.critic_optimizer.step()

    pi_loss, log_prob = actor_loss(agent, obs, generator, critic_obs)
    agent.actor_optimizer.zero_grad(set_to_none=True)
    pi_loss.backward()
    agent.actor_optimizer.step()

    if config.autotune:
        a_loss = alpha_loss(agent.alpha, log_prob, agent.target_entropy)
        agent.alpha_optimizer.zero_grad(set_to_none=True)
        a_loss.backward()
        agent.alpha_optimizer.step()

    soft_update(agent.critic1_target, agent.critic1, config.tau)
    soft_update(agent.critic2_target, agent.critic2, config.tau)
    return {
        "critic_loss": q_loss.detach(),
        "actor_loss": pi_loss.detach(),
        "alpha": agent.alpha().detach(),
        "entropy": -log_prob.mean(),
    }


# ---------------------------------------------------------------------------- training
@torch.no_grad()
def explore(
    agent: SACAgent, obs: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """An action sampled from the policy, ``tanh(mean + std eps)``, ``(num_envs, act_dim)``."""
    action, _ = agent.actor(agent.obs_norm(obs), generator)
    return action


def make_learner(spec: EnvSpec, config: SACConfig, generator: torch.Generator) -> Learner:
    """The agent as :func:`uavrl.algos.off_policy.train_off_policy` drives it: explore by
    sampling the policy (no extra noise, no extra train state)."""
    agent = make_agent(
        spec.obs_size, spec.act_dim, config, spec.device, spec.obs_shape, spec.state_dim
    )
    return Learner(
        modules=agent.modules(),
        optimizers=agent.optimizers(),
        explore=partial(explore, agent, generator=generator),
        update=partial(update, agent, config=config, generator=generator),
        observe=partial(update_obs_normalizer, agent.obs_norm),
    )


def train(
    env: Any,
    config: SACConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    demonstrator: Demonstrator | None = None,
) -> TrainResult:
    """Train SAC on a batched env for ``config.steps`` env steps (see :func:`ddpg.train`)."""
    return train_off_policy(
        ALGO,
        env,
        config if config is not None else SACConfig(),
        make_learner,
        out_dir=out_dir,
        progress=progress,
        resume_from=resume_from,
        env_id=env_id,
        env_kwargs=env_kwargs,
        demonstrator=demonstrator,
    )
