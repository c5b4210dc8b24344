"""TD3 (Fujimoto et al., 2018): twin critics, target policy smoothing, delayed actor updates.

Trained by the shared off-policy loop (:mod:`uavrl.algos.off_policy`) like
:mod:`uavrl.algos.ddpg` (same buffer, bootstrapping and step counting); Gaussian exploration
noise. Read top to bottom: config -> agent -> losses -> update -> what the loop needs
(exploration, the update counter in checkpoints).
"""

from __future__ import annotations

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
    DeterministicActor,
    encoded_input,
    frozen_copy,
    make_obs_normalizer,
    soft_update,
    update_obs_normalizer,
)
from uavrl.algos.noise import GaussianNoise
from uavrl.algos.off_policy import (
    Demonstrator,
    EnvSpec,
    Learner,
    critic_input,
    noisy_action,
    train_off_policy,
    update_inputs,
)
from uavrl.algos.policies import ActorPolicy
from uavrl.algos.training import TrainResult, check_config, optimizer_kwargs

ALGO = "td3"


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyperparameters; defaults follow Fujimoto et al. (2018)."""

    seed: int = 0
    """Seed of torch (network init, sampling, noise) and of the env's first reset."""
    steps: int = 1_000_000
    """Total env steps = transitions, summed over sub-envs (one env.step adds num_envs)."""
    learning_starts: int = 10_000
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
    critic_lr: float = 3e-4
    """Adam learning rate of the two critics."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor (ReLU; tanh output)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic (ReLU; linear Q output)."""
    critic_action_layer: int = 0
    """Hidden layer after which the action joins the critics (0 = at the input)."""
    critic_layer_norm: bool = False
    """LayerNorm between each hidden layer of the critics and its ReLU (steadier Q targets)."""
    updates_per_step: float = 1.0
    """Critic gradient steps per env.step call (i.e. per num_envs transitions)."""
    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to actions while collecting."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    noise_clip: float = 0.5
    """Target policy smoothing noise is clipped to [-noise_clip, noise_clip]."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update."""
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
                "log_every",
                "policy_delay",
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
    def image(cls) -> TD3Config:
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


PRESETS: dict[str, Callable[[], TD3Config]] = {"default": TD3Config, "image": TD3Config.image}


@dataclass
class TD3Agent:
    """Actor, twin critics, their targets, observation normaliser and optimisers."""

    actor: DeterministicActor
    critic1: CriticQ
    critic2: CriticQ
    actor_target: DeterministicActor
    critic1_target: CriticQ
    critic2_target: CriticQ
    obs_norm: nn.Module
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer
    num_updates: int = 0

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic1": self.critic1,
            "critic2": self.critic2,
            "actor_target": self.actor_target,
            "critic1_target": self.critic1_target,
            "critic2_target": self.critic2_target,
            "obs_norm": self.obs_norm,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}


def make_agent(
    obs_dim: int,
    act_dim: int,
    config: TD3Config,
    device: str | torch.device = "cpu",
    obs_shape: tuple[int, ...] | None = None,
    state_dim: int = 0,
) -> TD3Agent:
    """As :func:`uavrl.algos.ddpg.make_agent`, with two critics."""
    actor_in, actor_encoder = encoded_input(obs_dim, obs_shape, config)
    actor = DeterministicActor(actor_in, act_dim, config.actor_hidden, encoder=actor_encoder)
    actor = actor.to(device)
    critics = []
    for _ in range(2):
        critic_in, critic_encoder = critic_input(obs_dim, obs_shape, state_dim, config)
        critic = CriticQ(
            critic_in, act_dim, config.critic_hidden, config.critic_action_layer,
            encoder=critic_encoder, layer_norm=config.critic_layer_norm,
        )  # fmt: skip
        critics.append(critic.to(device))
    images = actor_encoder is not None
    critic_params = [p for c in critics for p in c.parameters()]
    return TD3Agent(
        actor=actor,
        critic1=critics[0],
        critic2=critics[1],
        actor_target=frozen_copy(actor),
        critic1_target=frozen_copy(critics[0]),
        critic2_target=frozen_copy(critics[1]),
        obs_norm=make_obs_normalizer(obs_dim, config.normalize_obs and not images).to(device),
        actor_optimizer=torch.optim.Adam(
            actor.parameters(), lr=config.actor_lr, **optimizer_kwargs()
        ),
        critic_optimizer=torch.optim.Adam(critic_params, lr=config.critic_lr, **optimizer_kwargs()),
    )


def make_policy(
    obs_dim: int, act_dim: int, config: TD3Config, obs_shape: tuple[int, ...] | None = None
) -> ActorPolicy:
    actor_in, encoder = encoded_input(obs_dim, obs_shape, config)
    return ActorPolicy(
        DeterministicActor(actor_in, act_dim, config.actor_hidden, encoder=encoder),
        make_obs_normalizer(obs_dim, config.normalize_obs and encoder is None),
    )


