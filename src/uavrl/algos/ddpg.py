"""DDPG (Lillicrap et al., 2016) with Ornstein-Uhlenbeck exploration, batched-env native.

Trained by the shared off-policy loop (:mod:`uavrl.algos.off_policy`): one transition from
every sub-env per ``env.step`` into a replay buffer (bootstrapping from ``info["final_obs"]``,
only ``terminated`` is terminal) and ``updates_per_step`` gradient steps per ``env.step``.
Read top to bottom: config -> agent -> losses -> update -> what the loop needs (exploration
with OU noise reset per sub-env at an episode's end, the noise state in checkpoints).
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
from uavrl.algos.noise import NoiseType, make_noise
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

ALGO = "ddpg"


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyperparameters. The defaults are the research line's published set
    (:meth:`paper`); :meth:`tuned` is a stronger starting point for batched training."""

    seed: int = 0
    """Seed of torch (network init, sampling, noise) and of the env's first reset."""
    steps: int = 100_000
    """Total env steps = transitions, summed over sub-envs (one env.step adds num_envs)."""
    learning_starts: int = 1_000
    """Env steps of uniform random actions before the policy acts and updates begin
    (the paper is silent; 1000 is our choice)."""
    buffer_size: int = 10_000
    """Replay buffer capacity in transitions."""
    batch_size: int = 128
    """Transitions per gradient step."""
    gamma: float = 0.9
    """Discount factor."""
    tau: float = 0.005
    """Soft target update rate: target <- (1 - tau) target + tau online (paper silent; the
    DDPG-literature value)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 5e-4
    """Adam learning rate of the critic."""
    actor_hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the actor (ReLU; tanh output)."""
    critic_hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the critic (ReLU; linear Q output)."""
    critic_action_layer: int = 1
    """Hidden layer after which the action joins the critic (0 = at the input; 1 = the DDPG
    paper's state -> hidden[0] -> concat action)."""
    critic_layer_norm: bool = False
    """LayerNorm between each hidden layer of the critic and its ReLU (steadier Q targets)."""
    updates_per_step: float = 1.0
    """Gradient steps per env.step call (i.e. per num_envs transitions); fractions accumulate."""
    noise: NoiseType = NoiseType.OU
    """Exploration noise added to the actor's action: ou or gaussian."""
    noise_sigma: float = 0.2
    """Noise scale sigma (OU diffusion or Gaussian std)."""
    ou_theta: float = 0.15
    """OU mean-reversion rate theta (Lillicrap et al. value; the line's paper is silent)."""
    ou_dt: float = 1.0
    """OU time step dt (per env step)."""
    normalize_obs: bool = False
    """Normalise observations with running mean/std (saved with the weights)."""
    save_buffer: bool = False
    """Store the replay buffer in train_state.pt (exact resume, larger checkpoints)."""
    log_every: int = 2_000
    """Env steps between progress.csv rows."""
    checkpoint_every: int = 20_000
    """Env steps between checkpoints (0 = only at the end); needs out_dir."""
    snapshot_every: int = 0
    """Env steps between kept copies of the weights in out_dir/snapshots/step_N, for
    choosing a checkpoint afterwards (0 = keep none); the latest is always in checkpoint/."""
    encoder_channels: tuple[int, ...] = (16, 32, 32, 32)
    """Image observations: conv widths of the CNN encoder in front of the actor (and of the
    critic unless asymmetric_critic); each conv halves the image."""
    encoder_features: int = 64
    """Image observations: features out of the CNN encoder."""
    asymmetric_critic: bool = False
    """The critic sees the env's privileged true state (info["state"]) instead of the
    observation, in training only; the actor (the deployed policy) still sees the
    observation. Needs a task that reports its state (runway landing)."""
    image_shift: int = 0
    """Image observations: random-shift augmentation of every sampled batch by up to this many
    pixels (DrQ); 0 = none."""
    bc_weight: float = 0.0
    """Weight of a behaviour-cloning term towards a demonstrator's actions (train with a
    demonstrator, --demonstrator): actor loss = -mean Q + bc_weight x mean|Q| x mean squared
    action error (TD3+BC's scaling: the Q term and the cloning term keep their ratio however
    large Q grows); 0 = plain DDPG."""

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
                "encoder_features",
            ),
            unit=("gamma", "tau"),
            non_negative=(
                "updates_per_step",
                "learning_starts",
                "checkpoint_every",
                "snapshot_every",
                "image_shift",
                "bc_weight",
            ),
        )

    @classmethod
    def paper(cls) -> DDPGConfig:
        """The line's published setting: 128-128 actor and critic (action joins after the
        first critic layer), batch 128, buffer 10k, gamma 0.9, Adam 1e-4 / 5e-4, 100k steps,
        OU noise. tau (0.005) and the OU parameters are not given in the paper."""
        return cls()

    @classmethod
    def tuned(cls) -> DDPGConfig:
        """Fast learning on 2 CPU cores with 16 envs: 128-128 nets (update cost dominates on a
        CPU), batch 256, 2 updates per env.step (1 per 8 transitions), gamma 0.98, normalised
        observations. Chosen on urban pursuit: ~90 % success at 0 % density in 280k steps."""
        return cls(
            steps=600_000,
            learning_starts=4_000,
            buffer_size=500_000,
            batch_size=256,
            gamma=0.98,
            actor_lr=3e-4,
            critic_lr=1e-3,
            actor_hidden=(128, 128),
            critic_hidden=(128, 128),
            critic_action_layer=0,
            updates_per_step=2.0,
            normalize_obs=True,
        )

    @classmethod
    def image(cls) -> DDPGConfig:
        """End-to-end from camera frames (the landing line) on 2 CPU cores: a small CNN
        encoder (16-32-32 stride-2 convs, 64 features; sized for 32 x 32 frames) in front of a
        256-256 actor, an asymmetric critic on the true state (cheap, and the actor's gradient
        comes from a well-fitted Q), random-shift augmentation of 2 pixels, buffer 100k
        transitions (3 x 32 x 32 uint8 frames: 0.6 GB; 2.5 GB at 64 x 64), batch 128,
        gamma 0.99, OU noise."""
        return cls(
            steps=500_000,
            learning_starts=5_000,
            buffer_size=100_000,
            batch_size=128,
            gamma=0.99,
            actor_lr=3e-4,
            critic_lr=1e-3,
            actor_hidden=(256, 256),
            critic_hidden=(256, 256),
            critic_action_layer=0,
            updates_per_step=1.0,
            encoder_channels=(16, 32, 32),
            asymmetric_critic=True,
            image_shift=2,
            log_every=5_000,
            checkpoint_every=25_000,
        )


