"""Hybrid-action PPO with an LSTM state encoder (the IoT line's algorithm) and its MLP ablation.

The policy acts on a hybrid action space (:mod:`uavrl.core.hybrid`): a Gaussian head for the
continuous path command and, for each of the ``K`` allocation slots (channels), a categorical
head over the ``C`` items (devices) plus "none". Slots are sampled in order and each masks the
items that are unavailable (the observation's availability mask) or already taken by an earlier
slot, so every sampled allocation is feasible; its log-probability is the sum of the path's and
of each slot's conditional log-probability, and the same masking is replayed when the update
re-evaluates stored actions.

Encoders: ``obs -> Linear + tanh -> LSTMCell (recurrent=True) -> features``, one for the actor
heads and one for the value head (a shared encoder lets the value loss swamp the policy
gradient). The MLP ablation (``recurrent=False``) replaces each LSTM by a ``Linear + tanh``.

Recurrent minibatches done right: a rollout stores, per env, the LSTM state at its first step
and, per step, whether the obs starts a new episode. The update splits the **envs** into
minibatches and re-runs each minibatch's sequences in time order from the stored initial state,
zeroing the state wherever an episode starts, so the re-evaluated log-probabilities match the
ones of the rollout exactly before the first gradient step (tested).

Read top to bottom: config -> network -> action sampling / evaluation -> losses -> update ->
train loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn

from uavrl.algos.gae import compute_gae
from uavrl.algos.networks import orthogonal_init_
from uavrl.algos.ppo import clipped_surrogate_loss, value_loss
from uavrl.algos.training import (
    TrainingRun,
    TrainResult,
    check_config,
    env_device,
    make_generator,
    optimizer_kwargs,
    resume_state,
    rng_state,
    save_on_interrupt,
)
from uavrl.core.hybrid import HybridSpec, availability_mask, hybrid_spec

ALGO = "hppo"


@dataclass(frozen=True)
class HPPOConfig:
    """Hybrid-action PPO hyperparameters (defaults chosen on IoTCollection-v0 training seeds)."""

    seed: int = 0
    """Seed of torch (network init, sampling) and of the env's first reset."""
    steps: int = 2_000_000
    """Total env steps = transitions, summed over sub-envs; rounded up to whole rollouts."""
    recurrent: bool = True
    """LSTM state encoder (the line's method); False is the MLP ablation."""
    set_encoder: bool = False
    """Device-set encoder with pointer heads (uavrl.algos.set_encoder): one network for any
    device and channel count; the IoT env must have its count layout (count_features)."""
    rollout_steps: int = 128
    """env.step calls per rollout (the length of the recurrent training sequences)."""
    update_epochs: int = 4
    """Passes over each rollout."""
    num_minibatches: int = 4
    """Minibatches per pass; each holds num_envs / num_minibatches whole env sequences."""
    lr: float = 3e-4
    """Adam learning rate."""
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
    ent_coef: float = 0.005
    """Entropy bonus coefficient (path and allocation entropies summed)."""
    max_grad_norm: float = 0.5
    """Global gradient norm clip."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    hidden: int = 128
    """Width of the encoder layers and of the LSTM state."""
    init_log_std: float = -0.5
    """Initial state-independent log standard deviation of the path command."""
    log_every: int = 20_000
    """Env steps between progress.csv rows."""
    checkpoint_every: int = 200_000
    """Env steps between checkpoints (0 = only at the end); needs out_dir."""
    snapshot_every: int = 0
    """Env steps between kept copies of the weights in out_dir/snapshots/step_N, for
    choosing a checkpoint afterwards (0 = keep none); the latest is always in checkpoint/."""
    path_dim: int = 0
    """Size of the path command; filled in from the env by train (0 = not yet known)."""
    num_slots: int = 0
    """Allocation slots K; filled in from the env by train."""
    num_choices: int = 0
    """Items per slot C (without "none"); filled in from the env by train."""

    ENV_FIELDS: ClassVar[tuple[str, ...]] = ("path_dim", "num_slots", "num_choices")
    """Fields that train fills in from the env (0 until then)."""

    def __post_init__(self) -> None:
        check_config(
            self,
            positive=(
                "steps", "rollout_steps", "update_epochs", "num_minibatches", "lr",
                "clip_coef", "max_grad_norm", "log_every", "hidden",
            ),
            unit=("gamma", "gae_lambda"),
            non_negative=("checkpoint_every", "snapshot_every", "vf_coef", "ent_coef"),
        )  # fmt: skip

    @property
    def spec(self) -> HybridSpec:
        return HybridSpec(self.path_dim, self.num_slots, self.num_choices)


PRESETS: dict[str, Callable[[], HPPOConfig]] = {
    "lstm": HPPOConfig,
    "mlp": lambda: HPPOConfig(recurrent=False),
    "set": lambda: HPPOConfig(set_encoder=True),
}


# ---------------------------------------------------------------------------- network
def make_core(hidden: int, recurrent: bool) -> nn.Module:
    """An encoder's core: an LSTM cell (orthogonal weights, zero biases) or, for the MLP
    ablation, a Linear layer (its tanh is applied by the caller)."""
    if not recurrent:
        core = nn.Linear(hidden, hidden)
        orthogonal_init_(core, math.sqrt(2.0))
        return core
    cell = nn.LSTMCell(hidden, hidden)
    for name, param in cell.named_parameters():
        if "bias" in name:
            nn.init.zeros_(param)
        else:
            nn.init.orthogonal_(param, 1.0)
    return cell


class Encoder(nn.Module):
    """``obs -> Linear + tanh -> LSTMCell`` (recurrent) or ``-> Linear + tanh`` (MLP)."""

    def __init__(self, obs_dim: int, hidden: int, recurrent: bool) -> None:
        super().__init__()
        self.hidden, self.recurrent = hidden, recurrent
        self.embed = nn.Linear(obs_dim, hidden)
        orthogonal_init_(self.embed, math.sqrt(2.0))
        self.core = make_core(hidden, recurrent)

    def forward(self, obs: torch.Tensor, state):
        x = torch.tanh(self.embed(obs))
        if not self.recurrent:
            return torch.tanh(self.core(x)), None
        h, c = self.core(x, state)
        return h, (h, c)


class HybridActorCritic(nn.Module):
    """Actor (encoder + Gaussian path head + K masked categorical heads) and critic (its own
    encoder + value head). Separate encoders: a shared one lets the value loss, whose scale
    is the return's, swamp the policy gradient under global gradient clipping.

    Shapes: ``obs (B, obs_dim)``; recurrent state ``(h_actor, c_actor, h_critic, c_critic)``
    each ``(B, hidden)``, ``None`` for the MLP.
    """

    def __init__(self, obs_dim: int, spec: HybridSpec, hidden: int, recurrent: bool,
                 init_log_std: float) -> None:  # fmt: skip
        super().__init__()
        self.spec, self.hidden, self.recurrent = spec, hidden, recurrent
        self.actor = Encoder(obs_dim, hidden, recurrent)
        self.critic = Encoder(obs_dim, hidden, recurrent)
        self.path_mean = nn.Linear(hidden, spec.path_dim)
        orthogonal_init_(self.path_mean, 0.01)
        self.path_log_std = nn.Parameter(torch.full((spec.path_dim,), float(init_log_std)))
        self.slot_logits = nn.Linear(hidden, spec.num_slots * (spec.num_choices + 1))
        orthogonal_init_(self.slot_logits, 0.01)
        self.value = nn.Linear(hidden, 1)
        orthogonal_init_(self.value, 1.0)

    def availability(self, obs: torch.Tensor) -> torch.Tensor:
        """The availability mask ``(B, C)`` bool at the end of the observation."""
        return availability_mask(obs, self.spec)

    def initial_state(self, batch: int, device: torch.device | str = "cpu"):
        """Zero LSTM states (4 tensors ``(batch, hidden)``); ``None`` for the MLP."""
        if not self.recurrent:
            return None
        return tuple(torch.zeros(batch, self.hidden, device=device) for _ in range(4))

    def encode(self, obs: torch.Tensor, state, starts: torch.Tensor | None = None):
        """Actor and critic features ``(B, 2, hidden)`` and the next state; ``starts`` (B,)
        bool zeroes the state of rows whose obs begins an episode."""
        if self.recurrent and starts is not None:
            keep = (~starts).to(obs.dtype)[:, None]
            state = tuple(s * keep for s in state)
        actor_state = None if state is None else state[:2]
        critic_state = None if state is None else state[2:]
        actor, actor_state = self.actor(obs, actor_state)
        critic, critic_state = self.critic(obs, critic_state)
        next_state = None if state is None else (*actor_state, *critic_state)
        return torch.stack([actor, critic], dim=-2), next_state

    def encode_sequence(self, obs: torch.Tensor, state, starts: torch.Tensor):
        """Features ``(T, B, 2, hidden)`` of sequences ``obs (T, B, obs_dim)`` in time order."""
        if not self.recurrent:
            return self.encode(obs.reshape(-1, obs.shape[-1]), None)[0].view(
                *obs.shape[:2], 2, self.hidden
            )
        out = []
        for t in range(obs.shape[0]):
            features, state = self.encode(obs[t], state, starts[t])
            out.append(features)
        return torch.stack(out)

    def heads(self, features: torch.Tensor):
        """Path mean (B, P), path std (P,), slot logits (B, K, C + 1) and value (B,)."""
        spec = self.spec
        actor, critic = features[..., 0, :], features[..., 1, :]
        logits = self.slot_logits(actor).view(-1, spec.num_slots, spec.num_choices + 1)
        return (
            self.path_mean(actor),
            self.path_log_std.exp(),
            logits,
            self.value(critic).squeeze(-1),
        )


def _slot_mask(available: torch.Tensor, taken: torch.Tensor) -> torch.Tensor:
    """Allowed choices of the next slot ``(B, C + 1)``: available and not taken, or none."""
    none = torch.ones_like(available[:, :1])
    return torch.cat([available & ~taken, none], dim=-1)


def sample_allocation(
    logits: torch.Tensor, available: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample slots in order with masking. Returns ``(allocation (B, K) int64 with none = C,
    log_prob (B,), entropy (B,))``."""
    batch, slots, width = logits.shape
    taken = torch.zeros_like(available)
    choices, log_prob, entropy = [], 0.0, 0.0
    for k in range(slots):
        masked = logits[:, k].masked_fill(~_slot_mask(available, taken), -1e9)
        log_p = torch.log_softmax(masked, dim=-1)
        u = torch.rand(batch, 1, generator=generator, device=logits.device)
        choice = (log_p.exp().cumsum(-1) < u).sum(-1).clamp(max=width - 1)
        choices.append(choice)
        log_prob = log_prob + log_p.gather(1, choice[:, None]).squeeze(1)
        entropy = entropy - (log_p.exp() * log_p).sum(-1)
        taken = taken | _one_hot_items(choice, width - 1)
    return torch.stack(choices, dim=1), log_prob, entropy


