"""The 100-point attitude score of the attitude-control line (Zhao et al., Drones 2024).

``total = stabilization (30) + control quality (40) + dispersal (30)``, computed over a set
of episodes of ``uavrl/AttitudeTracking-v0`` (each with a pitch and a yaw step at the first
and at the second incentive). Full definitions: ``docs/attitude_score.md``.

Indicators (:func:`step_indicators`), per channel (pitch, yaw) and incentive (first,
second), on the response ``y`` and the command in degrees, for a step of size ``A`` at
``t_s`` with the next step (or the episode end) at ``t_n``; ``c0`` is the command just
before ``t_s`` and ``r = c0 + A`` the new target:

* **steady-state error** (deg): ``mean |y - r|`` over ``[t_n - 1 s, t_n)``;
* **adjusting time** (s): 5 % settling time, the time from ``t_s`` after which ``|y - r| <=
  0.05 |A|`` holds until ``t_n``; if the last sample before ``t_n`` is outside the band the
  step did not settle and the adjusting time is ``t_n - t_s``;
* **overshoot** (%): ``100 max(0, max_{[t_s, t_n)} (y - c0) / A - 1)``.

Points: each indicator value ``x`` maps to ``clip((bad - x) / (bad - good), 0, 1)`` (full
points at ``good`` or better, none at ``bad`` or worse) with :data:`THRESHOLDS`. The
indicator weights are the paper's: steady-state error 0.1, adjusting time 0.05, overshoot
0.1 per channel and incentive, 0.25 x 4 = 1.0 in all.

* control quality = ``40 * mean_episodes sum_i w_i points_i`` (the indicators of a window in
  which the aircraft lost control are infinite and score 0);
* stabilization = ``30 * (share of stable episodes)``: no termination (loss of control,
  ground contact), no step outside the safety envelope (``info["cost"]`` always 0) and all
  four steps settled;
* dispersal = ``30 * mean_i max(0, 1 - std_episodes(points_i) / 0.5)``: 1 minus the
  normalised standard deviation of each indicator's points across episodes (0.5 is the
  largest standard deviation of a quantity in [0, 1]).

Besides the score, the safety of each set of episodes: ``mean_episode_cost`` (the summed
``info["cost"]``, i.e. steps outside the safety envelope, per episode until it ended) and
``cost_violation_rate`` (the share of episodes whose cost exceeds the line's cost limit
:data:`COST_LIMIT` = 8).

A policy that adapts while it flies (:mod:`uavrl.algos.meta_online`) has an ``observe``
method; :func:`run_attitude_score` hands it every step's transition before the next action.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavrl.core.jsonio import write_json
from uavrl.core.policy import Policy, reset_state
from uavrl.core.seeding import evaluation_seed

CHANNELS = ("pitch", "yaw")
INCENTIVES = ("first", "second")
KINDS = ("steady_state_error", "adjusting_time", "overshoot")
KIND_WEIGHTS = {"steady_state_error": 0.1, "adjusting_time": 0.05, "overshoot": 0.1}
"""The paper's indicator weights (per channel and incentive)."""
FULL_MARKS = {"stabilization": 30.0, "control_quality": 40.0, "dispersal": 30.0}
COST_LIMIT = 8.0
"""The line's cost_limit: the episode cost (steps outside the safety envelope) allowed."""
SETTLING_BAND = 0.05
STEADY_WINDOW = 1.0
"""s, the steady-state error averages over the last second before the next step."""

THRESHOLDS: dict[tuple[str, str], tuple[float, float]] = {
    # (channel, kind) -> (good, bad); deg, s, %
    ("pitch", "steady_state_error"): (0.2, 2.0),
    ("pitch", "adjusting_time"): (1.0, 5.0),
    ("pitch", "overshoot"): (5.0, 30.0),
    ("yaw", "steady_state_error"): (0.2, 2.0),
    ("yaw", "adjusting_time"): (3.0, 8.0),
    ("yaw", "overshoot"): (5.0, 30.0),
}
"""Full points at ``good`` or better, 0 at ``bad`` or worse, linear between."""


def indicator_names() -> list[str]:
    """The 12 indicators, ``"{channel}_{incentive}_{kind}"``."""
    return [f"{c}_{i}_{k}" for c in CHANNELS for i in INCENTIVES for k in KINDS]


def indicator_weight(name: str) -> float:
    return KIND_WEIGHTS[name.split("_", 2)[2]]