PRESETS: dict[str, Callable[[], DDPGConfig]] = {
    "paper": DDPGConfig.paper,
    "tuned": DDPGConfig.tuned,
    "image": DDPGConfig.image,
}


@dataclass
class DDPGAgent:
    """Online and target networks, observation normaliser and optimisers."""

    actor: DeterministicActor
    critic: CriticQ
    actor_target: DeterministicActor
    critic_target: CriticQ
    obs_norm: nn.Module
    actor_optimizer: torch.optim.Optimizer
    critic_optimizer: torch.optim.Optimizer

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
            "obs_norm": self.obs_norm,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}


def make_agent(
    obs_dim: int,
    act_dim: int,
    config: DDPGConfig,
    device: str | torch.device = "cpu",
    obs_shape: tuple[int, ...] | None = None,
    state_dim: int = 0,
) -> DDPGAgent:
    """Networks and optimisers for flat observations of ``obs_dim`` or, with an image
    ``obs_shape`` ``(C, H, W)``, a CNN encoder in front; an asymmetric critic takes the
    ``state_dim`` privileged state."""
    actor_in, actor_encoder = encoded_input(obs_dim, obs_shape, config)
    critic_in, critic_encoder = critic_input(obs_dim, obs_shape, state_dim, config)
    actor = DeterministicActor(actor_in, act_dim, config.actor_hidden, encoder=actor_encoder)
    critic = CriticQ(
        critic_in, act_dim, config.critic_hidden, config.critic_action_layer,
        encoder=critic_encoder, layer_norm=config.critic_layer_norm,
    )  # fmt: skip
    actor, critic = actor.to(device), critic.to(device)
    images = obs_shape is not None and len(obs_shape) > 1
    return DDPGAgent(
        actor=actor,
        critic=critic,
        actor_target=frozen_copy(actor),
        critic_target=frozen_copy(critic),
        obs_norm=make_obs_normalizer(obs_dim, config.normalize_obs and not images).to(device),
        actor_optimizer=torch.optim.Adam(
            actor.parameters(), lr=config.actor_lr, **optimizer_kwargs()
        ),
        critic_optimizer=torch.optim.Adam(
            critic.parameters(), lr=config.critic_lr, **optimizer_kwargs()
        ),
    )


