"""A device-set actor-critic for hybrid PPO: one network for any number of devices and channels.

The flat encoder of :mod:`uavrl.algos.hppo` reads the observation as one vector, so its size
fixes the device count ``D`` and its allocation heads fix the channel count ``K``. This network
reads the IoT task's *count layout* (:mod:`uavrl.tasks.iot_collection`, ``count_features=True``:
``9 + 6 D`` wide, device slots marked present or absent, the usable channel count given) as a
set of devices:

1. every present device ``j`` is embedded from its own features (offset to the UAV, distance,
   remaining data, rate, available) and the global ones (the UAV's state, the usable channel
   and present device counts), by one MLP shared by all devices: ``e_j`` (E);
2. the embeddings are pooled (masked mean and max, which do not depend on the devices' order
   or number) and, with the globals, feed an LSTM cell (the line's memory) whose state is the
   query of a masked attention over the ``e_j``: context ``c``;
3. the path head reads ``[h, c]``; each channel ``k`` (up to :data:`MAX_SLOTS`) has a query
   ``q_k = W [h, c] + s_k`` that *points* at devices, logit ``q_k . (W' e_j) / sqrt(E)``, plus
   a "none" logit; channels beyond the usable count can only choose none. The masked,
   autoregressive slot sampling of :mod:`uavrl.algos.hppo` applies unchanged.

The critic has its own embedding MLP and LSTM (as the flat network does: a shared encoder lets
the value loss swamp the policy gradient) and reads ``[h_critic, pooled]``.

Permuting the device slots permutes the pointer logits the same way and changes nothing else;
absent slots change nothing (tested). The features that :meth:`SetActorCritic.encode` returns
pack, per row, the actor's ``[h, c, keys (D x E), usable slots]`` and the critic's
``[h, pooled, 0...]`` into one ``(B, 2, W)`` tensor, the contract the PPO update expects.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from uavrl.algos.hppo import make_core
from uavrl.algos.networks import orthogonal_init_
from uavrl.core.hybrid import HybridSpec

MAX_SLOTS = 8
"""Most channels a set network can allocate (its slot embeddings)."""
CHANNEL_SCALE = 5.0
"""The usable channel count enters the globals divided by this."""
DEVICE_SCALE = 20.0
"""The present device count enters the globals divided by this."""
DEVICE_FEATURES = 6
GLOBAL_FEATURES = 10


def count_layout_devices(obs_width: int) -> int:
    """``D`` of a count-layout observation ``9 + 6 D`` wide (``ValueError`` otherwise)."""
    if obs_width < 15 or (obs_width - 9) % 6:
        raise ValueError(
            f"the set encoder reads the IoT task's count layout (9 + 6 D wide; make the env "
            f"with count_features=True), got an observation {obs_width} wide"
        )
    return (obs_width - 9) // 6


def split_count_layout(obs: torch.Tensor, num_slots: int):
    """Devices ``(B, D, 6)``, globals ``(B, 10)``, present ``(B, D)`` bool, available
    ``(B, D)`` bool and usable slots ``(B,)`` int64 of a count-layout observation."""
    d = count_layout_devices(obs.shape[-1])
    offset = obs[:, 8 : 8 + 2 * d].reshape(-1, d, 2)
    remaining = obs[:, 8 + 2 * d : 8 + 3 * d]
    rate = obs[:, 8 + 3 * d : 8 + 4 * d]
    present = obs[:, 8 + 4 * d : 8 + 5 * d] > 0.5
    usable = (obs[:, 8 + 5 * d] * num_slots).round().long().clamp(0, num_slots)
    available = obs[:, 9 + 5 * d :] > 0.5
    devices = torch.cat(
        [offset, offset.norm(dim=-1, keepdim=True), remaining[..., None], rate[..., None],
         available[..., None].float()],
        dim=-1,
    )  # fmt: skip
    globals_ = torch.cat(
        [obs[:, :8], usable[:, None].float() / CHANNEL_SCALE,
         present.sum(-1, keepdim=True).float() / DEVICE_SCALE],
        dim=-1,
    )  # fmt: skip
    return devices, globals_, present, available, usable


class DeviceSetEncoder(nn.Module):
    """Per-device MLP, masked pooling and an LSTM cell (or a Linear for ``recurrent=False``):
    ``(devices (B, D, 6), globals (B, 10), present (B, D)) -> (embeddings (B, D, E),
    pooled (B, 2E), h (B, H))``."""

    def __init__(self, hidden: int, embed: int, recurrent: bool) -> None:
        super().__init__()
        self.hidden, self.embed, self.recurrent = hidden, embed, recurrent
        self.device_mlp = nn.Sequential(
            nn.Linear(DEVICE_FEATURES + GLOBAL_FEATURES, embed), nn.Tanh(),
            nn.Linear(embed, embed), nn.Tanh(),
        )  # fmt: skip
        for layer in self.device_mlp:
            if isinstance(layer, nn.Linear):
                orthogonal_init_(layer, math.sqrt(2.0))
        self.mix = nn.Linear(GLOBAL_FEATURES + 2 * embed, hidden)
        orthogonal_init_(self.mix, math.sqrt(2.0))
        self.core = make_core(hidden, recurrent)

    def prepare(self, devices, globals_, present):
        """The part without memory, batched over any rows: embeddings (B, D, E), pooled
        (B, 2E) and the core's input (B, H)."""
        d = devices.shape[1]
        context = globals_[:, None, :].expand(-1, d, -1)
        emb = self.device_mlp(torch.cat([devices, context], dim=-1))
        mask = present[..., None].to(emb.dtype)
        count = mask.sum(dim=1).clamp_min(1.0)
        mean = (emb * mask).sum(dim=1) / count
        # tanh embeddings are > -1: -1 marks the absent ones; an empty set pools to -1
        peak = torch.where(present[..., None], emb, -1.0).amax(dim=1)
        pooled = torch.cat([mean, peak], dim=-1)
        x = torch.tanh(self.mix(torch.cat([globals_, pooled], dim=-1)))
        return emb, pooled, x

    def step(self, x, state):
        """The core: ``h`` (B, H) and the next LSTM state (None for the MLP)."""
        if not self.recurrent:
            return torch.tanh(self.core(x)), None
        h, c = self.core(x, state)
        return h, (h, c)