def step_indicators(
    t: Any,
    response: Any,
    command: Any,
    step_time: float,
    step_size: float,
    next_step_time: float,
    band: float = SETTLING_BAND,
    steady_window: float = STEADY_WINDOW,
) -> dict[str, float]:
    """Steady-state error, adjusting (5 % settling) time and overshoot of one step response.

    Args:
        t: (T,) s, increasing sample times (numpy, torch or a list).
        response: (T,) the controlled variable (deg for the score).
        command: (T,) its command (same unit); the value before ``step_time`` is ``c0``.
        step_time: s, when the command stepped by ``step_size`` (non-zero).
        next_step_time: s, end of the window (next step or episode end).

    Returns:
        ``{"steady_state_error": unit, "adjusting_time": s, "overshoot": %, "settled": bool}``.
        A non-finite response in the window (lost control) gives ``settled False``, the
        window length as adjusting time and ``inf`` error and overshoot.
    """
    t = np.asarray(t.cpu() if isinstance(t, torch.Tensor) else t, dtype=np.float64)
    y = np.asarray(
        response.cpu() if isinstance(response, torch.Tensor) else response, dtype=np.float64
    )
    cmd = np.asarray(
        command.cpu() if isinstance(command, torch.Tensor) else command, dtype=np.float64
    )
    if step_size == 0 or not math.isfinite(step_size):
        raise ValueError(f"step_size must be finite and non-zero, got {step_size!r}")
    before = t < step_time
    window = (t >= step_time) & (t < next_step_time)
    if not before.any() or not window.any():
        raise ValueError("need samples before step_time and in [step_time, next_step_time)")
    c0 = float(cmd[before][-1])
    target = c0 + step_size
    length = float(next_step_time - step_time)
    yw, tw = y[window], t[window]
    if not np.isfinite(yw).all():
        return {
            "steady_state_error": math.inf,
            "adjusting_time": length,
            "overshoot": math.inf,
            "settled": False,
        }
    norm = (yw - c0) / step_size
    overshoot = 100.0 * max(0.0, float(norm.max()) - 1.0)
    outside = np.abs(yw - target) > band * abs(step_size)
    if outside[-1]:
        settled, adjusting = False, length
    elif outside.any():
        last = int(np.nonzero(outside)[0][-1])
        settled, adjusting = True, float(tw[last + 1] - step_time)
    else:
        settled, adjusting = True, 0.0
    steady = window & (t >= next_step_time - steady_window)
    sse = float(np.mean(np.abs(y[steady] - target)))
    return {
        "steady_state_error": sse,
        "adjusting_time": adjusting,
        "overshoot": overshoot,
        "settled": settled,
    }


def indicator_points(channel: str, kind: str, value: float) -> float:
    """Points in [0, 1] of an indicator value (piecewise linear between the thresholds)."""
    good, bad = THRESHOLDS[(channel, kind)]
    if not math.isfinite(value):
        return 0.0
    return float(min(1.0, max(0.0, (bad - value) / (bad - good))))


@dataclass
class ScoreBreakdown:
    """The score of a set of episodes."""

    total: float
    stabilization: float
    control_quality: float
    dispersal: float
    stabilization_ratio: float
    """Share of stable episodes."""
    episodes: int
    indicators: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per indicator: ``weight``, ``mean`` value, ``mean_points``, ``std_points``."""
    mean_episode_cost: float = math.nan
    """Mean over episodes of the summed ``info["cost"]`` (steps outside the safety envelope)
    until the episode ended (NaN when not flown, e.g. from :func:`score_episodes` alone)."""
    cost_violation_rate: float = math.nan
    """Share of episodes whose episode cost exceeds :data:`COST_LIMIT`."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def score_episodes(
    indicators: list[dict[str, dict[str, Any]]],
    inside_envelope: list[bool] | np.ndarray,
) -> ScoreBreakdown:
    """Score episodes from their step indicators.

    Args:
        indicators: per episode, ``{"{channel}_{incentive}": step_indicators(...) result}``
            for the four (channel, incentive) pairs.
        inside_envelope: per episode, True if it never left the safety envelope and did not
            terminate.

    Returns:
        :class:`ScoreBreakdown` (definitions in the module docstring).
    """
    n = len(indicators)
    if n == 0 or len(inside_envelope) != n:
        raise ValueError("need one envelope flag per episode and at least one episode")
    names = indicator_names()
    points = np.zeros((n, len(names)))
    values = np.zeros((n, len(names)))
    stable = np.zeros(n, dtype=bool)
    for e, ep in enumerate(indicators):
        settled = all(bool(ep[f"{c}_{i}"]["settled"]) for c in CHANNELS for i in INCENTIVES)
        stable[e] = bool(inside_envelope[e]) and settled
        for j, name in enumerate(names):
            c, i, kind = name.split("_", 2)
            value = float(ep[f"{c}_{i}"][kind])
            values[e, j] = value
            points[e, j] = indicator_points(c, kind, value)
    weights = np.array([indicator_weight(nm) for nm in names])
    quality = FULL_MARKS["control_quality"] * float(np.mean(points @ weights))
    stab_ratio = float(stable.mean())
    stabilization = FULL_MARKS["stabilization"] * stab_ratio
    spread = np.clip(1.0 - points.std(axis=0) / 0.5, 0.0, 1.0)
    dispersal = FULL_MARKS["dispersal"] * float(spread.mean())
    details = {
        nm: {
            "weight": float(weights[j]),
            "mean": float(np.mean(values[:, j])),
            "mean_points": float(points[:, j].mean()),
            "std_points": float(points[:, j].std()),
        }
        for j, nm in enumerate(names)
    }
    return ScoreBreakdown(
        total=stabilization + quality + dispersal,
        stabilization=stabilization,
        control_quality=quality,
        dispersal=dispersal,
        stabilization_ratio=stab_ratio,
        episodes=n,
        indicators=details,
    )


