"""Small network building blocks shared by the algorithms.

All modules work on batched tensors: observations ``(batch, obs_dim)`` (or camera frames
``(batch, C, H, W)`` through an :class:`ImageEncoder`), actions ``(batch, act_dim)`` in
``[-1, 1]``. Every actor has a ``deterministic(obs)`` method (the action
an evaluation policy takes), so :class:`uavrl.algos.policies.ActorPolicy` can wrap any of them.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import nn


def mlp(
    in_dim: int,
    hidden: tuple[int, ...],
    out_dim: int,
    activation: type[nn.Module] = nn.ReLU,
    output_activation: type[nn.Module] | None = None,
    layer_norm: bool = False,
) -> nn.Sequential:
    """``Linear -> activation`` for each width in ``hidden``, then ``Linear(out_dim)``;
    ``layer_norm``: ``Linear -> LayerNorm -> activation`` (each hidden layer's pre-activations
    normalised over its width, with a learned scale and shift).

    ``output_activation`` (a module class such as ``nn.Tanh``) is appended when given. The
    layers are numbered as in ``nn.Sequential`` (``0.weight``, ``2.weight``, ...; with
    ``layer_norm``, ``0.weight``, ``1.weight`` (the norm), ``3.weight``, ...).
    """
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden:
        norm = [nn.LayerNorm(size)] if layer_norm else []
        layers += [nn.Linear(width, size), *norm, activation()]
        width = size
    layers.append(nn.Linear(width, out_dim))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


class RunningMeanStd(nn.Module):
    """Running mean and variance of observations, applied as ``clip((x - mean) / std)``.

    The statistics are buffers, so they travel in ``state_dict`` and checkpoints. They change only
    through :meth:`update` (never through gradients). Batches are merged with the parallel
    variance formula of Chan et al.
    """

    def __init__(self, dim: int, clip: float = 10.0, epsilon: float = 1e-4) -> None:
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(epsilon))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Merge a batch ``(batch, dim)`` into the statistics."""
        x = x.reshape(-1, self.mean.shape[0]).to(self.mean.dtype)
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        n = x.shape[0]
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta.square() * self.count * n / total
        self.mean += delta * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + 1e-8)).clamp(-self.clip, self.clip)


def make_obs_normalizer(obs_dim: int, enabled: bool) -> nn.Module:
    """A :class:`RunningMeanStd` when ``enabled``, else ``nn.Identity`` (no weights)."""
    return RunningMeanStd(obs_dim) if enabled else nn.Identity()


def update_obs_normalizer(normalizer: nn.Module, obs: torch.Tensor) -> None:
    """Feed ``obs`` to the normaliser if it is a :class:`RunningMeanStd` (no-op otherwise)."""
    if isinstance(normalizer, RunningMeanStd):
        normalizer.update(obs)


class ImageEncoder(nn.Module):
    """Camera frames ``(batch, C, H, W)`` (uint8 0-255, or floats on that scale) -> features
    ``(batch, features)``: ``x / 255 - 0.5``, ``Conv 5x5 stride 2`` then ``Conv 3x3 stride 2``
    layers (ReLU; ``channels`` their widths, "same" padding so each halves H and W), flatten,
    ``Linear -> LayerNorm -> tanh`` (the DrQ/SAC-AE feature trunk: bounded features of unit
    scale whatever the image statistics)."""

    def __init__(
        self, obs_shape: tuple[int, ...], channels: tuple[int, ...], features: int
    ) -> None:
        super().__init__()
        if len(obs_shape) != 3:
            raise ValueError(f"an image encoder needs (C, H, W) observations, got {obs_shape}")
        if not channels:
            raise ValueError("an image encoder needs at least one conv layer")
        layers: list[nn.Module] = []
        c_in, h, w = obs_shape
        for i, c_out in enumerate(channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c_out, k, stride=2, padding=k // 2), nn.ReLU()]
            c_in, h, w = c_out, (h + 1) // 2, (w + 1) // 2
        self.convs = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c_in * h * w, features), nn.LayerNorm(features))
        self.out_dim = features

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = images.float() / 255.0 - 0.5
        return torch.tanh(self.head(self.convs(x).flatten(1)))


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator | None = None):
    """DrQ's augmentation: each image of ``(batch, C, H, W)`` padded by ``pad`` pixels
    (edge-replicated) and cropped back to ``H x W`` at a random offset in ``[0, 2 pad]``
    (per image, the same for its channels), same dtype."""
    if pad <= 0:
        return images
    b, _, h, w = images.shape
    padded = nn.functional.pad(images.float(), (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b, 1), generator=generator, device=images.device)
    rows = (dy + torch.arange(h, device=images.device))[:, None, :, None]  # (b, 1, h, 1)
    cols = (dx + torch.arange(w, device=images.device))[:, None, None, :]  # (b, 1, 1, w)
    batch = torch.arange(b, device=images.device)[:, None, None, None]
    chans = torch.arange(images.shape[1], device=images.device)[None, :, None, None]
    return padded[batch, chans, rows, cols].to(images.dtype)


def encoded_input(obs_dim: int, obs_shape: tuple[int, ...] | None, config: Any):
    """``(MLP input width, encoder or None)`` for observations of ``obs_shape``: flat vectors
    go straight into the MLP (``obs_dim``); camera frames ``(C, H, W)`` through an
    :class:`ImageEncoder` built from ``config.encoder_channels`` and
    ``config.encoder_features``."""
    if obs_shape is None or len(obs_shape) == 1:
        return obs_dim, None
    encoder = ImageEncoder(tuple(obs_shape), config.encoder_channels, config.encoder_features)
    return encoder.out_dim, encoder