class SetActorCritic(nn.Module):
    """The device-set actor-critic (see the module docstring), with the interface of
    :class:`uavrl.algos.hppo.HybridActorCritic`: ``initial_state``, ``encode``,
    ``encode_sequence``, ``heads``, ``availability``, ``spec``.

    ``spec.num_slots`` is the channel count ``K`` it allocates (at most :data:`MAX_SLOTS`);
    the device count is read from each observation, so ``spec.num_choices`` only names the
    task's slot count. :meth:`for_counts` gives the same weights for another task.
    """

    def __init__(self, spec: HybridSpec, hidden: int, recurrent: bool, init_log_std: float,
                 embed: int = 32) -> None:  # fmt: skip
        super().__init__()
        if not 1 <= spec.num_slots <= MAX_SLOTS:
            raise ValueError(f"a set network allocates 1 to {MAX_SLOTS} channels, "
                             f"got {spec.num_slots}")  # fmt: skip
        self.spec, self.hidden, self.embed, self.recurrent = spec, hidden, embed, recurrent
        self.actor = DeviceSetEncoder(hidden, embed, recurrent)
        self.critic = DeviceSetEncoder(hidden, embed, recurrent)
        self.query = nn.Linear(hidden, embed, bias=False)
        nn.init.orthogonal_(self.query.weight, 1.0)
        self.path_mean = nn.Linear(hidden + embed, spec.path_dim)
        orthogonal_init_(self.path_mean, 0.01)
        self.path_log_std = nn.Parameter(torch.full((spec.path_dim,), float(init_log_std)))
        self.slot_query = nn.Linear(hidden + embed, embed)
        orthogonal_init_(self.slot_query, 0.01)
        self.slot_embedding = nn.Parameter(torch.zeros(MAX_SLOTS, embed))
        self.key = nn.Linear(embed, embed, bias=False)
        nn.init.orthogonal_(self.key.weight, 1.0)
        self.none_logit = nn.Linear(hidden + embed, MAX_SLOTS)
        orthogonal_init_(self.none_logit, 0.01)
        self.value = nn.Linear(hidden + 2 * embed, 1)
        orthogonal_init_(self.value, 1.0)

    def for_counts(self, num_devices: int, num_slots: int) -> SetActorCritic:
        """The same network (shared parameters) for a task of ``num_devices`` device slots
        and ``num_slots`` channels (its ``spec``; the weights do not depend on either)."""
        if not 1 <= num_slots <= MAX_SLOTS:
            raise ValueError(f"num_slots must be in [1, {MAX_SLOTS}], got {num_slots}")
        if num_devices < 1:
            raise ValueError(f"num_devices must be >= 1, got {num_devices}")
        view = SetActorCritic.__new__(SetActorCritic)
        nn.Module.__init__(view)
        view.__dict__.update({k: v for k, v in self.__dict__.items() if k != "spec"})
        view.spec = HybridSpec(self.spec.path_dim, num_slots, num_devices)
        return view

    def initial_state(self, batch: int, device: torch.device | str = "cpu"):
        if not self.recurrent:
            return None
        return tuple(torch.zeros(batch, self.hidden, device=device) for _ in range(4))

    def availability(self, obs: torch.Tensor) -> torch.Tensor:
        """The availability mask ``(B, D)`` bool (the observation's last ``D`` entries)."""
        d = count_layout_devices(obs.shape[-1])
        return obs[:, obs.shape[1] - d :] > 0.5

    def _prepare(self, obs: torch.Tensor):
        devices, globals_, present, _, usable = split_count_layout(obs, self.spec.num_slots)
        emb, _, x = self.actor.prepare(devices, globals_, present)
        _, pooled_c, x_c = self.critic.prepare(devices, globals_, present)
        return emb, x, pooled_c, x_c, present, usable

    def encode(self, obs: torch.Tensor, state, starts: torch.Tensor | None = None):
        """Packed features ``(B, 2, W)`` and the next state (see the module docstring)."""
        if self.recurrent and starts is not None:
            keep = (~starts).to(obs.dtype)[:, None]
            state = tuple(s * keep for s in state)
        emb, x, pooled_c, x_c, present, usable = self._prepare(obs)
        h, actor_state = self.actor.step(x, None if state is None else state[:2])
        h_c, critic_state = self.critic.step(x_c, None if state is None else state[2:])
        next_state = None if state is None else (*actor_state, *critic_state)
        return self._pack(emb, h, pooled_c, h_c, present, usable), next_state

    def actor_features(self, emb, h, present, usable) -> torch.Tensor:
        """The actor's row of the packed features, ``(B, H + E + D E + 1)``: the LSTM state,
        the attention context, the pointer keys and the usable channel count."""
        scale = 1.0 / math.sqrt(self.embed)
        score = torch.einsum("bde,be->bd", emb, self.query(h)) * scale
        weight = torch.softmax(score.masked_fill(~present, -1e9), dim=-1) * present
        context = torch.einsum("bd,bde->be", weight, emb)
        keys = self.key(emb).flatten(1)  # (B, D E)
        return torch.cat([h, context, keys, usable[:, None].to(h.dtype)], dim=-1)

    def _pack(self, emb, h, pooled_c, h_c, present, usable) -> torch.Tensor:
        actor = self.actor_features(emb, h, present, usable)
        critic = torch.cat([h_c, pooled_c], dim=-1)
        critic = torch.nn.functional.pad(critic, (0, actor.shape[1] - critic.shape[1]))
        return torch.stack([actor, critic], dim=-2)

    def encode_sequence(self, obs: torch.Tensor, state, starts: torch.Tensor):
        """Features ``(T, B, 2, W)`` of sequences ``obs (T, B, obs_dim)`` in time order: the
        parts without memory run once over all ``T B`` rows, only the LSTM steps in order
        (the same values as :meth:`encode` step by step, to float rounding)."""
        t_len, batch = obs.shape[:2]
        emb, x, pooled_c, x_c, present, usable = self._prepare(obs.reshape(t_len * batch, -1))
        if not self.recurrent:
            h, _ = self.actor.step(x, None)
            h_c, _ = self.critic.step(x_c, None)
        else:
            x, x_c = x.view(t_len, batch, -1), x_c.view(t_len, batch, -1)
            hs, hs_c = [], []
            for t in range(t_len):
                keep = (~starts[t]).to(obs.dtype)[:, None]
                state = tuple(s * keep for s in state)
                h, actor_state = self.actor.step(x[t], state[:2])
                h_c, critic_state = self.critic.step(x_c[t], state[2:])
                state = (*actor_state, *critic_state)
                hs.append(h)
                hs_c.append(h_c)
            h, h_c = torch.cat(hs), torch.cat(hs_c)
        features = self._pack(emb, h, pooled_c, h_c, present, usable)
        return features.view(t_len, batch, *features.shape[1:])

    def heads(self, features: torch.Tensor):
        """Path mean (B, P), path std (P,), slot logits (B, K, D + 1) and value (B,)."""
        mean, std, logits = self.actor_heads(features[..., 0, :])
        critic = features[..., 1, :]
        value = self.value(critic[:, : self.hidden + 2 * self.embed]).squeeze(-1)
        return mean, std, logits, value

    def actor_heads(self, actor: torch.Tensor):
        """Path mean (B, P), path std (P,) and slot logits (B, K, D + 1) from the actor's
        row of the features."""
        h_dim, e = self.hidden, self.embed
        d = (actor.shape[-1] - h_dim - e - 1) // e
        z = actor[:, : h_dim + e]
        keys = actor[:, h_dim + e : h_dim + e + d * e].reshape(-1, d, e)
        usable = actor[:, -1].round().long()
        k = self.spec.num_slots
        queries = self.slot_query(z)[:, None, :] + self.slot_embedding[None, :k]  # (B, K, E)
        pointer = torch.einsum("bke,bde->bkd", queries, keys) / math.sqrt(e)
        # a channel beyond the usable count can only choose none
        closed = torch.arange(k, device=actor.device)[None, :] >= usable[:, None]
        pointer = pointer.masked_fill(closed[..., None], -1e9)
        none = self.none_logit(z)[:, :k, None]
        logits = torch.cat([pointer, none], dim=-1)
        return self.path_mean(z), self.path_log_std.exp(), logits
