"""PPO (Schulman et al., 2017) with clipped surrogate, GAE and minibatches over ``T * N``.

Each iteration collects ``rollout_steps`` env.step calls from all ``N`` sub-envs, computes
truncation-aware GAE (a truncated step bootstraps from ``V(info["final_obs"])``), then runs
``update_epochs`` passes of ``num_minibatches`` minibatches. Actions are sampled from an
unbounded Gaussian and clipped to the action space only when stepping the env; the raw sample
is kept for the log-probability. Observation-normaliser statistics are frozen during a
rollout and its update (so old and new log-probabilities see the same inputs) and updated with
the rollout's observations afterwards. Read top to bottom: config -> agent -> losses ->
update -> train loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uavrl.algos.gae import compute_gae
from uavrl.algos.networks import (
    GaussianActor,
    ValueCritic,
    make_obs_normalizer,
    update_obs_normalizer,
)
from uavrl.algos.policies import ActorPolicy
from uavrl.algos.training import (
    TrainResult,
    action_bounds,
    check_config,
    env_device,
    env_dims,
    make_generator,
    optimizer_kwargs,
    resume_state,
    rng_state,
    save_on_interrupt,
    start_run,
)

ALGO = "ppo"


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters; defaults follow CleanRL's continuous-control PPO, with shorter
    rollouts and fewer minibatches because a batched env supplies many sub-envs."""

    seed: int = 0
    """Seed of torch (network init, sampling) and of the env's first reset."""
    steps: int = 1_000_000
    """Total env steps = transitions, summed over sub-envs; rounded up to whole rollouts."""
    rollout_steps: int = 64
    """env.step calls per rollout; a rollout holds rollout_steps * num_envs transitions."""
    update_epochs: int = 10
    """Passes over each rollout."""
    num_minibatches: int = 8
    """Minibatches per pass (each of rollout_steps * num_envs / num_minibatches rows)."""
    lr: float = 3e-4
    """Adam learning rate (actor and critic share one optimiser)."""
    anneal_lr: bool = True
    """Decay the learning rate linearly to 0 over the run."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_coef: float = 0.2
    """Surrogate clipping range epsilon."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    max_grad_norm: float = 0.5
    """Global gradient norm clip."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    target_kl: float = 0.0
    """Stop the epochs of an update early when the approximate KL exceeds this (0 = never)."""
    actor_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the actor mean network (tanh)."""
    critic_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the value network (tanh)."""
    init_log_std: float = 0.0
    """Initial state-independent log standard deviation of the actions."""
    normalize_obs: bool = True
    """Normalise observations with running mean/std (saved with the weights)."""
    log_every: int = 10_000
    """Env steps between progress.csv rows."""
    checkpoint_every: int = 100_000
    """Env steps between checkpoints (0 = only at the end); needs out_dir."""
    snapshot_every: int = 0
    """Env steps between kept copies of the weights in out_dir/snapshots/step_N, for
    choosing a checkpoint afterwards (0 = keep none); the latest is always in checkpoint/."""

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "steps",
                "rollout_steps",
                "update_epochs",
                "num_minibatches",
                "lr",
                "clip_coef",
                "max_grad_norm",
                "log_every",
            ),
            unit=("gamma", "gae_lambda"),
            non_negative=("target_kl", "checkpoint_every", "vf_coef", "ent_coef", "snapshot_every"),
        )


PRESETS: dict[str, Callable[[], PPOConfig]] = {"default": PPOConfig}


@dataclass
class PPOAgent:
    actor: GaussianActor
    critic: ValueCritic
    obs_norm: nn.Module
    optimizer: torch.optim.Optimizer

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic, "obs_norm": self.obs_norm}


def make_agent(
    obs_dim: int, act_dim: int, config: PPOConfig, device: str | torch.device = "cpu"
) -> PPOAgent:
    actor = GaussianActor(obs_dim, act_dim, config.actor_hidden, config.init_log_std).to(device)
    critic = ValueCritic(obs_dim, config.critic_hidden).to(device)
    params = [*actor.parameters(), *critic.parameters()]
    return PPOAgent(
        actor=actor,
        critic=critic,
        obs_norm=make_obs_normalizer(obs_dim, config.normalize_obs).to(device),
        optimizer=torch.optim.Adam(params, lr=config.lr, eps=1e-5, **optimizer_kwargs()),
    )


def make_policy(obs_dim: int, act_dim: int, config: PPOConfig) -> ActorPolicy:
    """Evaluation policy: the Gaussian mean, clipped to [-1, 1]."""
    return ActorPolicy(
        GaussianActor(obs_dim, act_dim, config.actor_hidden, config.init_log_std),
        make_obs_normalizer(obs_dim, config.normalize_obs),
    )


@dataclass(frozen=True)
class Rollout:
    """One rollout, flattened to ``B = T * N`` rows: ``obs (B, obs_dim)`` (normalised),
    ``actions (B, act_dim)`` (raw samples), ``log_probs``, ``advantages``, ``returns``,
    ``values`` (all ``(B,)``)."""

    obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    values: torch.Tensor


# ---------------------------------------------------------------------------- losses
def clipped_surrogate_loss(
    ratio: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> torch.Tensor:
    """``mean(max(-A r, -A clip(r, 1 - eps, 1 + eps)))`` (the negated PPO-clip objective)."""
    unclipped = -advantages * ratio
    clipped = -advantages * ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef)
    return torch.maximum(unclipped, clipped).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """``0.5 mean((V(s) - R)^2)``."""
    return 0.5 * (values - returns).square().mean()


def ppo_loss(
    agent: PPOAgent, mb: Rollout, config: PPOConfig
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total minibatch loss ``policy + vf_coef value - ent_coef entropy`` and diagnostics."""
    dist = agent.actor.distribution(mb.obs)
    log_prob = dist.log_prob(mb.actions).sum(-1)
    entropy = dist.entropy().sum(-1).mean()
    log_ratio = log_prob - mb.log_probs
    ratio = log_ratio.exp()
    advantages = mb.advantages
    if config.norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = clipped_surrogate_loss(ratio, advantages, config.clip_coef)
    v_loss = value_loss(agent.critic(mb.obs), mb.returns)
    loss = pg_loss + config.vf_coef * v_loss - config.ent_coef * entropy
    with torch.no_grad():
        metrics = {
            "policy_loss": pg_loss.detach(),
            "value_loss": v_loss.detach(),
            "entropy": entropy.detach(),
            "approx_kl": ((ratio - 1) - log_ratio).mean(),
            "clip_frac": ((ratio - 1.0).abs() > config.clip_coef).float().mean(),
        }
    return loss, metrics