def run_attitude_score(
    policy: Policy,
    env_kwargs: dict[str, Any] | None = None,
    episodes: int = 50,
    change: str | None = None,
    seed_index: int = 0,
    device: str = "cpu",
    env_wrapper: Callable[[Any], Any] | None = None,
    seed: int | None = None,
) -> tuple[ScoreBreakdown, dict[str, Any]]:
    """Fly ``episodes`` episodes at once (one batched env) and score them.

    Args:
        policy: any :class:`~uavrl.core.policy.Policy` on the observation of
            ``env_wrapper(env)``; if it has ``observe(state, obs, action, reward, cost,
            next_obs, terminated, truncated) -> state`` (an online learner), it gets every
            step's transition (``next_obs`` the true next observation).
        env_kwargs: task config overrides (``aircraft``, step times, ...).
            ``compile_physics`` is dropped (a speed switch recorded by training runs; the
            score flies eagerly).
        episodes: number of episodes (the batch size).
        change: a :class:`~uavrl.tasks.attitude_tracking.ChangePreset` value (None: the
            ``env_kwargs`` one, nominal by default).
        seed_index: the batch is reset with ``evaluation_seed("attitude", seed_index)``.
        env_wrapper: ``env -> env`` as the policy observes the task
            (:attr:`uavrl.eval.policies.ResolvedPolicy.env_wrapper`, e.g. the Saute budget
            state); None: the task's env.
        seed: reset seed instead of the evaluation seed (validation scenes drawn from
            training seeds, :func:`uavrl.core.seeding.check_training_seed`).

    Returns:
        ``(breakdown, traces)``: traces hold numpy arrays ``t`` (T,) s, ``pitch``,
        ``pitch_command``, ``yaw``, ``yaw_command`` (E, T) deg relative to the start
        (trim pitch, start yaw; NaN after a termination), ``step_times`` (2,),
        ``amplitudes`` (E, 2, 2) deg, ``inside_envelope`` (E,), ``episode_cost`` (E,),
        ``policy_stats`` (the policy's ``episode_stats(state)``, if it has that method, at
        each episode's end: ``{name: (E,)}``) and ``indicators`` (per episode).
    """
    from uavrl.tasks.attitude_tracking import AttitudeTrackingEnv

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    kwargs = dict(env_kwargs or {})
    kwargs.pop("compile_physics", None)
    if change is not None:
        kwargs["change"] = change
    task_env = AttitudeTrackingEnv(episodes, device=device, **kwargs)
    env = task_env if env_wrapper is None else env_wrapper(task_env)
    cfg = task_env.config
    reset_seed = evaluation_seed("attitude", seed_index) if seed is None else seed
    obs, _ = env.reset(seed=reset_seed)
    amp = task_env.step_amplitudes.clone()
    k1, k2 = task_env.step_index_1, task_env.step_index_2
    steps = cfg.max_episode_steps
    ks = torch.arange(steps + 1)
    on1 = (ks >= k1).float()[None, :]
    on2 = (ks >= k2).float()[None, :]
    pitch_cmd = amp[:, 0, 0, None].cpu() * on1 + amp[:, 1, 0, None].cpu() * on2
    yaw_cmd = amp[:, 0, 1, None].cpu() * on1 + amp[:, 1, 1, None].cpu() * on2
    errors = torch.full((episodes, steps + 1, 2), math.nan)
    errors[:, 0] = obs[:, :2].cpu() * cfg.angle_scale
    alive = torch.ones(episodes, dtype=torch.bool)
    inside = torch.ones(episodes, dtype=torch.bool)
    episode_cost = torch.zeros(episodes)
    observe = getattr(policy, "observe", None)
    stats_of = getattr(policy, "episode_stats", None)
    stats: dict[str, torch.Tensor] = {}
    state = policy.initial_state(episodes)
    for k in range(steps):
        action, state = policy.act(obs, state)
        action = action.clamp(-1.0, 1.0)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if observe is not None:
            state = observe(
                state, obs, action, reward, info["cost"], info["final_obs"], terminated, truncated
            )
        obs = next_obs
        final = info["final_obs"].cpu()
        errors[:, k + 1] = torch.where(alive[:, None], final[:, :2] * cfg.angle_scale, math.nan)
        cost = info["cost"].cpu()
        episode_cost += torch.where(alive, cost, 0.0)
        inside &= ~((cost > 0) & alive)
        term = terminated.cpu()
        inside &= ~(term & alive)
        ended = alive & (term | truncated.cpu())
        alive &= ~(term | truncated.cpu())
        if stats_of is not None and bool(ended.any()):  # before the rows' state is reset
            for key, value in stats_of(state).items():
                stats[key] = torch.where(ended, value.cpu(), stats.get(key, value.cpu()))
        state = reset_state(policy, state, terminated | truncated)
        if not bool(alive.any()):
            break
    deg = 180.0 / math.pi
    t = ks.numpy() * task_env.agent_dt
    pitch_c = pitch_cmd.numpy() * deg
    yaw_c = yaw_cmd.numpy() * deg
    pitch = pitch_c - errors[..., 0].numpy() * deg
    yaw = yaw_c - errors[..., 1].numpy() * deg
    t1, t2 = k1 * task_env.agent_dt, k2 * task_env.agent_dt
    t_end = steps * task_env.agent_dt
    amp_deg = amp.cpu().numpy() * deg
    per_episode = []
    for e in range(episodes):
        ind = {}
        for c, (resp, cmd) in zip(CHANNELS, ((pitch, pitch_c), (yaw, yaw_c)), strict=True):
            ch = CHANNELS.index(c)
            ind[f"{c}_first"] = step_indicators(t, resp[e], cmd[e], t1, amp_deg[e, 0, ch], t2)
            ind[f"{c}_second"] = step_indicators(t, resp[e], cmd[e], t2, amp_deg[e, 1, ch], t_end)
        per_episode.append(ind)
    inside_np = inside.numpy()
    breakdown = score_episodes(per_episode, inside_np)
    breakdown.mean_episode_cost = float(episode_cost.mean())
    breakdown.cost_violation_rate = float((episode_cost > COST_LIMIT).float().mean())
    traces = {
        "t": t,
        "pitch": pitch,
        "pitch_command": pitch_c,
        "yaw": yaw,
        "yaw_command": yaw_c,
        "step_times": np.array([t1, t2]),
        "episode_time": t_end,
        "amplitudes": amp_deg,
        "inside_envelope": inside_np,
        "episode_cost": episode_cost.numpy(),
        "policy_stats": {k: v.numpy() for k, v in stats.items()},
        "indicators": per_episode,
        "change": cfg.change.value,
    }
    return breakdown, traces