def evaluate_allocation(
    logits: torch.Tensor, available: torch.Tensor, allocation: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-probability and entropy ``(B,)`` of a stored allocation under the same masking."""
    width = logits.shape[-1]
    taken = torch.zeros_like(available)
    log_prob, entropy = 0.0, 0.0
    for k in range(logits.shape[1]):
        masked = logits[:, k].masked_fill(~_slot_mask(available, taken), -1e9)
        log_p = torch.log_softmax(masked, dim=-1)
        log_prob = log_prob + log_p.gather(1, allocation[:, k : k + 1]).squeeze(1)
        entropy = entropy - (log_p.exp() * log_p).sum(-1)
        taken = taken | _one_hot_items(allocation[:, k], width - 1)
    return log_prob, entropy


def greedy_allocation_argmax(logits: torch.Tensor, available: torch.Tensor) -> torch.Tensor:
    """The deterministic allocation: each slot in order takes its most probable allowed choice."""
    width = logits.shape[-1]
    taken = torch.zeros_like(available)
    choices = []
    for k in range(logits.shape[1]):
        masked = logits[:, k].masked_fill(~_slot_mask(available, taken), -1e9)
        choice = masked.argmax(-1)
        choices.append(choice)
        taken = taken | _one_hot_items(choice, width - 1)
    return torch.stack(choices, dim=1)


def _one_hot_items(choice: torch.Tensor, num_items: int) -> torch.Tensor:
    """``(B, C)`` bool, True at ``choice`` (a "none" choice, = C, marks nothing)."""
    return torch.arange(num_items, device=choice.device)[None, :] == choice[:, None]


def path_log_prob(mean: torch.Tensor, std: torch.Tensor, action: torch.Tensor):
    """Log-probability ``(B,)`` and entropy ``(B,)`` of raw path samples under ``N(mean, std)``."""
    dist = torch.distributions.Normal(mean, std.expand_as(mean))
    return dist.log_prob(action).sum(-1), dist.entropy().sum(-1)


# ---------------------------------------------------------------------------- policy
class HybridPolicy:
    """The trained agent as a :class:`~uavrl.core.policy.Policy` on a hybrid task.

    ``act(obs, state) -> ({"path": mean clipped to [-1, 1], "allocation": masked argmax},
    state)``; the state is the LSTM's ``(h, c)`` (``None`` for the MLP ablation).
    """

    def __init__(self, net: HybridActorCritic, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.net = net.to(self.device).eval()

    def modules(self) -> dict[str, nn.Module]:
        return {"net": self.net}

    def to(self, device: str | torch.device) -> HybridPolicy:
        return HybridPolicy(self.net, device)

    @property
    def any_counts(self) -> bool:
        """Whether the network flies any device and channel count (the set encoder)."""
        return hasattr(self.net, "for_counts")

    def for_counts(self, num_devices: int, num_slots: int) -> HybridPolicy:
        """The same weights for a task of ``num_devices`` devices and ``num_slots``
        channels (set encoder only)."""
        if not self.any_counts:
            raise ValueError("only a set-encoder policy can change its device and channel count")
        return HybridPolicy(self.net.for_counts(num_devices, num_slots), self.device)

    def initial_state(self, num_envs: int):
        return self.net.initial_state(num_envs, self.device)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, state: Any = None):
        obs = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        if state is None and self.net.recurrent:
            state = self.initial_state(obs.shape[0])
        features, state = self.net.encode(obs, state)
        mean, _, logits, _ = self.net.heads(features)
        allocation = greedy_allocation_argmax(logits, self.net.availability(obs))
        return {"path": mean.clamp(-1.0, 1.0), "allocation": allocation}, state


def make_policy(obs_dim: int, act_dim: int, config: HPPOConfig) -> HybridPolicy:
    """Evaluation policy of a checkpoint (``act_dim = path_dim + num_slots``)."""
    if config.path_dim + config.num_slots != act_dim:
        raise ValueError(
            f"act_dim {act_dim} != path_dim {config.path_dim} + num_slots {config.num_slots}"
        )
    return HybridPolicy(build_network(obs_dim, config))


def build_network(obs_dim: int, config: HPPOConfig) -> nn.Module:
    """The actor-critic of ``config``: flat (:class:`HybridActorCritic`) or device-set
    (:class:`uavrl.algos.set_encoder.SetActorCritic`)."""
    if config.set_encoder:
        from uavrl.algos.set_encoder import SetActorCritic, count_layout_devices

        count_layout_devices(obs_dim)  # a clear error for a task without the count layout
        return SetActorCritic(config.spec, config.hidden, config.recurrent, config.init_log_std)
    return HybridActorCritic(
        obs_dim, config.spec, config.hidden, config.recurrent, config.init_log_std
    )


# ---------------------------------------------------------------------------- losses
@dataclass(frozen=True)
class SequenceBatch:
    """Whole env sequences of a rollout, time-major: ``obs (T, B, obs_dim)``, ``starts``
    (T, B) bool, ``paths (T, B, P)`` raw samples, ``allocations (T, B, K)``, ``log_probs``,
    ``advantages``, ``returns``, ``values`` (T, B); ``state`` the LSTM state at ``t = 0``."""

    obs: torch.Tensor
    starts: torch.Tensor
    paths: torch.Tensor
    allocations: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    values: torch.Tensor
    state: Any


def evaluate_sequences(net: HybridActorCritic, batch: SequenceBatch):
    """Re-run a minibatch's sequences: new log-probs, entropies and values, each ``(T, B)``."""
    T, B = batch.obs.shape[:2]
    features = net.encode_sequence(batch.obs, batch.state, batch.starts)
    mean, std, logits, values = net.heads(features.reshape(T * B, 2, -1))
    flat_obs = batch.obs.reshape(T * B, -1)
    path_lp, path_ent = path_log_prob(mean, std, batch.paths.reshape(T * B, -1))
    alloc_lp, alloc_ent = evaluate_allocation(
        logits, net.availability(flat_obs), batch.allocations.reshape(T * B, -1)
    )
    shape = (T, B)
    return (
        (path_lp + alloc_lp).view(shape),
        (path_ent + alloc_ent).view(shape),
        values.view(shape),
    )


def hppo_loss(net: HybridActorCritic, batch: SequenceBatch, config: HPPOConfig):
    """Minibatch loss ``policy + vf_coef value - ent_coef entropy`` and diagnostics."""
    log_prob, entropy, values = evaluate_sequences(net, batch)
    log_ratio = log_prob - batch.log_probs
    ratio = log_ratio.exp()
    advantages = batch.advantages
    if config.norm_adv and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = clipped_surrogate_loss(ratio, advantages, config.clip_coef)
    v_loss = value_loss(values, batch.returns)
    loss = pg_loss + config.vf_coef * v_loss - config.ent_coef * entropy.mean()
    with torch.no_grad():
        metrics = {
            "policy_loss": pg_loss.detach(),
            "value_loss": v_loss.detach(),
            "entropy": entropy.mean().detach(),
            "approx_kl": ((ratio - 1) - log_ratio).mean(),
            "clip_frac": ((ratio - 1.0).abs() > config.clip_coef).float().mean(),
        }
    return loss, metrics


def _select(state, idx: torch.Tensor):
    return None if state is None else tuple(s[idx] for s in state)


def update(
    net: HybridActorCritic,
    optimizer: torch.optim.Optimizer,
    rollout: SequenceBatch,
    config: HPPOConfig,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """``update_epochs`` passes; each splits the envs into ``num_minibatches`` groups of
    whole sequences (time order kept). Returns the last minibatch's metrics."""
    num_envs = rollout.obs.shape[1]
    per_batch = max(1, num_envs // config.num_minibatches)
    metrics: dict[str, torch.Tensor] = {}
    for _ in range(config.update_epochs):
        order = torch.randperm(num_envs, generator=generator, device=rollout.obs.device)
        for start in range(0, num_envs - per_batch + 1, per_batch):
            idx = order[start : start + per_batch]
            mb = SequenceBatch(
                *(
                    getattr(rollout, f)[:, idx]
                    for f in list(SequenceBatch.__dataclass_fields__)[:-1]
                ),
                state=_select(rollout.state, idx),
            )
            loss, metrics = hppo_loss(net, mb, config)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), config.max_grad_norm, foreach=True)
            optimizer.step()
    var_returns = rollout.returns.var()
    metrics["explained_variance"] = 1 - (rollout.returns - rollout.values).var() / var_returns
    return metrics


# ---------------------------------------------------------------------------- train loop
def _train_state(optimizer, generator, step) -> dict[str, Any]:
    return {
        "step": step,
        "optimizers": {"hppo": optimizer.state_dict()},
        "rng": rng_state(generator),
    }


def _detach(state):
    return None if state is None else tuple(s.detach().clone() for s in state)


def train(
    env: Any,
    config: HPPOConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> TrainResult:
    """Train hybrid PPO on a batched hybrid-action env for ``config.steps`` env steps."""
    config = config if config is not None else HPPOConfig()
    spec = hybrid_spec(env.single_action_space)
    config = replace(
        config, path_dim=spec.path_dim, num_slots=spec.num_slots, num_choices=spec.num_choices
    )
    obs_dim = int(env.single_observation_space.shape[0])
    act_dim = spec.path_dim + spec.num_slots
    device, num_envs, T = env_device(env), env.num_envs, config.rollout_steps
    if num_envs < config.num_minibatches:
        raise ValueError(
            f"num_envs ({num_envs}) must be >= num_minibatches ({config.num_minibatches}): "
            "minibatches hold whole env sequences"
        )

    torch.manual_seed(config.seed)
    net = build_network(obs_dim, config).to(device)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr, eps=1e-5, **optimizer_kwargs())
    generator = make_generator(config.seed, device)
    _, start_step, reset_seed = resume_state(
        resume_from, ALGO, config.seed, obs_dim, act_dim, {"net": net}, {"hppo": optimizer},
        generator,
    )  # fmt: skip
    run = TrainingRun(
        algo=ALGO, config=config, obs_dim=obs_dim, act_dim=act_dim, num_envs=num_envs,
        start_step=start_step, total_steps=config.steps, log_every=config.log_every,
        checkpoint_every=config.checkpoint_every, out_dir=out_dir, progress=progress,
        env_id=env_id, env_kwargs=env_kwargs, snapshot_every=config.snapshot_every,
    )  # fmt: skip

    def save() -> None:
        run.save({"net": net}, _train_state(optimizer, generator, run.step))

    def buf(*shape, dtype=torch.float32):
        return torch.zeros(T, num_envs, *shape, dtype=dtype, device=device)

    obs_buf, starts_buf = buf(obs_dim), buf(dtype=torch.bool)
    path_buf, alloc_buf = buf(spec.path_dim), buf(spec.num_slots, dtype=torch.long)
    log_prob_buf, value_buf, reward_buf = buf(), buf(), buf()
    boot_buf = buf()
    terminated_buf, truncated_buf = buf(dtype=torch.bool), buf(dtype=torch.bool)
    metrics: dict[str, torch.Tensor] = {}

    obs, _ = env.reset(seed=reset_seed)
    state = net.initial_state(num_envs, device)
    starts = torch.ones(num_envs, dtype=torch.bool, device=device)
    with save_on_interrupt(run, save):
        while run.step < config.steps:
            if config.anneal_lr:
                for group in optimizer.param_groups:
                    group["lr"] = config.lr * max(0.0, 1.0 - run.step / config.steps)
            initial_state = _detach(state)
            for t in range(T):
                with torch.no_grad():
                    features, next_state = net.encode(obs, state, starts)
                    mean, std, logits, value = net.heads(features)
                    path = mean + std * torch.randn(mean.shape, generator=generator, device=device)
                    allocation, alloc_lp, _ = sample_allocation(
                        logits, net.availability(obs), generator
                    )
                    path_lp, _ = path_log_prob(mean, std, path)
                action = {"path": path.clamp(-1.0, 1.0), "allocation": allocation}
                next_obs, reward, terminated, truncated, info = env.step(action)
                obs_buf[t], starts_buf[t], path_buf[t], alloc_buf[t] = obs, starts, path, allocation
                log_prob_buf[t], value_buf[t], reward_buf[t] = path_lp + alloc_lp, value, reward
                terminated_buf[t], truncated_buf[t] = terminated, truncated
                if bool(truncated.any()):
                    with torch.no_grad():  # bootstrap a time-limit cut from its true last obs
                        final, _ = net.encode(info["final_obs"], next_state)
                        boot_buf[t] = net.heads(final)[3]
                obs, state = next_obs, next_state
                starts = terminated | truncated
                run.record(info, metrics)

            with torch.no_grad():
                features, _ = net.encode(obs, state, starts)
                last_value = net.heads(features)[3]
            next_values = torch.cat([value_buf[1:], last_value[None]])
            next_values = torch.where(truncated_buf, boot_buf, next_values)
            advantages, returns = compute_gae(
                reward_buf, value_buf, next_values, terminated_buf, truncated_buf,
                config.gamma, config.gae_lambda,
            )  # fmt: skip
            rollout = SequenceBatch(
                obs=obs_buf, starts=starts_buf, paths=path_buf, allocations=alloc_buf,
                log_probs=log_prob_buf.clone(), advantages=advantages, returns=returns,
                values=value_buf.clone(), state=initial_state,
            )  # fmt: skip
            metrics = update(net, optimizer, rollout, config, generator)
            if run.checkpoint_due():
                save()
    save()
    return run.finish()
