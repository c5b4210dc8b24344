"""A simulated person at the keyboard: human-in-the-loop evaluation of urban pursuit.

The line's paper lets a person watching the 3D view press keys while the trained agent flies;
the key command is blended in with 1.25 x the agent's authority, which raised the success rate
at high obstacle density. This module replaces the person by a documented, seeded model so the
effect can be measured with the density protocol (:mod:`uavrl.eval.urban_pursuit`).

What the model reacts to (what a person watching the view would react to), from the task's
observation (it needs ``sensing=True``: the rays stand in for what the person sees). "Ahead"
is among the horizontal rays within ``cone_deg`` of the direction of travel (the horizontal
velocity; toward the target while the drone is slower than ``min_speed``).

1. **Closing on a wall without slowing** (``brake_rule``, on by default). The nearest building
   ray ahead, ``u``, is closer than the distance the drone needs to stop from its closing
   speed ``v`` (velocity along ``u``, above ``brake_min_speed``) with a margin,
   ``v^2 / (2 brake_deceleration) + v brake_margin_s + brake_buffer`` (6.7 m/s^2, 1 s, 1 m:
   9.7 m at 6 m/s), and ``v`` has not dropped since the step before: the operator presses
   away from the wall (``-u``, the nearest of the 8 W/A/S/D combinations) until the drone
   slows or the wall is far enough. A person watching the drone race toward a building
   brakes for it; one that is already braking is left alone.
2. **Escape** (off by default). The nearest building ray ahead closer than
   ``max(collision_distance, speed x time_to_contact_s)``: the operator presses away from it
   and sideways toward the target's side of it (``away_weight * -u + side_weight * t``, ``t``
   perpendicular to ``u`` on the target's side), rounded to the nearest 8-way combination.
3. **Blocked way.** When neither fires but a building ray within ``cone_deg`` of the target
   bearing is closer than ``blocked_distance``, it presses sideways (perpendicular to that
   ray, on the side it is already moving) to slide around the building.
4. **Ground.** If the down ray is shorter than ``ground_distance`` while descending, it also
   presses climb.
5. **Wrong heading.** When the horizontal velocity points more than ``bearing_deg`` away from
   the target (or the drone is stalled), farther than ``bearing_min_distance`` from it, for
   ``bearing_patience`` consecutive steps, and no rule above fires, it presses the keys toward
   the target.

Otherwise it releases the keys. The defaults were chosen on validation scenes from training
seeds (``docs/viewer.md``, ``benchmarks/operator_grid.py``), never on the protocol's evaluation
scenes.

Keys are discrete, exactly as in the viewer: ``h`` in {-1, 0, 1} per NED axis (W/S
north/south, A/D west/east, arrows climb/descend; :func:`held_keys` names them). The person is
slow and imperfect:

* **Reaction delay**: it acts on the observation it saw ``delay_steps`` agent steps ago and the
  one before it (a ring buffer of observations in the policy state); during the first
  ``delay_steps`` steps of an episode it has seen nothing yet and presses nothing.
* **Key-hold minimum**: a pressed key combination is held at least ``min_hold_steps`` steps.
* **Noise**: each step, with probability ``miss_probability`` the intended change of keys is
  missed (the keys stay as they were this step), and with probability ``wrong_probability`` an
  intended press hits a random horizontal key combination instead. Draws come from a
  ``torch.Generator`` seeded by ``OperatorConfig.seed`` (or one passed in), one draw per row per
  step whatever happens, so an evaluation is reproducible bit for bit.

Blending is the viewer's rule, shared with it (:func:`uavrl.core.hitl.blend`)::

    command = clip(clip(agent, -1, 1) + 1.25 * h, -1, 1)

Interventions are counted as in the viewer: one each time the operator goes from no key held to
some key held; ``intervention_steps`` counts the steps with a key held.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from uavrl.core.hitl import HUMAN_AUTHORITY, blend
from uavrl.core.policy import Policy
from uavrl.physics.quadrotor import ControlMode
from uavrl.sensors.raycast import ray_directions
from uavrl.tasks.urban_pursuit import UrbanPursuitConfig

# Logical viewer key for (axis, sign), NED: the inverse of uavrl.viewer.session.human_vector.
_AXIS_KEYS = {
    (0, 1): "forward",
    (0, -1): "back",
    (1, 1): "right",
    (1, -1): "left",
    (2, 1): "down",
    (2, -1): "up",
}
_OPERATOR_LEAVES = 7  # tensors of the operator's part of a HitlState (see OperatorState)
_SECTOR = math.sin(math.radians(22.5))  # component threshold of the nearest of 8 directions
_SLOWING_TOLERANCE = 0.05  # m/s per agent step: a closing speed that drops less is "not slowing"


@dataclass(frozen=True)
class OperatorConfig:
    """The simulated keyboard operator (agent steps at 30 Hz; distances in m)."""

    delay_steps: int = 9
    """Reaction delay: the operator acts on the observation of this many agent steps ago
    (9 steps = 0.3 s at 30 Hz)."""
    min_hold_steps: int = 6
    """A pressed key combination is held at least this many agent steps (0.2 s at 30 Hz)."""
    collision_distance: float = 0.0
    """Escape rule: a building ray ahead closer than this (m) is an imminent collision...
    (0 with ``time_to_contact_s`` 0, the default, turns the rule off: the brake rule does
    better on validation scenes; 4.0 and 1.0 were the earlier defaults)"""
    time_to_contact_s: float = 0.0
    """...or closer than the distance covered in this time at the current horizontal speed
    (s): with 1 s, at 8 m/s a person reacts to a wall 8 m ahead, not 4 m."""
    cone_deg: float = 45.0
    """Horizontal rays within this angle of the direction of travel count as ahead (deg)."""
    min_speed: float = 0.5
    """Below this horizontal speed (m/s) the direction of travel is taken toward the target,
    and the drone counts as stalled for the heading rule."""
    away_weight: float = 1.0
    """Weight of "away from the wall" in the escape direction."""
    side_weight: float = 1.0
    """Weight of "sideways, toward the target's side" in the escape direction."""
    blocked_distance: float = 6.0
    """A building ray toward the target (within ``cone_deg`` of its bearing) closer than this
    (m) blocks the way: the operator presses sideways toward the target's side to slide
    around it (when no collision is imminent)."""
    ground_distance: float = 0.7
    """Press climb when the down ray is shorter than this (m) while descending."""
    brake_rule: bool = True
    """Closing-without-slowing rule on (see the module docstring)."""
    brake_deceleration: float = 6.7
    """Deceleration the person expects of the drone (m/s^2; the Iris' tilt-limited 6.7)..."""
    brake_margin_s: float = 1.0
    """...plus this margin (s) at the closing speed, plus ``brake_buffer``, is the distance
    within which a wall that the drone closes on without slowing makes the person press away
    from it: ``v^2 / (2 brake_deceleration) + v brake_margin_s + brake_buffer``."""
    brake_buffer: float = 1.0
    """m, see ``brake_margin_s``."""
    brake_min_speed: float = 0.5
    """The brake rule ignores closing speeds below this (m/s)."""
    bearing_deg: float = 60.0
    """Heading rule: velocity more than this angle away from the target bearing (deg)..."""
    bearing_patience: int = 15
    """...for this many consecutive perceived steps (0.5 s) makes the operator press toward it."""
    bearing_min_distance: float = 5.0
    """The heading rule is off within this horizontal distance of the target (m)."""
    miss_probability: float = 0.05
    """Per-step probability that the intended change of keys is missed this step."""
    wrong_probability: float = 0.02
    """Per-step probability that an intended press is a random horizontal key combination."""
    authority: float = HUMAN_AUTHORITY
    """Key authority relative to the agent's full scale (the viewer's and paper's 1.25)."""
    seed: int = 0
    """Seed of the operator's noise generator."""

    def validate(self) -> OperatorConfig:
        """Raise ``ValueError`` naming the first invalid field; return self."""
        for name in ("delay_steps", "min_hold_steps", "bearing_patience"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        for name in (
            "collision_distance", "time_to_contact_s", "blocked_distance",
            "min_speed", "away_weight", "side_weight", "ground_distance",
            "bearing_min_distance", "authority", "brake_margin_s", "brake_buffer",
            "brake_min_speed",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (
            isinstance(self.brake_deceleration, int | float)
            and self.brake_deceleration > 0
            and math.isfinite(self.brake_deceleration)
        ):
            raise ValueError(
                f"brake_deceleration must be a finite number > 0, got {self.brake_deceleration!r}"
            )
        if not isinstance(self.brake_rule, bool):
            raise ValueError(f"brake_rule must be a bool, got {self.brake_rule!r}")
        for name in ("cone_deg", "bearing_deg"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 <= value <= 180):
                raise ValueError(f"{name} must be in [0, 180] degrees, got {value!r}")
        p, q = self.miss_probability, self.wrong_probability
        if not (0 <= p <= 1 and 0 <= q <= 1 and p + q <= 1):
            raise ValueError(
                "miss_probability and wrong_probability must be in [0, 1] with a sum <= 1, "
                f"got {p!r}, {q!r}"
            )
        return self


@dataclass
class OperatorState:
    """The operator's per-row state; every tensor has the env axis first.

    ``history`` ``(N, delay_steps + 2, obs_dim)`` ring buffer of observations (slot
    ``t % (delay_steps + 2)`` holds the observation of episode step ``t``: the perceived one and
    the one before it, to see whether the drone is slowing); ``steps`` ``(N,)``
    observations seen this episode; ``keys`` ``(N, 3)`` keys held, {-1, 0, 1} per NED axis;
    ``held_for`` ``(N,)`` steps the current key combination has been held; ``away_for`` ``(N,)``
    consecutive perceived steps of wrong heading; ``interventions`` and ``intervention_steps``
    ``(N,)``: takeovers and steps with a key held this episode.
    """

    history: torch.Tensor
    steps: torch.Tensor
    keys: torch.Tensor
    held_for: torch.Tensor
    away_for: torch.Tensor
    interventions: torch.Tensor
    intervention_steps: torch.Tensor

    def leaves(self) -> tuple[torch.Tensor, ...]:
        return (
            self.history, self.steps, self.keys, self.held_for, self.away_for,
            self.interventions, self.intervention_steps,
        )  # fmt: skip


class HitlState(tuple):
    """State of :class:`OperatorPolicy`: the inner policy's state and the operator's.

    Read it as ``state.inner`` (the wrapped policy's state: ``None``, a tensor or a tuple of
    tensors) and ``state.operator`` (an :class:`OperatorState`). Stored flat, as a tuple of
    tensors (the inner state's tensors, then the operator's), because
    :func:`uavrl.core.policy.reset_state` resets a state tuple element-wise and each element
    must be a tensor: a nested ``(None, OperatorState)`` pair would not survive it.
    """

    def __new__(cls, leaves):
        return super().__new__(cls, leaves)

    @property
    def inner(self) -> Any:
        rest = tuple(self[:-_OPERATOR_LEAVES])
        if not rest:
            return None
        return rest[0] if len(rest) == 1 else rest

    @property
    def operator(self) -> OperatorState:
        return OperatorState(*self[-_OPERATOR_LEAVES:])


def held_keys(h: torch.Tensor | list[float]) -> list[str]:
    """Viewer logical keys held for one row ``h`` in {-1, 0, 1}^3, NED (inverse of
    :func:`uavrl.viewer.session.human_vector`)."""
    values = h.tolist() if isinstance(h, torch.Tensor) else list(h)
    return [_AXIS_KEYS[(axis, int(v))] for axis, v in enumerate(values) if int(v) != 0]


def blend_batch(agent: torch.Tensor, keys: torch.Tensor, authority: float = HUMAN_AUTHORITY):
    """:func:`uavrl.core.hitl.blend` (the viewer's rule) on a batch: ``(N, 3)`` -> ``(N, 3)``."""
    return blend(agent, keys.to(agent.dtype), authority)


@dataclass
class InterventionStats:
    """Interventions of one batch of episodes (one ``run_episodes`` call): each row's first
    episode, ``(N,)`` tensors."""

    interventions: torch.Tensor
    intervention_steps: torch.Tensor

    def summary(self, agent_hz: float) -> dict[str, float]:
        return {
            "interventions_per_episode": float(self.interventions.float().mean()),
            "intervention_seconds_per_episode": float(
                self.intervention_steps.float().mean() / agent_hz
            ),
        }


class OperatorPolicy:
    """``Policy``: ``policy``'s action blended with a :class:`SimulatedOperator`'s keys.

    ``initial_state(n)`` -> :class:`HitlState` (``.inner``, ``.operator``); ``act`` returns the
    blended action. Interventions per episode are in the state (``state.operator``) and, for
    each row's first episode of the current batch, in :attr:`runs` (one
    :class:`InterventionStats` per batch; a batch starts when every row is fresh, as at the
    start of ``run_episodes``).
    """

    def __init__(
        self,
        policy: Policy,
        env_config: UrbanPursuitConfig,
        operator_config: OperatorConfig | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        cfg = env_config
        if not cfg.sensing:
            raise ValueError(
                "the simulated operator needs sensing=True: it reads the rays as what a person "
                "sees in the 3D view"
            )
        if cfg.control_mode is not ControlMode.VELOCITY:
            raise ValueError("the simulated operator needs control_mode=velocity (keys = NED)")
        self.policy = policy
        self.env_config = cfg
        self.config = (operator_config or OperatorConfig()).validate()
        if generator is None:
            generator = torch.Generator().manual_seed(self.config.seed)
        self.generator = generator
        self.horizontal = ray_directions(cfg.num_horizontal_rays, False, False)[:, :2]
        self.runs: list[InterventionStats] = []
        self._inner_leaves = 0
        self._first: torch.Tensor | None = None  # (N,) row is in its first episode of the batch

    # ------------------------------------------------------------------ protocol
    def initial_state(self, num_envs: int) -> HitlState:
        inner = self.policy.initial_state(num_envs)
        if inner is None:
            inner_leaves: tuple[torch.Tensor, ...] = ()
        elif isinstance(inner, torch.Tensor):
            inner_leaves = (inner,)
        elif isinstance(inner, tuple) and all(isinstance(t, torch.Tensor) for t in inner):
            inner_leaves = tuple(inner)
        else:
            raise ValueError(
                "the operator wrapper supports inner states that are None, a tensor or a tuple "
                f"of tensors, got {type(inner).__name__}"
            )
        self._inner_leaves = len(inner_leaves)
        return HitlState(inner_leaves + self.operator_initial_state(num_envs).leaves())

    def operator_initial_state(self, num_envs: int) -> OperatorState:
        n, cfg = num_envs, self.env_config

        def zeros(*shape, dtype=torch.long):
            return torch.zeros(n, *shape, dtype=dtype)

        return OperatorState(
            history=zeros(self.config.delay_steps + 2, cfg.obs_dim, dtype=torch.float32),
            steps=zeros(),
            keys=zeros(3, dtype=torch.float32),
            held_for=zeros(),
            away_for=zeros(),
            interventions=zeros(),
            intervention_steps=zeros(),
        )

    def act(self, obs: torch.Tensor, state: HitlState) -> tuple[torch.Tensor, HitlState]:
        agent, inner = self.policy.act(obs, state.inner)
        op = state.operator
        keys, op = self.operator_step(obs, op)
        self._record(op)
        if inner is None:
            inner_leaves: tuple[torch.Tensor, ...] = ()
        elif isinstance(inner, torch.Tensor):
            inner_leaves = (inner,)
        else:
            inner_leaves = tuple(inner)
        action = blend_batch(agent, keys, self.config.authority)
        return action, HitlState(inner_leaves + op.leaves())

    # ------------------------------------------------------------------ the operator
    def perceive(self, obs: torch.Tensor, op: OperatorState):
        """Push ``obs`` into the ring buffer; return ``(seen, before, valid)``: the observation
        of ``delay_steps`` steps ago and the one of the step before it, each ``(N, obs_dim)``,
        and whether they exist, ``(N, 2)`` bool."""
        size = self.config.delay_steps + 2
        rows = torch.arange(obs.shape[0])
        history = op.history.clone()
        obs_cpu = obs.detach().to("cpu", torch.float32)
        history[rows, op.steps % size] = obs_cpu
        seen_step = op.steps - self.config.delay_steps
        seen = history[rows, seen_step.clamp_min(0) % size]
        before = history[rows, (seen_step - 1).clamp_min(0) % size]
        op.history = history
        op.steps = op.steps + 1
        return seen, before, torch.stack([seen_step >= 0, seen_step >= 1], dim=-1)

    def intended_keys(
        self,
        seen: torch.Tensor,
        before: torch.Tensor,
        away_for: torch.Tensor,
        has_before: torch.Tensor,
    ):
        """Keys the operator wants from a perceived observation ``seen`` (and ``before``, the
        one a step earlier, where ``has_before``): ``(N, 3)`` and the updated wrong-heading
        counter ``(N,)``."""
        env, c = self.env_config, self.config
        rel = seen[:, 0:2] * env.obs_distance_scale
        vel = seen[:, 3:6] * env.max_horizontal_speed
        h = env.num_horizontal_rays
        hits = seen[:, 9 : 9 + h] * env.ray_max_range
        dist = rel.norm(dim=-1, keepdim=True)
        bearing = rel / dist.clamp_min(1e-6)
        speed = vel[:, :2].norm(dim=-1, keepdim=True)
        moving = speed > c.min_speed
        travel = torch.where(moving, vel[:, :2] / speed.clamp_min(1e-6), bearing)
        keys = torch.zeros(seen.shape[0], 3)

        # The nearest building ahead: ray u at distance `nearest` (rules 1 and 2).
        ahead = travel @ self.horizontal.T >= math.cos(math.radians(c.cone_deg))
        nearest, k = torch.where(ahead, hits, math.inf).min(dim=-1)
        u = self.horizontal[k]
        # 2. Escape (off by default).
        reach = torch.clamp_min(speed[:, 0] * c.time_to_contact_s, c.collision_distance)
        threat = nearest < reach
        side = torch.stack([-u[:, 1], u[:, 0]], dim=-1)
        sign = torch.where((side * bearing).sum(-1, keepdim=True) >= 0, 1.0, -1.0)
        escape = -c.away_weight * u + c.side_weight * sign * side
        keys[:, :2] = torch.where(threat[:, None], _eight_way(escape), 0.0)
        # 3. The way to the target is blocked: slide around the building.
        toward = bearing @ self.horizontal.T >= math.cos(math.radians(c.cone_deg))
        near_t, j = torch.where(toward, hits, math.inf).min(dim=-1)
        blocked = (near_t < c.blocked_distance) & ~threat
        w = self.horizontal[j]
        slide = torch.stack([-w[:, 1], w[:, 0]], dim=-1)
        slide = slide * torch.where((slide * travel).sum(-1, keepdim=True) >= 0, 1.0, -1.0)
        keys[:, :2] = torch.where(blocked[:, None], _eight_way(slide), keys[:, :2])
        threat = threat | blocked
        # 1. Closing on a wall without slowing, nearer than the stopping distance: brake
        # (applied after 2 and 3, so that it wins where they fire too).
        if c.brake_rule:
            brake = self._closing_without_slowing(before, nearest, u, vel)
            brake = brake & has_before  # slowing or not needs two perceived steps
            keys[:, :2] = torch.where(brake[:, None], _eight_way(-u), keys[:, :2])
            threat = threat | brake
        if env.ray_down:  # 4. the ground
            down = seen[:, 9 + h + int(env.ray_up)] * env.ray_max_range
            low = (down < c.ground_distance) & (vel[:, 2] > 0)
            keys[:, 2] = torch.where(low, -1.0, 0.0)

        # 5. Wrong heading (or stalled) for a while, far enough from the target.
        cos_err = (travel * bearing).sum(-1)
        wrong = ((cos_err < math.cos(math.radians(c.bearing_deg))) | ~moving[:, 0]) & (
            dist[:, 0] > c.bearing_min_distance
        )
        away_for = torch.where(wrong, away_for + 1, 0)
        steer = (away_for >= max(c.bearing_patience, 1)) & ~threat
        keys[:, :2] = torch.where(steer[:, None], _eight_way(bearing), keys[:, :2])
        return keys, away_for

    def _closing_without_slowing(self, before, nearest, wall, vel):
        """The brake rule, ``(N,)`` bool, for the nearest building ahead at ``nearest`` ``(N,)``
        m along the ray ``wall`` ``(N, 2)``, the perceived velocity ``vel`` ``(N, 3)`` m/s NED
        and the observation a step earlier, ``before``."""
        env, c = self.env_config, self.config
        closing = (vel[:, :2] * wall).sum(-1)  # m/s toward the wall, now and a step before
        closing_before = (before[:, 3:5] * env.max_horizontal_speed * wall).sum(-1)
        v = closing.clamp_min(0.0)
        stopping = v * v / (2.0 * c.brake_deceleration) + v * c.brake_margin_s + c.brake_buffer
        not_slowing = closing >= closing_before - _SLOWING_TOLERANCE
        return (closing > c.brake_min_speed) & (nearest < stopping) & not_slowing

    def operator_step(self, obs: torch.Tensor, op: OperatorState):
        """One agent step of the operator: ``(keys (N, 3) on obs.device, next state)``."""
        c = self.config
        seen, before, perceived = self.perceive(obs, op)
        valid = perceived[:, 0]
        intended, away_for = self.intended_keys(seen, before, op.away_for, perceived[:, 1])
        intended = torch.where(valid[:, None], intended, 0.0)
        op.away_for = torch.where(valid, away_for, 0)

        n = obs.shape[0]
        draw = torch.rand(n, generator=self.generator)
        random_keys = torch.randint(-1, 2, (n, 2), generator=self.generator).float()
        miss = draw < c.miss_probability
        wrong = (draw >= c.miss_probability) & (draw < c.miss_probability + c.wrong_probability)
        pressing = intended.abs().sum(-1) > 0
        proposal = intended.clone()
        proposal[:, :2] = torch.where((wrong & pressing)[:, None], random_keys, intended[:, :2])
        proposal = torch.where(miss[:, None], op.keys, proposal)

        was_held = op.keys.abs().sum(-1) > 0
        can_change = ~was_held | (op.held_for >= c.min_hold_steps)
        keys = torch.where(can_change[:, None], proposal, op.keys)
        changed = (keys != op.keys).any(dim=-1)
        now_held = keys.abs().sum(-1) > 0
        op.held_for = torch.where(changed, 0, op.held_for + 1)
        op.interventions = op.interventions + (now_held & ~was_held).long()
        op.intervention_steps = op.intervention_steps + now_held.long()
        op.keys = keys
        return keys.to(obs.device), op

    # ------------------------------------------------------------------ bookkeeping
    def _record(self, op: OperatorState) -> None:
        fresh = op.steps == 1  # this act was the first of the row's episode
        if bool(fresh.all()) or self._first is None or self._first.shape != fresh.shape:
            self._first = torch.ones_like(fresh)
            self.runs.append(
                InterventionStats(torch.zeros_like(op.steps), torch.zeros_like(op.steps))
            )
        else:
            self._first &= ~fresh  # a row that starts a new episode left its first
        run = self.runs[-1]
        run.interventions = torch.where(self._first, op.interventions, run.interventions)
        run.intervention_steps = torch.where(
            self._first, op.intervention_steps, run.intervention_steps
        )


def _eight_way(direction: torch.Tensor) -> torch.Tensor:
    """Horizontal ``(N, 2)`` direction -> keys of the nearest of the 8 W/A/S/D directions."""
    unit = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    return torch.where(unit.abs() >= _SECTOR, unit.sign(), 0.0)


# The name the design brief uses for the model of the person.
SimulatedOperator = OperatorPolicy


def with_simulated_operator(
    policy: Policy,
    env_config: UrbanPursuitConfig | dict[str, Any] | None = None,
    operator_config: OperatorConfig | None = None,
    generator: torch.Generator | None = None,
) -> OperatorPolicy:
    """``policy`` with a simulated keyboard operator blended in (the viewer's 1.25 x rule).

    ``env_config``: the task config the policy runs in, or its keyword arguments (as
    :func:`uavrl.eval.policies.resolve_policy` gives them; ``None``: the defaults).
    """
    if env_config is None or isinstance(env_config, dict):
        env_config = UrbanPursuitConfig(**(env_config or {})).validate()
    return OperatorPolicy(policy, env_config, operator_config, generator)


def evaluate_density_sweep_with_operator(
    policy: Policy,
    env_kwargs: dict[str, Any],
    config,
    operator_config: OperatorConfig | None = None,
    label: str = "policy + operator",
    progress: bool = True,
):
    """:func:`uavrl.eval.urban_pursuit.evaluate_density_sweep` with the operator blended in;
    each :class:`DensityResult` gets ``extra["interventions_per_episode"]`` and
    ``extra["intervention_seconds_per_episode"]`` (means over the protocol's episodes)."""
    from uavrl.eval.urban_pursuit import evaluate_density_sweep

    wrapped = with_simulated_operator(policy, env_kwargs, operator_config)
    results = evaluate_density_sweep(wrapped, env_kwargs, config, label, progress)
    hz = wrapped.env_config.agent_hz
    for result, run in zip(results, wrapped.runs, strict=True):
        result.extra.update(run.summary(hz))
    return results