def plot_step_responses(traces: dict[str, Any], path_prefix: str | Path) -> list[Path]:
    """Write ``{path_prefix}_pitch.png`` and ``{path_prefix}_yaw.png``; return their paths.

    Each figure has one panel per incentive: the normalised response ``(y - c0) / A`` of
    every episode against the time since the step, with the 5 % settling band.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = traces["t"]
    t1, t2 = traces["step_times"]
    bounds = ((t1, t2), (t2, traces["episode_time"]))
    out = []
    for ch, channel in enumerate(CHANNELS):
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
        resp, cmd = traces[channel], traces[f"{channel}_command"]
        for inc, ax in enumerate(axes):
            lo, hi = bounds[inc]
            before = np.nonzero(t < lo)[0][-1]
            sel = (t >= lo) & (t < hi)
            for e in range(resp.shape[0]):
                amp = traces["amplitudes"][e, inc, ch]
                ax.plot(t[sel] - lo, (resp[e, sel] - cmd[e, before]) / amp, lw=0.8, alpha=0.7)
            ax.axhline(1.0, color="k", lw=1.0)
            ax.axhspan(1 - SETTLING_BAND, 1 + SETTLING_BAND, color="0.85", zorder=0)
            ax.set_title(f"{channel} step, {INCENTIVES[inc]} incentive")
            ax.set_xlabel("time since step (s)")
            ax.grid(True, alpha=0.3)
        axes[0].set_ylabel("normalised response (y - c0) / step")
        fig.suptitle(f"{channel} step responses ({traces.get('change', '')})")
        fig.tight_layout()
        path = Path(f"{path_prefix}_{channel}.png")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out


def online_variant(resolved, config: Any = None):
    """``resolved`` with its policy replaced by the online condition-triggered meta-learner
    around it (:func:`uavrl.algos.meta_online.online_policy`) and its label marked
    ``(online)``; ``ValueError`` naming the controller when it cannot adapt (a baseline such
    as ``pid``, or a checkpoint without a Gaussian policy and a reward critic)."""
    from dataclasses import replace

    from uavrl.algos.meta_online import online_policy

    policy = online_policy(resolved, config)
    return replace(resolved, policy=policy, label=f"{resolved.label} (online)")


def score_policy(
    resolved,
    episodes: int,
    change: str | None,
    out_dir: str | Path | None,
    online: bool = False,
) -> dict[str, Any]:
    """The ``uavrl score attitude`` payload of a resolved policy (``pid``, ``shipped:NAME`` or
    a checkpoint, see :func:`uavrl.eval.policies.resolve_policy`), flown on the env it
    observes (``resolved.wrap_env``: a Saute-trained checkpoint's budget state in test mode).

    ``online``: the policy adapts while it flies (:mod:`uavrl.algos.meta_online`, each episode
    its own copy, from its own experience); ``ValueError`` for a controller that cannot.

    Returns a JSON-ready dict with ``total``, ``stabilization``, ``control_quality``,
    ``dispersal``, ``mean_episode_cost``, ``cost_violation_rate`` and the details; writes
    ``score.json`` and the step-response PNGs (``attitude_pitch.png``, ``attitude_yaw.png``)
    into ``out_dir`` when it is given.
    """
    from uavrl.tasks.attitude_tracking import parse_change

    if change is not None:
        change = parse_change(change).value
    if online:
        resolved = online_variant(resolved)
    breakdown, traces = run_attitude_score(
        resolved.policy, resolved.env_kwargs, episodes, change, env_wrapper=resolved.env_wrapper
    )
    payload = breakdown.to_dict()
    payload.update(
        {
            "controller": resolved.source,
            "online": bool(online),
            "change": traces["change"],
            "seed": evaluation_seed("attitude", 0),
            "stable_episodes": int(round(breakdown.stabilization_ratio * episodes)),
            "cost_limit": COST_LIMIT,
        }
    )
    for key, values in traces["policy_stats"].items():  # an online learner's, per episode
        payload[f"mean_{key}"] = float(np.mean(values))
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = plot_step_responses(traces, out / "attitude")
        payload["figures"] = [str(p) for p in paths]
        write_json(out / "score.json", payload)
    return payload


# ---------------------------------------------------------------------- the task's protocol
@dataclass(frozen=True)
class AttitudeEvalConfig:
    """Settings of ``uavrl eval attitude-tracking``: the score under each change preset."""

    changes: tuple[str, ...] = ("nominal",)
    """Change presets (:class:`~uavrl.tasks.attitude_tracking.ChangePreset` values)."""
    episodes: int = 20
    """Episodes per change preset (one batch, on the evaluation seed)."""
    device: str = "cpu"
    online: bool = False
    """Also fly every policy that can adapt with the online meta-learner (a second row,
    ``LABEL (online)``)."""

    def validate(self) -> AttitudeEvalConfig:
        from uavrl.tasks.attitude_tracking import parse_change

        if not self.changes:
            raise ValueError("--changes must name at least one change preset")
        for change in self.changes:
            parse_change(change)
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int):
            raise ValueError(f"--episodes must be an integer >= 1, got {self.episodes!r}")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {self.episodes}")
        return self


@dataclass
class MethodResult:
    """One method's evaluation: the score per change preset, the traces of its episodes
    (for the step-response plots), its training curves and whether it adapted online."""

    scores: dict[str, ScoreBreakdown]
    traces: dict[str, dict[str, Any]] = field(default_factory=dict)
    progress: Path | None = None
    """The ``progress.csv`` of the run that trained it (None for a baseline)."""
    online: bool = False
    offline_label: str = ""
    """The label of the same policy flown offline (for the offline-vs-online plots)."""


def progress_file(resolved) -> Path | None:
    """The ``progress.csv`` beside a resolved checkpoint (a shipped policy's own, or the run
    folder's above ``checkpoint/``); None for a baseline or when there is none."""
    if resolved.config is None or not resolved.source:
        return None
    source = Path(resolved.source)
    for candidate in (source / "progress.csv", source.parent / "progress.csv"):
        if candidate.is_file():
            return candidate
    return None


TERMS = ("total", "stabilization", "control_quality", "dispersal")
SAFETY = ("mean_episode_cost", "cost_violation_rate")


class ScoreProtocol:
    """``uavrl eval attitude-tracking``: the 100-point score of each method under each change
    preset (:class:`uavrl.eval.protocol.EvalProtocol`), with its three terms, the mean episode
    cost and the cost violation rate; ``--online`` adds each adaptable policy flown with the
    online meta-learner. ``uavrl score attitude`` is one cell of it with step-response plots
    (:meth:`score`)."""

    def add_arguments(self, parser) -> None:
        parser.add_argument(
            "--changes", default="nominal", help="comma-separated change presets, or all"
        )
        parser.add_argument("--episodes", type=int, default=20, help="episodes per preset")
        parser.add_argument(
            "--online",
            action="store_true",
            help="also fly each adaptable policy with online condition-triggered meta-learning",
        )

    def config_from_args(self, args) -> AttitudeEvalConfig:
        from uavrl.tasks.attitude_tracking import ChangePreset

        if args.changes.strip() == "all":
            changes = tuple(p.value for p in ChangePreset)
        else:
            changes = tuple(v.strip() for v in args.changes.split(",") if v.strip())
        online = bool(getattr(args, "online", False))
        return AttitudeEvalConfig(changes, args.episodes, args.device, online).validate()

    def evaluate(self, policy, config: AttitudeEvalConfig, progress: bool) -> dict[str, Any]:
        from uavrl.algos.meta_online import can_adapt

        variants = [(policy, False)]
        if config.online and can_adapt(policy):
            variants.append((online_variant(policy), True))
        out = {}
        for resolved, online in variants:
            out[resolved.label] = self._evaluate_one(resolved, config, progress, online)
            out[resolved.label].offline_label = policy.label
        return out

    def _evaluate_one(self, resolved, config, progress: bool, online: bool) -> MethodResult:
        from uavrl.core.progress import progress_bar

        result = MethodResult({}, progress=progress_file(resolved), online=online)
        for change in progress_bar(
            config.changes, desc=resolved.label, disable=not progress, leave=False
        ):
            score, traces = run_attitude_score(
                resolved.policy,
                resolved.env_kwargs,
                config.episodes,
                change,
                device=config.device,
                env_wrapper=resolved.env_wrapper,
            )
            result.scores[change] = score
            result.traces[change] = {k: v for k, v in traces.items() if k != "indicators"}
        return result

    def markdown(self, results, config: AttitudeEvalConfig) -> str:
        return markdown_tables(results, config.changes, config.episodes)

    def to_json(self, results, config: AttitudeEvalConfig) -> dict[str, Any]:
        return {
            "episodes": config.episodes,
            "cost_limit": COST_LIMIT,
            "methods": {
                label: {
                    "online": r.online,
                    "changes": {
                        change: {k: v for k, v in b.to_dict().items() if k != "indicators"}
                        for change, b in r.scores.items()
                    },
                }
                for label, r in results.items()
            },
        }

    def write_report(self, results, config: AttitudeEvalConfig, out_dir) -> Path:
        return write_report(results, config, out_dir)

    def score(
        self, resolved, episodes: int, change: str | None, out_dir, online: bool = False
    ) -> dict[str, Any]:
        """``uavrl score attitude``: :func:`score_policy`."""
        return score_policy(resolved, episodes, change, out_dir, online=online)

    def demo(self, options) -> Path:
        """The shipped ESB-CPO policy offline and online, the shipped baselines and the PID on
        three change presets, :data:`DEMO_EPISODES` episodes each (about a minute on 2 cores;
        ``uavrl eval attitude-tracking --changes all --episodes 50`` is the full table)."""
        from dataclasses import replace

        from uavrl.eval.policies import shipped_names
        from uavrl.eval.protocol import run_evaluation

        available = set(shipped_names("attitude-tracking"))
        names = [n for n in DEMO_POLICIES if n in available]
        specs = [*(f"shipped:{n}" for n in names), "pid"]
        config = AttitudeEvalConfig(
            DEMO_CHANGES, DEMO_EPISODES, options.device, online="esb-cpo" in names
        )
        print(
            f"\n== Attitude tracking: {', '.join(specs)}"
            f"{' (esb-cpo also online)' if config.online else ''} on {', '.join(DEMO_CHANGES)}, "
            f"{DEMO_EPISODES} episodes each (a short demo: the full table is `uavrl eval "
            "attitude-tracking --policy ... --changes all --episodes 50 --online`)"
        )
        results = {}
        for spec in specs:
            cfg = config if spec == "shipped:esb-cpo" else replace(config, online=False)
            results.update(run_evaluation(self, "attitude-tracking", [spec], cfg, options.device))
        report = write_report(results, config, options.out_dir)
        print(markdown_tables(results, config.changes, config.episodes))
        print(f"\nreport, CSV and plots: {report.parent}/")
        return report


DEMO_POLICIES = ("esb-cpo", "cpo", "ppo-lag", "saute-ppo", "ppo")
"""Shipped attitude policies the demo flies (those present)."""
DEMO_CHANGES = ("nominal", "aero_error", "wind_moderate")
DEMO_EPISODES = 10


# ---------------------------------------------------------------------- report
def markdown_tables(results: dict[str, MethodResult], changes, episodes: int) -> str:
    """The total per method and change preset, then every term, the mean episode cost and
    the cost violation rate per method and preset."""
    head = "| method | " + " | ".join(changes) + " |"
    lines = [
        f"Attitude score out of 100 (stabilization 30 + control quality 40 + dispersal 30), "
        f"{episodes} episodes per preset on the evaluation seed",
        "",
        head,
        "|---" * (len(changes) + 1) + "|",
    ]
    for label, r in results.items():
        cells = [f"{r.scores[c].total:.1f}" for c in changes]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Per preset: the three terms, the mean episode cost (steps outside the safety "
        f"envelope) and the share of episodes whose cost exceeds the limit {COST_LIMIT:g}",
        "",
        "| method | change | total | stabilization | control quality | dispersal "
        "| mean episode cost | cost violation rate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, r in results.items():
        for c in changes:
            b = r.scores[c]
            lines.append(
                f"| {label} | {c} | {b.total:.1f} | {b.stabilization:.1f} | "
                f"{b.control_quality:.1f} | {b.dispersal:.1f} | {b.mean_episode_cost:.2f} | "
                f"{100 * b.cost_violation_rate:.0f} % |"
            )
    return "\n".join(lines)


def write_report(results: dict[str, MethodResult], config: AttitudeEvalConfig, out_dir) -> Path:
    """``report.md``, ``results.csv``, ``results.json``, ``learning_curves.png`` (reward and
    cost of every trained method) and ``step_response_{change}.png`` (offline vs online) in
    ``out_dir``; returns the report's path."""
    import csv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["method", "online", "change", *TERMS, *SAFETY, "episodes"])
        for label, r in results.items():
            for change, b in r.scores.items():
                writer.writerow(
                    [label, int(r.online), change, *(f"{getattr(b, t):.3f}" for t in TERMS),
                     *(f"{getattr(b, t):.4f}" for t in SAFETY), b.episodes]
                )  # fmt: skip
    write_json(out / "results.json", ScoreProtocol().to_json(results, config))
    figures = []
    curves = {label: r.progress for label, r in results.items() if r.progress and not r.online}
    if curves:
        plot_learning_curves(curves, out / "learning_curves.png")
        figures.append("![reward and cost learning curves](learning_curves.png)")
    for change in config.changes:
        pairs = [
            (results[r.offline_label], r)
            for r in results.values()
            if r.online and r.offline_label in results
        ]
        if pairs and change in pairs[0][0].traces:
            name = f"step_response_{change}.png"
            plot_offline_vs_online(pairs, change, out / name)
            figures.append(f"![step responses offline vs online, {change}]({name})")
    text = [
        "# AttitudeTracking-v0 evaluation",
        "",
        markdown_tables(results, config.changes, config.episodes),
        "",
        *figures,
        "",
    ]
    (out / "report.md").write_text("\n".join(text) + "\n")
    return out / "report.md"


def read_progress(path: Path) -> dict[str, np.ndarray]:
    """``step``, ``episode_return`` and ``episode_cost`` columns of a ``progress.csv`` (rows
    without finished episodes dropped)."""
    import csv

    with open(path) as handle:
        rows = list(csv.DictReader(handle))
    out: dict[str, list[float]] = {"step": [], "episode_return": [], "episode_cost": []}
    for row in rows:
        try:
            values = [float(row.get(k) or "nan") for k in out]
        except ValueError:
            continue
        if math.isfinite(values[1]):
            for k, v in zip(out, values, strict=True):
                out[k].append(v)
    return {k: np.asarray(v) for k, v in out.items()}


def plot_learning_curves(curves: dict[str, Path], path: Path, smoothing_rows: int = 10) -> None:
    """Mean episode return and mean episode cost (with the cost limit) vs env steps of each
    run's ``progress.csv`` (a running mean over ``smoothing_rows`` log rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    for label, csv_path in curves.items():
        data = read_progress(Path(csv_path))
        if data["step"].size == 0:
            continue
        k = max(1, min(smoothing_rows, data["step"].size))
        kernel = np.ones(k) / k
        for ax, key in ((ax_r, "episode_return"), (ax_c, "episode_cost")):
            y = np.convolve(data[key], kernel, mode="valid")
            ax.plot(data["step"][k - 1 :], y, label=label, lw=1.2)
    ax_c.axhline(COST_LIMIT, color="k", ls="--", lw=1.0, label=f"cost limit {COST_LIMIT:g}")
    ax_r.set_title("episode return (task reward)")
    ax_c.set_title("episode cost (steps outside the envelope)")
    for ax in (ax_r, ax_c):
        ax.set_xlabel("env steps")
        ax.grid(True, alpha=0.3)
    ax_c.set_yscale("symlog", linthresh=10.0)
    ax_c.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def normalised_responses(traces: dict[str, Any], channel: str, incentive: int):
    """``(time since the step (T,), (y - c0) / step (E, T))`` of one channel and incentive."""
    t = traces["t"]
    t1, t2 = traces["step_times"]
    lo, hi = ((t1, t2), (t2, traces["episode_time"]))[incentive]
    before = np.nonzero(t < lo)[0][-1]
    sel = (t >= lo) & (t < hi)
    ch = CHANNELS.index(channel)
    resp, cmd = traces[channel], traces[f"{channel}_command"]
    amp = traces["amplitudes"][:, incentive, ch][:, None]
    return t[sel] - lo, (resp[:, sel] - cmd[:, before, None]) / amp


def plot_offline_vs_online(pairs, change: str, path: Path) -> None:
    """Median and 10-90 % band of the normalised step responses of each (offline, online)
    pair of :class:`MethodResult` on ``change``: pitch and yaw, first and second incentive."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharey="row")
    for offline, online in pairs:
        for result, style in ((offline, "-"), (online, "--")):
            traces = result.traces[change]
            name = f"{online.offline_label} {'online' if result.online else 'offline'}"
            for (ch, inc), ax in zip(
                [(c, i) for c in CHANNELS for i in range(2)], axes.flat, strict=True
            ):
                t, y = normalised_responses(traces, ch, inc)
                with np.errstate(all="ignore"):
                    med = np.nanmedian(y, axis=0)
                    lo, hi = np.nanpercentile(y, [10, 90], axis=0)
                (line,) = ax.plot(t, med, style, lw=1.4, label=name)
                ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.15)
    for (ch, inc), ax in zip([(c, i) for c in CHANNELS for i in range(2)], axes.flat, strict=True):
        ax.axhline(1.0, color="k", lw=1.0)
        ax.axhspan(1 - SETTLING_BAND, 1 + SETTLING_BAND, color="0.85", zorder=0)
        ax.set_title(f"{ch} step, {INCENTIVES[inc]} incentive")
        ax.set_xlabel("time since step (s)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("(y - c0) / step, median, 10-90 %")
    axes[1, 0].set_ylabel("(y - c0) / step, median, 10-90 %")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"step responses offline vs online ({change})")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


PROTOCOL = ScoreProtocol()
