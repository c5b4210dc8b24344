"""CPO, Constrained Policy Optimization (Achiam et al., 2017), on the batched-env contract.

Each epoch collects ``steps_per_epoch`` transitions from all sub-envs at once with the cost
``info["cost"]`` of every step, estimates reward and cost advantages with truncation-aware GAE
(:mod:`uavrl.algos.gae`, one reward critic and one cost critic), and takes one trust-region
step on the Gaussian policy:

    maximise   g^T x                       (g: gradient of the reward surrogate)
    subject to c + b^T x <= 0              (b: gradient of the cost surrogate)
               1/2 x^T H x <= target_kl    (H: Fisher matrix, the Hessian of the mean KL)

``H^-1 g`` and ``H^-1 b`` come from conjugate gradient on Fisher-vector products
(:mod:`uavrl.algos.cg`); the step from the dual (:func:`solve_dual`, five cases: the cost
gradient vanishes; the whole trust region is feasible; feasible and the constraint boundary
cuts the trust region; infeasible with a feasible part inside the trust region; infeasible
everywhere -> a recovery step that only decreases the cost); then a backtracking line search
(:func:`line_search`) accepts the first step fraction whose KL is within ``target_kl``, whose
cost surrogate keeps the linearised constraint, and (when feasible) whose reward surrogate
improved. The critics are regressed on their GAE returns afterwards.

Units of the constraint: ``c = (J_C - cost_limit) / T`` with ``J_C`` the mean episode cost and
``T`` the mean episode length of the latest finished episodes (:class:`EpisodeCosts`), because
the cost surrogate is a per-step mean: an episode's cost changes by about ``T`` times the
per-step change (the ESB-CPO reference code rescales the same way).

The pieces that ESB-CPO (:mod:`uavrl.algos.esb_cpo`) and PPO-Lagrangian
(:mod:`uavrl.algos.ppo_lagrangian`) share live here too: the rollout with a cost channel
(:func:`collect_rollout`), the episode-cost estimate and the critic regression. Read top to
bottom: config -> agent -> rollout -> dual -> line search -> update -> train loop.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from torch import nn

from uavrl.algos.cg import (
    conjugate_gradient,
    flat_grad,
    flat_params,
    gaussian_kl,
    make_fvp,
    set_flat_params,
)
from uavrl.algos.gae import compute_gae
from uavrl.algos.networks import (
    GaussianActor,
    ValueCritic,
    make_obs_normalizer,
    update_obs_normalizer,
)
from uavrl.algos.policies import ActorPolicy
from uavrl.algos.ppo import value_loss
from uavrl.algos.training import (
    TrainingRun,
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
from uavrl.core.config import check_field_types

ALGO = "cpo"


# ---------------------------------------------------------------------------- config
@dataclass(frozen=True)
class CPOConfig:
    """CPO hyperparameters. Defaults: the attitude line's table where it has a value (gamma,
    lambdas, target_kl, critic learning rate and iterations, minibatches, gradient clip,
    10,000 steps per epoch), the usual Safety-Gym cost limit 25, else Achiam's and OmniSafe's
    usual values."""

    seed: int = 0
    """Seed of torch (network init, sampling) and of the env's first reset."""
    steps: int = 1_000_000
    """Total env steps = transitions, summed over sub-envs; rounded up to whole epochs."""
    steps_per_epoch: int = 10_000
    """Transitions per policy update, summed over sub-envs: each epoch is ceil(steps_per_epoch
    / num_envs) env.step calls (the line: 10,000)."""
    cost_limit: float = 25.0
    """d: the allowed mean episode cost (summed info["cost"] per episode); must be > 0."""
    gamma: float = 0.99
    """Discount factor of the reward (the line: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda of the reward advantages (the line's lam: 0.95)."""
    cost_gamma: float = 0.99
    """Discount factor of the cost advantages and cost critic (the line: gamma, 0.99)."""
    cost_gae_lambda: float = 0.95
    """GAE lambda of the cost advantages (the line's lam_c: 0.95)."""
    target_kl: float = 0.01
    """delta: the trust region, mean KL(pi_old || pi_new) <= target_kl (the line: 0.01)."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for H^-1 g and H^-1 b (Achiam's code: 10)."""
    cg_damping: float = 0.1
    """Damping added to the Fisher-vector products, (H + damping I) v (paper silent; the
    usual TRPO value)."""
    backtrack_iters: int = 15
    """Most step fractions the line search tries (1, coeff, coeff^2, ...) before keeping
    the old policy."""
    backtrack_coeff: float = 0.8
    """Factor between successive step fractions of the line search, in (0, 1)."""
    entropy_coef: float = 0.0
    """Entropy bonus added to the reward surrogate (the line's paper preset: 0.01)."""
    vf_lr: float = 1e-3
    """Adam learning rate of the reward and cost critics (the line: 0.001)."""
    train_v_iterations: int = 40
    """Passes of critic regression over each epoch's batch (the line: 40)."""
    num_mini_batches: int = 16
    """Minibatches per critic pass (the line: 16)."""
    max_grad_norm: float = 0.5
    """Gradient norm clip of each critic's regression step (the line: 0.5)."""
    actor_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the Gaussian policy's mean network (tanh)."""
    critic_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer widths of the reward and cost value networks (tanh)."""
    init_log_std: float = -0.5
    """Initial state-independent log standard deviation of the actions (paper silent; the
    SafePO/OmniSafe value)."""
    normalize_obs: bool = True
    """Normalise observations with running mean/std, frozen during each epoch (saved with
    the weights)."""
    max_ep_len: int = 0
    """Episode length T used before any episode has finished (J_C is then the epoch's cost
    rate times T) and, in ESB-CPO, the Saute budget horizon; 0: the env's max_episode_steps
    (the line: 1000, the attitude task's episode)."""
    log_every: int = 10_000
    """Env steps between progress.csv rows."""
    checkpoint_every: int = 100_000
    """Env steps between checkpoints (0 = only at the end); needs out_dir (the line's
    save_freq 10 epochs = 100,000 steps)."""
    snapshot_every: int = 0
    """Env steps between kept copies of the weights in out_dir/snapshots/step_N, for
    choosing a checkpoint afterwards (0 = keep none); the latest is always in checkpoint/."""

    def __post_init__(self) -> None:
        check_field_types(self)
        check_config(
            self,
            positive=(
                "steps",
                "steps_per_epoch",
                "cost_limit",
                "target_kl",
                "cg_iters",
                "backtrack_iters",
                "vf_lr",
                "train_v_iterations",
                "num_mini_batches",
                "max_grad_norm",
                "log_every",
            ),
            unit=("gamma", "gae_lambda", "cost_gamma", "cost_gae_lambda"),
            non_negative=(
                "cg_damping",
                "entropy_coef",
                "max_ep_len",
                "checkpoint_every",
                "snapshot_every",
            ),
        )
        if not 0.0 < self.backtrack_coeff < 1.0:
            raise ValueError(
                f"{type(self).__name__}.backtrack_coeff must be in (0, 1), "
                f"got {self.backtrack_coeff}"
            )


def paper_config() -> CPOConfig:
    """The attitude line's table (Zhao et al. 2024) for the fields CPO has: cost_limit 8,
    500 epochs of 10,000 steps, gamma 0.99, lam = lam_c = 0.95, target_kl 0.01, vf_lr 1e-3,
    40 critic iterations of 16 minibatches, entropy 0.01, grad clip 0.5, episodes of 1000
    steps, a checkpoint every 10 epochs, seed 0 (see docs/safe_rl.md for the mapping)."""
    return CPOConfig(
        seed=0,
        steps=500 * 10_000,
        steps_per_epoch=10_000,
        cost_limit=8.0,
        gamma=0.99,
        gae_lambda=0.95,
        cost_gamma=0.99,
        cost_gae_lambda=0.95,
        target_kl=0.01,
        entropy_coef=0.01,
        vf_lr=1e-3,
        train_v_iterations=40,
        num_mini_batches=16,
        max_grad_norm=0.5,
        max_ep_len=1000,
        checkpoint_every=10 * 10_000,
    )


PRESETS: dict[str, Callable[[], CPOConfig]] = {"default": CPOConfig, "paper": paper_config}


# ---------------------------------------------------------------------------- agent
@dataclass
class CPOAgent:
    """Gaussian policy, reward critic, cost critic, observation normaliser; one Adam over
    both critics (elementwise, so the same as one each; the policy moves by trust-region
    steps, not by an optimiser)."""

    actor: GaussianActor
    critic: ValueCritic
    cost_critic: ValueCritic
    obs_norm: nn.Module
    critic_optimizer: torch.optim.Optimizer

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "cost_critic": self.cost_critic,
            "obs_norm": self.obs_norm,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critics": self.critic_optimizer}


def make_agent(
    obs_dim: int, act_dim: int, config: CPOConfig, device: str | torch.device = "cpu"
) -> CPOAgent:
    actor = GaussianActor(obs_dim, act_dim, config.actor_hidden, config.init_log_std).to(device)
    critic = ValueCritic(obs_dim, config.critic_hidden).to(device)
    cost_critic = ValueCritic(obs_dim, config.critic_hidden).to(device)
    params = [*critic.parameters(), *cost_critic.parameters()]
    return CPOAgent(
        actor=actor,
        critic=critic,
        cost_critic=cost_critic,
        obs_norm=make_obs_normalizer(obs_dim, config.normalize_obs).to(device),
        critic_optimizer=torch.optim.Adam(params, lr=config.vf_lr, **optimizer_kwargs()),
    )


def make_policy(obs_dim: int, act_dim: int, config: CPOConfig) -> ActorPolicy:
    """Evaluation policy: the Gaussian mean, clipped to [-1, 1]."""
    return ActorPolicy(
        GaussianActor(obs_dim, act_dim, config.actor_hidden, config.init_log_std),
        make_obs_normalizer(obs_dim, config.normalize_obs),
    )


# ---------------------------------------------------------------------------- rollout
@dataclass
class RolloutBuffer:
    """One epoch of ``T`` env.step calls from ``N`` sub-envs, all ``(T, N, ...)``: raw
    ``obs`` and ``final_obs`` (the true next obs of each step), raw action samples, their
    log-probabilities, rewards, costs, flags, and (Saute envs) ``final_budget``, the budget
    state after each step."""

    obs: torch.Tensor
    final_obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    rewards: torch.Tensor
    costs: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    final_budget: torch.Tensor

    @classmethod
    def allocate(
        cls, steps: int, num_envs: int, obs_dim: int, act_dim: int, device: torch.device
    ) -> RolloutBuffer:
        def zeros(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(steps, num_envs, *shape, dtype=dtype, device=device)

        return cls(
            obs=zeros(obs_dim),
            final_obs=zeros(obs_dim),
            actions=zeros(act_dim),
            log_probs=zeros(),
            rewards=zeros(),
            costs=zeros(),
            terminated=zeros(dtype=torch.bool),
            truncated=zeros(dtype=torch.bool),
            final_budget=zeros(),
        )


class EpisodeCosts:
    """Each sub-env's running episode cost, and the estimate of ``J_C`` (the mean episode
    cost) and ``T`` (the mean episode length) the constraint uses.

    :meth:`record` adds ``"cost"`` (the episode's summed cost) to ``info["episode"]``, so
    ``progress.csv`` gets an ``episode_cost`` column. :meth:`estimate` returns the mean cost
    and length of the episodes that finished in the current epoch; if none did, those of the
    latest epoch in which some did; before any episode has finished, the epoch's mean cost
    per step times ``max_ep_len`` (and ``max_ep_len``).
    """

    def __init__(self, num_envs: int, device: torch.device, max_ep_len: int) -> None:
        self.running = torch.zeros(num_envs, device=device)
        self.length = torch.zeros(num_envs, device=device)
        self.max_ep_len = int(max_ep_len)
        self.epoch_cost = self.epoch_length = 0.0
        self.epoch_episodes = 0
        self.latest: tuple[float, float] | None = None

    def start_epoch(self) -> None:
        self.epoch_cost = self.epoch_length = 0.0
        self.epoch_episodes = 0

    def record(self, info: dict[str, Any], cost: torch.Tensor) -> dict[str, Any]:
        """Account one env.step's ``cost`` ``(N,)``; returns ``info`` with the finished
        episodes' ``"cost"`` added to ``info["episode"]`` (a new dict; the env's is kept)."""
        self.running += cost
        self.length += 1
        if "_episode" not in info:
            return info
        done = info["_episode"]
        episode = dict(info["episode"])
        episode["cost"] = self.running.clone()
        n = int(done.sum())
        if n:
            self.epoch_cost += float(self.running[done].sum())
            self.epoch_length += float(self.length[done].sum())
            self.epoch_episodes += n
            self.latest = (
                self.epoch_cost / self.epoch_episodes,
                self.epoch_length / self.epoch_episodes,
            )
        self.running = torch.where(done, 0.0, self.running)
        self.length = torch.where(done, 0.0, self.length)
        return {**info, "episode": episode}

    def estimate(self, epoch_cost_rate: float) -> tuple[float, float]:
        """``(J_C, T)``; ``epoch_cost_rate`` is the epoch's mean cost per step (used only
        before the first episode has finished)."""
        if self.latest is not None:
            return self.latest
        return epoch_cost_rate * self.max_ep_len, float(self.max_ep_len)

    def state_dict(self) -> dict[str, Any]:
        return {"latest": None if self.latest is None else list(self.latest)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        latest = state.get("latest")
        self.latest = None if latest is None else (float(latest[0]), float(latest[1]))


def collect_rollout(
    env: Any,
    actor: GaussianActor,
    obs_norm: nn.Module,
    buf: RolloutBuffer,
    obs: torch.Tensor,
    generator: torch.Generator,
    run: TrainingRun,
    metrics: dict[str, Any],
    costs: EpisodeCosts,
) -> torch.Tensor:
    """Fill ``buf`` with ``T`` env.step calls of the current policy from ``obs`` (the
    normaliser frozen); returns the obs to continue from.

    Actions are sampled from the unbounded Gaussian (``mean + std * eps``, eps from
    ``generator``) and clipped to the action space only for ``env.step``; the raw sample is
    kept for the log-probability, as in :mod:`uavrl.algos.ppo`. Every step must report
    ``info["cost"]``.
    """
    low, high = action_bounds(env)
    costs.start_epoch()
    for t in range(buf.obs.shape[0]):
        with torch.no_grad():
            dist = actor.distribution(obs_norm(obs))
            eps = torch.randn(dist.mean.shape, generator=generator, device=dist.mean.device)
            action = dist.mean + dist.stddev * eps
            buf.log_probs[t] = dist.log_prob(action).sum(-1)
        next_obs, reward, terminated, truncated, info = env.step(action.clamp(low, high))
        if "cost" not in info:
            raise ValueError("constrained RL needs the env to report info['cost'] every step")
        cost = info["cost"].to(buf.costs.dtype)
        buf.obs[t], buf.actions[t], buf.rewards[t], buf.costs[t] = obs, action, reward, cost
        buf.final_obs[t] = info["final_obs"]
        buf.terminated[t], buf.truncated[t] = terminated, truncated
        if "final_budget" in info:
            buf.final_budget[t] = info["final_budget"]
        obs = next_obs
        run.record(costs.record(info, cost), metrics)
    return obs


@dataclass(frozen=True)
class Batch:
    """One epoch flattened to ``B = T * N`` rows: normalised ``obs (B, obs_dim)``, raw
    ``actions (B, act_dim)``, ``log_probs``, reward advantages/returns/values, cost
    advantages/returns/values, ``next_cost_values`` (the cost critic at the true next obs),
    ``terminated`` and ``final_budget`` (all ``(B,)``)."""

    obs: torch.Tensor
    actions: torch.Tensor
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    values: torch.Tensor
    cost_advantages: torch.Tensor
    cost_returns: torch.Tensor
    cost_values: torch.Tensor
    next_cost_values: torch.Tensor
    terminated: torch.Tensor
    final_budget: torch.Tensor


@torch.no_grad()
def make_batch(
    buf: RolloutBuffer,
    obs_norm: nn.Module,
    critic: nn.Module,
    cost_critic: nn.Module | None,
    config: Any,
) -> Batch:
    """GAE for reward and (with a ``cost_critic``) cost, each next value from the true next
    obs (``final_obs``; a terminated step bootstraps nothing), flattened to a :class:`Batch`.
    Without a cost critic the cost fields are zeros."""
    T, N = buf.rewards.shape
    norm_obs = obs_norm(buf.obs)
    norm_next = obs_norm(buf.final_obs)
    values, next_values = critic(norm_obs), critic(norm_next)
    advantages, returns = compute_gae(
        buf.rewards,
        values,
        next_values,
        buf.terminated,
        buf.truncated,
        config.gamma,
        config.gae_lambda,
    )
    if cost_critic is not None:
        cost_values, next_cost_values = cost_critic(norm_obs), cost_critic(norm_next)
        cost_advantages, cost_returns = compute_gae(
            buf.costs,
            cost_values,
            next_cost_values,
            buf.terminated,
            buf.truncated,
            config.cost_gamma,
            config.cost_gae_lambda,
        )
    else:
        cost_values = next_cost_values = cost_advantages = cost_returns = torch.zeros_like(values)
    return Batch(
        obs=norm_obs.reshape(T * N, -1),
        actions=buf.actions.reshape(T * N, -1),
        log_probs=buf.log_probs.reshape(-1),
        advantages=advantages.reshape(-1),
        returns=returns.reshape(-1),
        values=values.reshape(-1),
        cost_advantages=cost_advantages.reshape(-1),
        cost_returns=cost_returns.reshape(-1),
        cost_values=cost_values.reshape(-1),
        next_cost_values=next_cost_values.reshape(-1),
        terminated=buf.terminated.reshape(-1),
        final_budget=buf.final_budget.reshape(-1),
    )


def standardize(x: torch.Tensor) -> torch.Tensor:
    """``(x - mean) / (std + 1e-8)`` over all entries."""
    return (x - x.mean()) / (x.std() + 1e-8) if x.numel() > 1 else x - x.mean()


def regress_critics(
    pairs: list[tuple[nn.Module, torch.Tensor]],
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    epochs: int,
    num_mini_batches: int,
    max_grad_norm: float,
    generator: torch.Generator,
) -> list[float]:
    """``epochs`` passes of shuffled minibatches of ``0.5 (V(s) - target)^2`` for every
    ``(critic, targets (B,))``, all on the same minibatches with one backward pass and one
    step of ``optimizer`` (which holds every critic's parameters), each critic's gradient
    clipped to ``max_grad_norm`` on its own; returns each critic's loss on the whole batch
    afterwards."""
    batch_size = obs.shape[0]
    minibatch = max(1, batch_size // num_mini_batches)
    for _ in range(epochs):
        order = torch.randperm(batch_size, generator=generator, device=obs.device)
        shuffled = obs[order]
        targets = [t[order] for _, t in pairs]
        for start in range(0, batch_size - minibatch + 1, minibatch):
            rows = slice(start, start + minibatch)
            x = shuffled[rows]
            loss = sum(value_loss(c(x), t[rows]) for (c, _), t in zip(pairs, targets, strict=True))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for critic, _ in pairs:
                nn.utils.clip_grad_norm_(critic.parameters(), max_grad_norm, foreach=True)
            optimizer.step()
    with torch.no_grad():
        return [float(value_loss(critic(obs), t)) for critic, t in pairs]


# ---------------------------------------------------------------------------- the dual
class CPOCase(enum.Enum):
    """The five cases of CPO's dual, numbered as in Achiam's code (``code``)."""

    INFEASIBLE_RECOVERY = "infeasible-recovery"
    """c > 0 and the constraint boundary misses the trust region: step along -H^-1 b to the
    trust region's edge (only decreases the cost)."""
    INFEASIBLE_INTERSECTS = "infeasible-intersects"
    """c >= 0 and the boundary cuts the trust region: the two-sided optimum."""
    FEASIBLE_INTERSECTS = "feasible-intersects"
    """c < 0 and the boundary cuts the trust region: the two-sided optimum (which may be the
    TRPO step when that step keeps the constraint)."""
    SAFE_TRUST_REGION = "safe-trust-region"
    """c < 0 and the whole trust region keeps the constraint: the TRPO step."""
    NO_COST_GRADIENT = "no-cost-gradient"
    """b^T H^-1 b ~ 0: the constraint cannot be moved to first order; the TRPO step (and
    the line search checks reward and KL only)."""

    @property
    def code(self) -> int:
        return list(CPOCase).index(self)

    @property
    def feasible(self) -> bool:
        """Whether the line search must improve the reward surrogate."""
        return self in (
            CPOCase.FEASIBLE_INTERSECTS,
            CPOCase.SAFE_TRUST_REGION,
            CPOCase.NO_COST_GRADIENT,
        )


@dataclass(frozen=True)
class DualSolution:
    """The dual optimum: the case, ``lam`` (the trust-region multiplier) and ``nu`` (the
    cost-constraint multiplier). The step is ``(H^-1 g - nu H^-1 b) / lam``, or ``-nu H^-1
    b`` in the recovery case."""

    case: CPOCase
    lam: float
    nu: float


def solve_dual(
    q: float, r: float, s: float, c: float, target_kl: float, cost_gradient_tol: float = 1e-8
) -> DualSolution:
    """Solve CPO's dual for ``q = g^T H^-1 g``, ``r = g^T H^-1 b``, ``s = b^T H^-1 b``,
    ``c = J_C - d`` (< 0: feasible) and ``delta = target_kl``.

    With ``x = (H^-1 g - nu H^-1 b) / lam`` the dual is ``min over lam, nu >= 0`` of
    ``(q - 2 nu r + nu^2 s) / (2 lam) - nu c + lam delta``. Its minimiser over ``nu`` is
    ``nu = max(0, lam c + r) / s``, which splits ``lam >= 0`` into the part where ``nu > 0``,
    with ``f_a(lam) = -1/2 (A / lam + B lam) + r c / s`` (``A = q - r^2 / s``, ``B = 2 delta -
    c^2 / s``), and the part where ``nu = 0``, with ``f_b(lam) = -1/2 (q / lam + 2 delta
    lam)``; each is maximised on its interval (``sqrt(A / B)``, ``sqrt(q / (2 delta))``,
    projected) and the better one wins. ``r`` here is ``g^T H^-1 b`` with ``g`` the gradient
    of the reward to *maximise*; Achiam's code writes the same formulas with ``-r`` (its ``g``
    is the gradient of the loss).
    """
    delta = target_kl
    trpo_lam = math.sqrt(max(q, 0.0) / (2.0 * delta))
    if s <= cost_gradient_tol:
        return DualSolution(CPOCase.NO_COST_GRADIENT, trpo_lam, 0.0)
    A = max(q - r * r / s, 0.0)
    B = 2.0 * delta - c * c / s
    if c < 0 and B < 0:
        return DualSolution(CPOCase.SAFE_TRUST_REGION, trpo_lam, 0.0)
    if c >= 0 and B < 0:
        return DualSolution(CPOCase.INFEASIBLE_RECOVERY, 0.0, math.sqrt(2.0 * delta / s))

    # intervals of lam >= 0 where nu > 0 (a: lam c + r > 0) and where nu = 0 (b)
    inf = math.inf
    if c < 0:
        edge = -r / c
        interval_a = (0.0, edge) if edge > 0 else None
        interval_b = (max(edge, 0.0), inf)
    elif c > 0:
        edge = -r / c
        interval_a = (max(edge, 0.0), inf)
        interval_b = (0.0, edge) if edge > 0 else None
    else:  # c == 0: nu > 0 exactly when r > 0, for every lam
        interval_a, interval_b = ((0.0, inf), None) if r > 0 else (None, (0.0, inf))

    def clip(value: float, interval: tuple[float, float]) -> float:
        return min(max(value, interval[0]), interval[1])

    def f_a(lam: float) -> float:
        if lam <= 0.0:
            return -inf if A > 0 else r * c / s
        return -0.5 * (A / lam + B * lam) + r * c / s

    def f_b(lam: float) -> float:
        return -inf if lam <= 0.0 else -0.5 * (q / lam + 2.0 * delta * lam)

    lam_a = clip(math.sqrt(A / B) if B > 0 else inf, interval_a) if interval_a else None
    lam_b = clip(trpo_lam, interval_b) if interval_b else None
    value_a = f_a(lam_a) if lam_a is not None and math.isfinite(lam_a) else -inf
    value_b = f_b(lam_b) if lam_b is not None and math.isfinite(lam_b) else -inf
    lam = lam_a if value_a >= value_b else lam_b
    if lam is None or not math.isfinite(lam):
        lam = trpo_lam
    nu = max(0.0, lam * c + r) / s
    case = CPOCase.FEASIBLE_INTERSECTS if c < 0 else CPOCase.INFEASIBLE_INTERSECTS
    return DualSolution(case, lam, nu)


def cpo_step_direction(
    x: torch.Tensor,
    p: torch.Tensor,
    q: float,
    r: float,
    s: float,
    c: float,
    target_kl: float,
) -> tuple[torch.Tensor, DualSolution]:
    """CPO's step from ``x ~ H^-1 g`` and ``p ~ H^-1 b`` (and ``q, r, s, c`` as in
    :func:`solve_dual`): ``(x - nu p) / lam``, or ``-nu p`` in the recovery case.

    When the dual picks ``lam = 0`` with ``nu > 0`` (``A = 0``: g and b parallel under H),
    the step is its limit, ``-(c / s) p``, the smallest step onto the constraint boundary; a
    TRPO step with ``q = 0`` (no reward gradient) is no step.
    """
    sol = solve_dual(q, r, s, c, target_kl)
    if sol.case is CPOCase.INFEASIBLE_RECOVERY:
        return -sol.nu * p, sol
    if sol.case in (CPOCase.NO_COST_GRADIENT, CPOCase.SAFE_TRUST_REGION):
        return (x / sol.lam if sol.lam > 1e-12 else torch.zeros_like(x)), sol
    if sol.lam <= 1e-12:
        return -(c / s) * p, sol
    return (x - sol.nu * p) / sol.lam, sol


# ---------------------------------------------------------------------------- line search
@dataclass(frozen=True)
class LineSearchProbe:
    """What the line search measures at one step fraction: the mean KL from the old policy,
    the reward surrogate's improvement and the cost surrogate's change (new - old)."""

    kl: float
    reward_improvement: float
    cost_change: float


@dataclass(frozen=True)
class LineSearchResult:
    """``step_fraction`` (0: no step accepted), the number of fractions tried and the probe
    of the accepted one (None when none was)."""

    step_fraction: float
    tries: int
    probe: LineSearchProbe | None


def accepts(probe: LineSearchProbe, *, c: float, case: CPOCase, target_kl: float) -> bool:
    """Whether a step is acceptable: finite; ``kl <= target_kl``; the cost surrogate keeps
    the linearised constraint, ``cost_change <= max(-c, 0)`` (a feasible policy may spend its
    slack ``-c``, an infeasible one must not increase it; not checked when the cost gradient
    vanishes); and, in the feasible cases, ``reward_improvement >= 0``."""
    values = (probe.kl, probe.reward_improvement, probe.cost_change)
    if not all(math.isfinite(v) for v in values):
        return False
    if probe.kl > target_kl:
        return False
    if case is not CPOCase.NO_COST_GRADIENT and probe.cost_change > max(-c, 0.0):
        return False
    return not (case.feasible and probe.reward_improvement < 0.0)


def line_search(
    probe: Callable[[float], LineSearchProbe],
    *,
    c: float,
    case: CPOCase,
    target_kl: float,
    backtrack_coeff: float,
    backtrack_iters: int,
) -> LineSearchResult:
    """Try step fractions ``1, coeff, coeff^2, ...`` (at most ``backtrack_iters``) and return
    the first that :func:`accepts`; ``probe(fraction)`` measures the policy moved by that
    fraction of the step."""
    fraction = 1.0
    for tries in range(1, backtrack_iters + 1):
        measured = probe(fraction)
        if accepts(measured, c=c, case=case, target_kl=target_kl):
            return LineSearchResult(fraction, tries, measured)
        fraction *= backtrack_coeff
    return LineSearchResult(0.0, backtrack_iters, None)


# ---------------------------------------------------------------------------- update
def surrogates(
    actor: GaussianActor,
    batch: Batch,
    advantages: torch.Tensor,
    constraint_advantages: torch.Tensor,
    entropy_coef: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.distributions.Normal]:
    """The reward surrogate ``mean(ratio A) + entropy_coef * entropy`` and the cost
    surrogate ``mean(ratio A_c)`` (``ratio = pi(a|s) / pi_old(a|s)``), and the distribution."""
    dist = actor.distribution(batch.obs)
    ratio = (dist.log_prob(batch.actions).sum(-1) - batch.log_probs).exp()
    reward = (ratio * advantages).mean()
    if entropy_coef:
        reward = reward + entropy_coef * dist.entropy().sum(-1).mean()
    cost = (ratio * constraint_advantages).mean()
    return reward, cost, dist


def cpo_update(
    actor: GaussianActor,
    batch: Batch,
    constraint_advantages: torch.Tensor,
    c: float,
    config: CPOConfig,
) -> dict[str, float]:
    """One CPO step of ``actor`` on ``batch``: reward advantages standardised,
    ``constraint_advantages`` (``(B,)``, CPO's centred cost advantages or ESB-CPO's Lyapunov
    term) as given; ``c`` the per-step constraint value ``(J_C - d) / T``. Returns metrics."""
    advantages = standardize(batch.advantages)
    params = list(actor.parameters())
    with torch.no_grad():
        old = actor.distribution(batch.obs)
        old_mean, old_std = old.mean.clone(), old.stddev.clone()
    reward_old, cost_old, _ = surrogates(
        actor, batch, advantages, constraint_advantages, config.entropy_coef
    )
    g = flat_grad(reward_old, params, retain_graph=True)
    b = flat_grad(cost_old, params)
    fvp = make_fvp(actor, batch.obs, config.cg_damping)
    x = conjugate_gradient(fvp, g, config.cg_iters)
    p = conjugate_gradient(fvp, b, config.cg_iters)
    # the H-Gram matrix of x and p: A = q - r^2 / s >= 0 even when CG is truncated
    hp = fvp(p)
    q, r, s = float(x @ fvp(x)), float(x @ hp), float(p @ hp)
    direction, sol = cpo_step_direction(x, p, q, r, s, c, config.target_kl)
    theta = flat_params(actor)
    reward_old, cost_old = float(reward_old.detach()), float(cost_old.detach())

    def probe(fraction: float) -> LineSearchProbe:
        set_flat_params(actor, theta + fraction * direction)
        with torch.no_grad():
            reward, cost, dist = surrogates(
                actor, batch, advantages, constraint_advantages, config.entropy_coef
            )
            kl = gaussian_kl(old_mean, old_std, dist).mean()
        return LineSearchProbe(float(kl), float(reward) - reward_old, float(cost) - cost_old)

    result = line_search(
        probe,
        c=c,
        case=sol.case,
        target_kl=config.target_kl,
        backtrack_coeff=config.backtrack_coeff,
        backtrack_iters=config.backtrack_iters,
    )
    set_flat_params(actor, theta + result.step_fraction * direction)
    accepted = result.probe or LineSearchProbe(0.0, 0.0, 0.0)
    return {
        "cpo_case": float(sol.case.code),
        "lambda_star": sol.lam,
        "nu_star": sol.nu,
        "q": q,
        "r": r,
        "s": s,
        "c": c,
        "step_fraction": result.step_fraction,
        "line_search_tries": float(result.tries),
        "kl": accepted.kl,
        "reward_improvement": accepted.reward_improvement,
        "cost_surrogate_change": accepted.cost_change,
        "entropy": float(old.entropy().sum(-1).mean()),
    }


# ---------------------------------------------------------------------------- train loop
class ConstraintTerm(Protocol):
    """What the CPO loop asks of a constraint: the per-row constraint advantages of a batch
    (CPO: the centred cost advantages; ESB-CPO: the Lyapunov term) and the state to resume."""

    def __call__(
        self, batch: Batch, episode_cost: float, config: Any
    ) -> tuple[torch.Tensor, dict[str, float]]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class CostAdvantage:
    """CPO's constraint term: the cost advantages, centred over the batch (not scaled: the
    constraint value ``c`` is in the same units)."""

    def __call__(
        self, batch: Batch, episode_cost: float, config: Any
    ) -> tuple[torch.Tensor, dict[str, float]]:
        return batch.cost_advantages - batch.cost_advantages.mean(), {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


def episode_horizon(env: Any, config: Any) -> int:
    """``config.max_ep_len``, or the env's ``max_episode_steps`` when that is 0."""
    horizon = config.max_ep_len or getattr(env, "max_episode_steps", 0)
    if not horizon:
        raise ValueError("set max_ep_len: the env has no max_episode_steps")
    return int(horizon)


def train_constrained(
    env: Any,
    config: CPOConfig,
    *,
    algo: str,
    constraint: ConstraintTerm,
    out_dir: str | Path | None,
    progress: bool,
    resume_from: str | Path | None,
    env_id: str | None,
    env_kwargs: dict[str, Any] | None,
) -> TrainResult:
    """The CPO training loop, with the constraint advantages from ``constraint``; ``algo`` is
    the name its checkpoints carry (``"cpo"``, ``"esb_cpo"``)."""
    obs_dim, act_dim = env_dims(env)
    device, num_envs = env_device(env), env.num_envs
    T = math.ceil(config.steps_per_epoch / num_envs)

    torch.manual_seed(config.seed)
    agent = make_agent(obs_dim, act_dim, config, device)
    generator = make_generator(config.seed, device)
    costs = EpisodeCosts(num_envs, device, episode_horizon(env, config))
    state, start_step, reset_seed = resume_state(
        resume_from,
        algo,
        config.seed,
        obs_dim,
        act_dim,
        agent.modules(),
        agent.optimizers(),
        generator,
    )
    if state:
        costs.load_state_dict(state["episode_costs"])
        constraint.load_state_dict(state["constraint"])
    run = start_run(
        algo,
        config,
        env,
        start_step,
        out_dir=out_dir,
        progress=progress,
        env_id=env_id,
        env_kwargs=env_kwargs,
    )

    def save() -> None:
        train_state = {
            "step": run.step,
            "optimizers": {k: o.state_dict() for k, o in agent.optimizers().items()},
            "rng": rng_state(generator),
            "episode_costs": costs.state_dict(),
            "constraint": constraint.state_dict(),
        }
        run.save(agent.modules(), train_state)

    buf = RolloutBuffer.allocate(T, num_envs, obs_dim, act_dim, device)
    metrics: dict[str, Any] = {}
    obs, _ = env.reset(seed=reset_seed)
    with save_on_interrupt(run, save):
        while run.step < config.steps:
            obs = collect_rollout(
                env, agent.actor, agent.obs_norm, buf, obs, generator, run, metrics, costs
            )
            batch = make_batch(buf, agent.obs_norm, agent.critic, agent.cost_critic, config)
            episode_cost, episode_length = costs.estimate(float(buf.costs.mean()))
            c = (episode_cost - config.cost_limit) / episode_length
            constraint_advantages, extra = constraint(batch, episode_cost, config)
            metrics = cpo_update(agent.actor, batch, constraint_advantages, c, config)
            metrics.update(extra)
            metrics["episode_cost_estimate"] = episode_cost
            v_loss, c_loss = regress_critics(
                [(agent.critic, batch.returns), (agent.cost_critic, batch.cost_returns)],
                agent.critic_optimizer,
                batch.obs,
                config.train_v_iterations,
                config.num_mini_batches,
                config.max_grad_norm,
                generator,
            )
            metrics["value_loss"], metrics["cost_value_loss"] = v_loss, c_loss
            update_obs_normalizer(agent.obs_norm, buf.obs)
            if run.checkpoint_due():
                save()
    save()
    return run.finish()


def train(
    env: Any,
    config: CPOConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    resume_from: str | Path | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> TrainResult:
    """Train CPO on a batched env that reports ``info["cost"]`` for ``config.steps`` env
    steps (see :func:`uavrl.algos.ddpg.train` for the arguments)."""
    return train_constrained(
        env,
        config if config is not None else CPOConfig(),
        algo=ALGO,
        constraint=CostAdvantage(),
        out_dir=out_dir,
        progress=progress,
        resume_from=resume_from,
        env_id=env_id,
        env_kwargs=env_kwargs,
    )