def update(
    agent: PPOAgent, rollout: Rollout, config: PPOConfig, generator: torch.Generator | None = None
) -> dict[str, torch.Tensor]:
    """``update_epochs`` passes of shuffled minibatches; metrics of the last minibatch."""
    batch_size = rollout.obs.shape[0]
    minibatch_size = max(1, batch_size // config.num_minibatches)
    params = [p for group in agent.optimizer.param_groups for p in group["params"]]
    metrics: dict[str, torch.Tensor] = {}
    for _ in range(config.update_epochs):
        order = torch.randperm(batch_size, generator=generator, device=rollout.obs.device)
        for start in range(0, batch_size - minibatch_size + 1, minibatch_size):
            idx = order[start : start + minibatch_size]
            mb = Rollout(*(getattr(rollout, f)[idx] for f in Rollout.__dataclass_fields__))
            loss, metrics = ppo_loss(agent, mb, config)
            agent.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, config.max_grad_norm, foreach=True)
            agent.optimizer.step()
        if config.target_kl > 0 and float(metrics["approx_kl"]) > config.target_kl:
            break
    var_returns = rollout.returns.var()
    metrics["explained_variance"] = 1 - (rollout.returns - rollout.values).var() / var_returns
    return metrics


# ---------------------------------------------------------------------------- train loop
def _train_state(agent, generator, step) -> dict[str, Any]:
    return {
        "step": step,
        "optimizers": {"ppo": agent.optimizer.state_dict()},
        "rng": rng_state(generator),
    }