class DeterministicActor(nn.Sequential):
    """``obs -> [encoder ->] MLP -> tanh``: a deterministic action in ``[-1, 1]`` (DDPG, TD3).

    Subclasses ``nn.Sequential`` so its weights are named ``0.weight``, ``2.weight``, ...
    (with an ``encoder`` it is layer ``0`` and the MLP follows; ``obs_dim`` is then the
    encoder's ``out_dim``).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        activation: type[nn.Module] = nn.ReLU,
        encoder: nn.Module | None = None,
    ) -> None:
        layers = [] if encoder is None else [encoder]
        super().__init__(*layers, *mlp(obs_dim, hidden, act_dim, activation, nn.Tanh))

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return self(obs)


class CriticQ(nn.Module):
    """Action-value ``Q(s, a) -> (batch,)``.

    ``action_at_layer = k`` feeds the state alone through the first ``k`` hidden layers and
    concatenates the action to their output (the DDPG paper's structure is ``k = 1``: state ->
    ``hidden[0]`` ReLU, concat action -> ``hidden[1:]`` -> linear Q). ``k = 0`` concatenates at
    the input. ``0 <= k <= len(hidden)``. ``layer_norm`` puts a LayerNorm between each hidden
    layer's Linear and its activation (:func:`mlp`).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        action_at_layer: int = 0,
        activation: type[nn.Module] = nn.ReLU,
        encoder: nn.Module | None = None,
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        if encoder is not None:  # image observations: obs_dim is the encoder's out_dim
            self.encoder = encoder
        if not 0 <= action_at_layer <= len(hidden):
            raise ValueError(
                f"action_at_layer must be in [0, {len(hidden)}] for hidden={hidden}, "
                f"got {action_at_layer}"
            )
        state_layers: list[nn.Module] = []
        width = obs_dim
        for size in hidden[:action_at_layer]:
            norm = [nn.LayerNorm(size)] if layer_norm else []
            state_layers += [nn.Linear(width, size), *norm, activation()]
            width = size
        self.state_net = nn.Sequential(*state_layers)
        self.q_net = mlp(
            width + act_dim, hidden[action_at_layer:], 1, activation, layer_norm=layer_norm
        )

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if hasattr(self, "encoder"):
            obs = self.encoder(obs)
        features = self.state_net(obs)
        return self.q_net(torch.cat([features, action], dim=-1)).squeeze(-1)


class SquashedGaussianActor(nn.Module):
    """SAC's policy: ``a = tanh(mu + std * eps)`` with the log-probability of ``a``.

    ``log_std`` is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]``. The log-probability includes the
    tanh change of variables, ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``.
    """

    LOG_STD_MIN = -5.0
    LOG_STD_MAX = 2.0

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        activation: type[nn.Module] = nn.ReLU,
        encoder: nn.Module | None = None,
    ) -> None:
        super().__init__()
        if not hidden:
            raise ValueError("SquashedGaussianActor needs at least one hidden layer")
        if encoder is not None:  # image observations: obs_dim is the encoder's out_dim
            self.encoder = encoder
        self.trunk = mlp(obs_dim, hidden[:-1], hidden[-1], activation, activation)
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def forward(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample ``(action (batch, act_dim), log_prob (batch,))`` with the reparameterisation."""
        h = self.trunk(self._features(obs))
        mu = self.mean(h)
        log_std = self.log_std(h).clamp(self.LOG_STD_MIN, self.LOG_STD_MAX)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        u = mu + log_std.exp() * eps
        log_prob = (-0.5 * eps.square() - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mean(self.trunk(self._features(obs))))

    def _features(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(obs) if hasattr(self, "encoder") else obs


def orthogonal_init_(layer: nn.Linear, gain: float) -> None:
    """Orthogonal weights with ``gain``, zero bias (the PPO implementation detail)."""
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)


class GaussianActor(nn.Module):
    """PPO's policy: ``Normal(mean_net(obs), exp(log_std))`` with a state-independent log-std.

    Samples are unbounded; the train loop clips them to the action space before stepping the
    env and keeps the raw sample for the log-probability. The deterministic action is the mean,
    clipped to ``[-1, 1]``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        init_log_std: float = 0.0,
        activation: type[nn.Module] = nn.Tanh,
    ) -> None:
        super().__init__()
        self.mean_net = mlp(obs_dim, hidden, act_dim, activation)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))
        linears = [m for m in self.mean_net if isinstance(m, nn.Linear)]
        for layer in linears[:-1]:
            orthogonal_init_(layer, math.sqrt(2.0))
        orthogonal_init_(linears[-1], 0.01)

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        mean = self.mean_net(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mean_net(obs).clamp(-1.0, 1.0)


class ValueCritic(nn.Module):
    """State value ``V(s) -> (batch,)`` (PPO)."""

    def __init__(
        self, obs_dim: int, hidden: tuple[int, ...], activation: type[nn.Module] = nn.Tanh
    ) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden, 1, activation)
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        for layer in linears[:-1]:
            orthogonal_init_(layer, math.sqrt(2.0))
        orthogonal_init_(linears[-1], 1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging ``theta_target <- (1 - tau) theta_target + tau theta_source`` for every
    parameter (one fused multi-tensor ``lerp``). Buffers are not touched."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy with ``requires_grad`` off, for target networks."""
    return copy.deepcopy(module).requires_grad_(False)