def make_policy(
    obs_dim: int, act_dim: int, config: DDPGConfig, obs_shape: tuple[int, ...] | None = None
) -> ActorPolicy:
    """An (untrained) evaluation policy with the same modules as the agent's actor."""
    actor_in, encoder = encoded_input(obs_dim, obs_shape, config)
    images = encoder is not None
    return ActorPolicy(
        DeterministicActor(actor_in, act_dim, config.actor_hidden, encoder=encoder),
        make_obs_normalizer(obs_dim, config.normalize_obs and not images),
    )


# ---------------------------------------------------------------------------- losses
@torch.no_grad()
def critic_target(
    actor_target: nn.Module,
    critic_target: nn.Module,
    next_obs: torch.Tensor,
    reward: torch.Tensor,
    terminated: torch.Tensor,
    gamma: float,
    next_critic_obs: torch.Tensor | None = None,
) -> torch.Tensor:
    """TD target ``y = r + gamma (1 - terminated) Q'(s', mu'(s'))``, ``(batch,)``; the critic
    sees ``next_critic_obs`` where given (an asymmetric critic's true state)."""
    critic_obs = next_obs if next_critic_obs is None else next_critic_obs
    next_q = critic_target(critic_obs, actor_target(next_obs))
    return reward + gamma * (1.0 - terminated) * next_q