# ---------------------------------------------------------------------------- losses
@torch.no_grad()
def critic_target(
    agent: TD3Agent,
    next_obs: torch.Tensor,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    config: TD3Config,
    generator: torch.Generator | None = None,
    next_critic_obs: torch.Tensor | None = None,
) -> torch.Tensor:
    """``y = r + gamma (1 - terminated) min_i Q_i'(s', clip(mu'(s') + clip(eps, -c, c), -1, 1))``
    with ``eps ~ N(0, policy_noise^2)``; the critics see ``next_critic_obs`` where given."""
    next_action = agent.actor_target(next_obs)
    eps = torch.randn(next_action.shape, generator=generator, device=next_action.device)
    eps = (eps * config.policy_noise).clamp(-config.noise_clip, config.noise_clip)
    next_action = (next_action + eps).clamp(-1.0, 1.0)
    seen = next_obs if next_critic_obs is None else next_critic_obs
    next_q = torch.minimum(
        agent.critic1_target(seen, next_action), agent.critic2_target(seen, next_action)
    )
    return reward + config.gamma * (1.0 - terminated) * next_q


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
    actor: nn.Module, critic1: nn.Module, obs: torch.Tensor, critic_obs: torch.Tensor | None = None
) -> torch.Tensor:
    """``-mean(Q_1(s, mu(s)))`` (the critic sees ``critic_obs`` where given)."""
    return -critic1(obs if critic_obs is None else critic_obs, actor(obs)).mean()


def update(
    agent: TD3Agent, batch: Batch, config: TD3Config, generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    """One critic step; every ``policy_delay``-th call also an actor step and target updates."""
    obs, next_obs, critic_obs, next_critic_obs = update_inputs(
        agent.obs_norm(batch.obs), agent.obs_norm(batch.next_obs), batch, config, generator
    )
    target = critic_target(
        agent, next_obs, batch.reward, batch.terminated, config, generator, next_critic_obs
    )
    q_loss = critic_loss(agent.critic1, agent.critic2, critic_obs, batch.action, target)
    agent.critic_optimizer.zero_grad(set_to_none=True)
    q_loss.backward()
    agent.critic_optimizer.step()
    agent.num_updates += 1
    metrics = {"critic_loss": q_loss.detach(), "q": target.mean()}

    if agent.num_updates % config.policy_delay == 0:
        pi_loss = actor_loss(agent.actor, agent.critic1, obs, critic_obs)
        agent.actor_optimizer.zero_grad(set_to_none=True)
        pi_loss.backward()
        agent.actor_optimizer.step()
        soft_update(agent.critic1_target, agent.critic1, config.tau)
        soft_update(agent.critic2_target, agent.critic2, config.tau)
        soft_update(agent.actor_target, agent.actor, config.tau)
        metrics["actor_loss"] = pi_loss.detach()
    return metrics


# ---------------------------------------------------------------------------- training
def make_learner(spec: EnvSpec, config: TD3Config, generator: torch.Generator) -> Learner:
    """The agent as :func:`uavrl.algos.off_policy.train_off_policy` drives it: act with the
    actor plus Gaussian noise; the update counter (for ``policy_delay``) is checkpointed."""
    agent = make_agent(
        spec.obs_size, spec.act_dim, config, spec.device, spec.obs_shape, spec.state_dim
    )
    noise = GaussianNoise(
        spec.num_envs,
        spec.act_dim,
        sigma=config.exploration_noise,
        generator=generator,
        device=spec.device,
    )

    def load_state_dict(state: dict[str, Any]) -> None:
        agent.num_updates = int(state["num_updates"])

    return Learner(
        modules=agent.modules(),
        optimizers=agent.optimizers(),
        explore=partial(noisy_action, agent.actor, agent.obs_norm, noise),
        update=partial(update, agent, config=config, generator=generator),
        observe=partial(update_obs_normalizer, agent.obs_norm),
        state_dict=lambda: {"num_updates": agent.num_updates},
        load_state_dict=load_state_dict,
    )


def train(
    env: Any,
    config: TD3Config | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    demonstrator: Demonstrator | None = None,
) -> TrainResult:
    """Train TD3 on a batched env for ``config.steps`` env steps (see :func:`ddpg.train`)."""
    return train_off_policy(
        ALGO,
        env,
        config if config is not None else TD3Config(),
        make_learner,
        out_dir=out_dir,
        progress=progress,
        resume_from=resume_from,
        env_id=env_id,
        env_kwargs=env_kwargs,
        demonstrator=demonstrator,
    )