def train(
    env: Any,
    config: PPOConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> TrainResult:
    """Train PPO on a batched env for ``config.steps`` env steps (see :func:`ddpg.train`)."""
    config = config if config is not None else PPOConfig()
    obs_dim, act_dim = env_dims(env)
    device, num_envs = env_device(env), env.num_envs
    low, high = action_bounds(env)
    T = config.rollout_steps

    torch.manual_seed(config.seed)
    agent = make_agent(obs_dim, act_dim, config, device)
    generator = make_generator(config.seed, device)
    _, start_step, reset_seed = resume_state(
        resume_from,
        ALGO,
        config.seed,
        obs_dim,
        act_dim,
        agent.modules(),
        {"ppo": agent.optimizer},
        generator,
    )
    run = start_run(
        ALGO,
        config,
        env,
        start_step,
        out_dir=out_dir,
        progress=progress,
        env_id=env_id,
        env_kwargs=env_kwargs,
    )

    def save() -> None:
        run.save(agent.modules(), _train_state(agent, generator, run.step))

    obs_buf = torch.zeros(T, num_envs, obs_dim, device=device)
    final_obs_buf = torch.zeros(T, num_envs, obs_dim, device=device)
    action_buf = torch.zeros(T, num_envs, act_dim, device=device)
    log_prob_buf = torch.zeros(T, num_envs, device=device)
    reward_buf = torch.zeros(T, num_envs, device=device)
    terminated_buf = torch.zeros(T, num_envs, dtype=torch.bool, device=device)
    truncated_buf = torch.zeros(T, num_envs, dtype=torch.bool, device=device)
    metrics: dict[str, torch.Tensor] = {}
    obs, _ = env.reset(seed=reset_seed)
    with save_on_interrupt(run, save):
        while run.step < config.steps:
            if config.anneal_lr:
                for group in agent.optimizer.param_groups:
                    group["lr"] = config.lr * max(0.0, 1.0 - run.step / config.steps)

            # collect a rollout with the current policy (normaliser frozen)
            for t in range(T):
                with torch.no_grad():
                    dist = agent.actor.distribution(agent.obs_norm(obs))
                    eps = torch.randn(dist.mean.shape, generator=generator, device=device)
                    action = dist.mean + dist.stddev * eps
                    log_prob_buf[t] = dist.log_prob(action).sum(-1)
                next_obs, reward, terminated, truncated, info = env.step(action.clamp(low, high))
                obs_buf[t], action_buf[t], reward_buf[t] = obs, action, reward
                final_obs_buf[t] = info["final_obs"]
                terminated_buf[t], truncated_buf[t] = terminated, truncated
                obs = next_obs
                run.record(info, metrics)

            # advantages: next value of every step from its true next obs (final_obs)
            with torch.no_grad():
                norm_obs = agent.obs_norm(obs_buf)
                values = agent.critic(norm_obs)
                next_values = agent.critic(agent.obs_norm(final_obs_buf))
            advantages, returns = compute_gae(
                reward_buf,
                values,
                next_values,
                terminated_buf,
                truncated_buf,
                config.gamma,
                config.gae_lambda,
            )
            rollout = Rollout(
                obs=norm_obs.reshape(T * num_envs, obs_dim),
                actions=action_buf.reshape(T * num_envs, act_dim),
                log_probs=log_prob_buf.reshape(-1),
                advantages=advantages.reshape(-1),
                returns=returns.reshape(-1),
                values=values.reshape(-1),
            )
            metrics = update(agent, rollout, config, generator)
            update_obs_normalizer(agent.obs_norm, obs_buf)

            if run.checkpoint_due():
                save()
    save()
    return run.finish()