def critic_loss(
    critic: nn.Module, obs: torch.Tensor, action: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """Mean squared TD error ``mean((Q(s, a) - y)^2)``."""
    return F.mse_loss(critic(obs, action), target)


def actor_loss(
    actor: nn.Module, critic: nn.Module, obs: torch.Tensor, critic_obs: torch.Tensor | None = None
) -> torch.Tensor:
    """Deterministic policy gradient objective ``-mean(Q(s, mu(s)))`` (the critic sees
    ``critic_obs`` where given)."""
    return -critic(obs if critic_obs is None else critic_obs, actor(obs)).mean()


def guided_actor_loss(
    actor: nn.Module,
    critic: nn.Module,
    obs: torch.Tensor,
    guide_action: torch.Tensor,
    bc_weight: float,
    critic_obs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``-mean Q(s, mu(s)) + bc_weight * mean|Q| * mean (mu(s) - a_guide)^2`` and the cloning
    error ``mean (mu(s) - a_guide)^2`` (over rows and action entries; ``guide_action``
    ``(B, act_dim)``). ``mean|Q|`` is detached: it scales the cloning term to the Q term
    (TD3+BC, Fujimoto & Gu 2021, with ``bc_weight`` = 1 / their alpha)."""
    action = actor(obs)
    q = critic(obs if critic_obs is None else critic_obs, action)
    clone_error = (action - guide_action).pow(2).mean()
    return -q.mean() + bc_weight * q.abs().mean().detach() * clone_error, clone_error.detach()


def update(
    agent: DDPGAgent,
    batch: Batch,
    config: DDPGConfig,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """One critic step, one actor step and the soft target updates; detached metrics.
    (``generator`` draws the image augmentation, when the config asks for one.)"""
    obs, next_obs, critic_obs, next_critic_obs = update_inputs(
        agent.obs_norm(batch.obs), agent.obs_norm(batch.next_obs), batch, config, generator
    )
    target = critic_target(
        agent.actor_target,
        agent.critic_target,
        next_obs,
        batch.reward,
        batch.terminated,
        config.gamma,
        next_critic_obs,
    )
    q_loss = critic_loss(agent.critic, critic_obs, batch.action, target)
    agent.critic_optimizer.zero_grad(set_to_none=True)
    q_loss.backward()
    agent.critic_optimizer.step()

    extra = {}
    if config.bc_weight > 0.0:
        if batch.guide_action is None:
            raise ValueError("DDPGConfig.bc_weight > 0 needs a demonstrator's actions in the batch")
        pi_loss, extra["clone_error"] = guided_actor_loss(
            agent.actor, agent.critic, obs, batch.guide_action, config.bc_weight, critic_obs
        )
    else:
        pi_loss = actor_loss(agent.actor, agent.critic, obs, critic_obs)
    agent.actor_optimizer.zero_grad(set_to_none=True)
    pi_loss.backward()
    agent.actor_optimizer.step()

    soft_update(agent.critic_target, agent.critic, config.tau)
    soft_update(agent.actor_target, agent.actor, config.tau)
    metrics = {"critic_loss": q_loss.detach(), "actor_loss": pi_loss.detach(), "q": target.mean()}
    return {**metrics, **extra}


# ---------------------------------------------------------------------------- training
def make_learner(spec: EnvSpec, config: DDPGConfig, generator: torch.Generator) -> Learner:
    """The agent and its exploration noise, as :func:`uavrl.algos.off_policy.train_off_policy`
    drives them: act with the actor plus OU (or Gaussian) noise, whose rows restart at an
    episode's end and whose state is checkpointed."""
    agent = make_agent(
        spec.obs_size, spec.act_dim, config, spec.device, spec.obs_shape, spec.state_dim
    )
    noise = make_noise(
        config.noise,
        spec.num_envs,
        spec.act_dim,
        sigma=config.noise_sigma,
        ou_theta=config.ou_theta,
        ou_dt=config.ou_dt,
        generator=generator,
        device=spec.device,
    )
    return Learner(
        modules=agent.modules(),
        optimizers=agent.optimizers(),
        explore=partial(noisy_action, agent.actor, agent.obs_norm, noise),
        update=partial(update, agent, config=config, generator=generator),
        observe=partial(update_obs_normalizer, agent.obs_norm),
        episodes_done=noise.reset,
        state_dict=lambda: {"noise": noise.state_dict()},
        load_state_dict=lambda state: noise.load_state_dict(state["noise"]),
    )


def train(
    env: Any,
    config: DDPGConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    demonstrator: Demonstrator | None = None,
) -> TrainResult:
    """Train DDPG on a batched env for ``config.steps`` env steps (transitions).

    ``out_dir`` receives ``progress.csv``, TensorBoard logs and ``checkpoint/`` (every
    ``checkpoint_every`` steps, at the end, and on KeyboardInterrupt, which is re-raised).
    ``resume_from`` continues a checkpoint's run up to ``config.steps``; ``env_id`` and
    ``env_kwargs`` are recorded in the checkpoint so the env can be rebuilt; a
    ``demonstrator`` flies the warm-up and labels the transitions (``bc_weight``). The loop is
    :func:`uavrl.algos.off_policy.train_off_policy`.
    """
    config = config if config is not None else DDPGConfig()
    if config.bc_weight > 0.0 and demonstrator is None:
        raise ValueError("DDPGConfig.bc_weight > 0 needs a demonstrator (--demonstrator NAME)")
    return train_off_policy(
        ALGO,
        env,
        config,
        make_learner,
        out_dir=out_dir,
        progress=progress,
        resume_from=resume_from,
        env_id=env_id,
        env_kwargs=env_kwargs,
        demonstrator=demonstrator,
    )
