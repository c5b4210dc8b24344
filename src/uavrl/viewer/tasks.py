"""The viewer's per-task adapters: which env, which policies, which keys, what a frame holds.

The scene protocol. A task the viewer can show has a ``BatchedEnv`` with two methods:

* ``scene(row) -> dict``: what stays fixed during an episode, JSON-able plain Python, with
  ``"task"`` (the Gymnasium id) so the page knows how to draw it; sent when an episode starts;
* ``frame(row) -> dict``: the per-step state (a few ``.tolist()`` calls), sent every step.

A :class:`ViewerTask` adds what the live session needs around them: it builds the env and the
agent from a policy spec, names the logical keys of a human takeover and how they enter the
action (``blend``: ``clip(agent + 1.25 h, -1, 1)`` on the keyed axes), and turns the env's
``frame`` and an episode's metrics into the wire's ``frame`` and ``episode`` messages.

=====================  ======================  ==========================================
task (CLI name)        policies                keys (logical) -> blended axes
=====================  ======================  ==========================================
``urban-pursuit``      PATH, shipped:NAME,     forward/back/left/right/up/down -> NED
                       baseline, none (hover)  velocity command (north, east, down)
``attitude-tracking``  pid, PATH, shipped:NAME pitch_up/pitch_down -> elevator (-/+),
                       none (zero action)      roll_left/roll_right -> aileron (-/+),
                                               yaw_left/yaw_right -> rudder (+/-);
                                               the throttle stays the agent's
``iot-collection``     planner, PATH,          faster/slower -> path command along the
                       shipped:NAME, none      velocity (+/-), left/right -> across it
                       (straight + greedy)     (-/+); the channel allocation stays the
                                               agent's
=====================  ======================  ==========================================

(Beard & McLain signs: positive elevator pitches nose down, positive rudder yaws left, so
"pitch up" is a negative elevator and "yaw right" a negative rudder.) See docs/viewer.md.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uavrl import TASKS


def _r(values: Any, digits: int = 3) -> Any:
    """Round floats (recursively in lists) to ``digits``; non-finite floats become ``None``."""
    if isinstance(values, list):
        return [_r(v, digits) for v in values]
    if isinstance(values, float):
        return round(values, digits) if math.isfinite(values) else None
    return values


def _metric(episode: dict[str, torch.Tensor], key: str, digits: int = 4) -> float | None:
    value = float(episode[key][0])
    return round(value, digits) if math.isfinite(value) else None


def _load_checkpoint(spec: str, env_id: str, what: str) -> tuple[Any, str, dict[str, Any]]:
    """A checkpoint (PATH, run folder or ``shipped:NAME``) trained on ``env_id``."""
    from uavrl.algos.checkpoint import load_checkpoint_metadata, load_policy
    from uavrl.eval.policies import checkpoint_location

    path, label = checkpoint_location(spec, f"{what} nor a checkpoint directory")
    meta = load_checkpoint_metadata(path)
    if meta.get("env_id") != env_id:
        raise ValueError(f"policy {spec!r} was trained on {meta.get('env_id')}, not {env_id}")
    env_kwargs = dict(meta.get("env_kwargs") or {})
    env_kwargs.pop("num_envs", None)
    env_kwargs.pop("device", None)
    return load_policy(path), label, env_kwargs


class ZeroPolicy:
    """A ``Policy`` that always returns zeros of ``dim`` (hover, neutral controls, straight)."""

    def __init__(self, dim: int) -> None:
        self.dim = dim

    def initial_state(self, num_envs: int) -> None:
        return None

    def act(self, obs: torch.Tensor, state: Any) -> tuple[torch.Tensor, Any]:
        return torch.zeros(obs.shape[0], self.dim, dtype=obs.dtype, device=obs.device), state


class ViewerTask:
    """What the viewer needs of one task; subclasses fill in the class attributes and hooks.

    Attributes:
        env: the task's ``BatchedEnv`` (``num_envs=1``).
        policy / label: the agent and its name in the HUD.
        rate_hz: agent steps per second of wall time in the viewer (live and replay).
        dt: simulated seconds per agent step.
    """

    name: str = ""
    keys: dict[str, tuple[int, float]] = {}
    """Logical key -> (index into the blended part of the action, sign)."""
    human_axes: int = 0
    outcomes: tuple[str, ...] = ()
    """Episode outcomes besides ``reset``, checked in order (the default is the last)."""
    record_metrics: tuple[str, ...] = ()
    """``info["episode"]`` metrics copied into an episode record (with return and length)."""

    env: Any
    policy: Any
    label: str
    rate_hz: float
    dt: float

    @property
    def env_id(self) -> str:
        return TASKS[self.name]

    @classmethod
    def human_vector(cls, held) -> np.ndarray:
        """Per-axis human command in {-1, 0, 1} from held logical keys (opposites cancel)."""
        h = np.zeros(cls.human_axes, dtype=np.float32)
        for key in held:
            axis, sign = cls.keys[key]
            h[axis] += sign
        return h

    def split_action(self, action: Any) -> np.ndarray:
        """The blendable part of the policy's action for row 0, float32 in [-1, 1]."""
        return np.clip(action[0].detach().cpu().numpy().astype(np.float32), -1.0, 1.0)

    def join_action(self, command: np.ndarray, action: Any) -> Any:
        """The env action from the blended ``command`` and the policy's full ``action``."""
        return torch.from_numpy(command)[None]

    def neutral(self) -> np.ndarray:
        """The blendable action shown before the first step of an episode."""
        return np.zeros(self.human_axes, np.float32)

    def hello(self) -> dict[str, Any]:
        return {}

    def frame_fields(self, command: np.ndarray, info: dict[str, Any] | None) -> dict[str, Any]:
        """The task's part of a ``frame`` message (the env's ``frame(0)`` plus derived values)."""
        raise NotImplementedError

    def outcome(self, episode: dict[str, torch.Tensor]) -> str:
        for name in self.outcomes[:-1]:
            if float(episode[name][0]) > 0.5:
                return name
        return self.outcomes[-1]

    def record(self, episode: dict[str, torch.Tensor]) -> dict[str, Any]:
        """The metrics of a finished episode (row 0) for its ``episode`` record."""
        record = {key: _metric(episode, key) for key in ("return", *self.record_metrics)}
        record["length"] = int(episode["length"][0])
        return record


# ---------------------------------------------------------------------- urban pursuit
class UrbanPursuitTask(ViewerTask):
    """``uavrl/UrbanPursuit-v0``: the drone chases the target through the city."""

    name = "urban-pursuit"
    keys = {
        "forward": (0, 1.0),
        "back": (0, -1.0),
        "right": (1, 1.0),
        "left": (1, -1.0),
        "down": (2, 1.0),
        "up": (2, -1.0),
    }
    human_axes = 3
    outcomes = ("success", "collision", "too_far", "timeout")
    record_metrics = ("time_to_target", "path_length", "buildings")

    def __init__(self, policy_spec: str | None, density: float = 80.0, **options: Any) -> None:
        from uavrl.tasks.urban_pursuit import UrbanPursuitEnv

        if policy_spec is None or policy_spec == "none":
            self.policy, self.label, env_kwargs = ZeroPolicy(3), "none (hover)", {}
        else:
            from uavrl.eval.policies import resolve_policy

            resolved = resolve_policy(policy_spec)
            self.policy, self.label = resolved.policy, resolved.label
            env_kwargs = dict(resolved.env_kwargs)
        self.density = float(density)
        env_kwargs.update(options)
        self.env = UrbanPursuitEnv(num_envs=1, density=self.density, **env_kwargs)
        self.rate_hz = float(self.env.config.agent_hz)
        self.dt = 1.0 / self.rate_hz

    def hello(self) -> dict[str, Any]:
        cfg = self.env.config
        return {
            "density": self.density,
            "agent_hz": self.rate_hz,
            "max_horizontal_speed": cfg.max_horizontal_speed,
            "max_vertical_speed": cfg.max_vertical_speed,
            "ray_max_range": cfg.ray_max_range,
            "ray_directions": _r(self.env.rays.tolist(), 4),
            "reach_radius": cfg.reach_radius,
            "drone_radius": cfg.drone_radius,
            "target_height": cfg.target_height,
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        state = self.env.frame(0)
        cfg = self.env.config
        scale = np.array(
            [cfg.max_horizontal_speed, cfg.max_horizontal_speed, cfg.max_vertical_speed]
        )
        position = np.asarray(state["drone_position"])
        target = np.asarray(state["target_position"])
        return {
            "drone_position": _r(state["drone_position"]),
            "drone_quaternion": _r(state["drone_quaternion"], 4),
            "drone_velocity": _r(state["drone_velocity"]),
            "target_position": _r(state["target_position"]),
            "ray_distance": _r(state["ray_distance"], 2),
            "ray_kind": state["ray_kind"],
            "command_velocity": _r([float(c) for c in np.asarray(command) * scale], 4),
            "distance": round(float(np.linalg.norm(target - position)), 3),
            "speed": round(float(np.linalg.norm(state["drone_velocity"])), 3),
        }


# ---------------------------------------------------------------------- attitude tracking
class AttitudeTrackingTask(ViewerTask):
    """``uavrl/AttitudeTracking-v0``: the fixed-wing tracks pitch and yaw step commands.

    Policies: ``pid`` (:class:`uavrl.controllers.pid_autopilot.PIDAutopilot`, as ``uavrl score
    attitude`` builds it), ``none`` (the zero action: surfaces neutral, half throttle) or a
    checkpoint trained on the task (PATH or ``shipped:NAME``). Options: ``change`` (preset).
    """

    name = "attitude-tracking"
    keys = {
        "pitch_up": (0, -1.0),  # positive elevator pitches nose down
        "pitch_down": (0, 1.0),
        "roll_right": (1, 1.0),
        "roll_left": (1, -1.0),
        "yaw_left": (2, 1.0),  # positive rudder yaws left
        "yaw_right": (2, -1.0),
    }
    human_axes = 4  # elevator, aileron, rudder, throttle (never keyed)
    outcomes = ("loss_of_control", "ground_contact", "completed")
    record_metrics = (
        "mean_abs_pitch_error_deg",
        "mean_abs_yaw_error_deg",
        "max_abs_roll_deg",
        "envelope_violations",
    )

    def __init__(self, policy_spec: str | None, density: float = 0.0, **options: Any) -> None:
        from uavrl.tasks.attitude_tracking import AttitudeTrackingEnv

        spec = policy_spec or "none"
        if spec == "none":
            self.policy, self.label, env_kwargs = ZeroPolicy(4), "none (neutral controls)", {}
        elif spec == "pid":
            from uavrl.controllers.pid_autopilot import PIDAutopilot

            env_kwargs = {}
            self.policy, self.label = PIDAutopilot.from_env_kwargs(options), "pid autopilot"
        else:
            self.policy, self.label, env_kwargs = _load_checkpoint(
                spec, self.env_id, "pid, none, shipped:NAME"
            )
        self.env = AttitudeTrackingEnv(num_envs=1, **{**env_kwargs, **options})
        self.rate_hz = float(self.env.config.agent_hz)
        self.dt = 1.0 / self.rate_hz

    def neutral(self) -> np.ndarray:
        return self.env.last_action[0].cpu().numpy().astype(np.float32)

    def hello(self) -> dict[str, Any]:
        cfg = self.env.config
        return {
            "agent_hz": cfg.agent_hz,
            "aircraft": cfg.aircraft,
            "change": cfg.change.value,
            "episode_time": cfg.episode_time,
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        state = self.env.frame(0)
        cost = float(info["cost"][0]) if info is not None else 0.0
        return {
            "position": _r(state["position"]),
            "quaternion": _r(state["quaternion"], 5),
            "velocity_body": _r(state["velocity_body"]),
            "airspeed": _r(state["airspeed"]),
            "alpha": _r(state["alpha"], 5),
            "beta": _r(state["beta"], 5),
            "attitude": _r(state["attitude"], 5),
            "pitch_command": _r(state["pitch_command"], 5),
            "yaw_command": _r(state["yaw_command"], 5),
            "altitude": _r(state["altitude"]),
            "actuator_command": _r(state["actuator_command"], 4),
            "actuators": _r(state["actuators"], 4),
            "wind": _r(state["wind"]),
            "change": state["change"],
            "violation": cost > 0.0,
            "violations": int(self.env.violations[0]),
        }


# ---------------------------------------------------------------------- IoT collection
IOT_STEPS_PER_SECOND = 10.0
"""The IoT task steps 1 s of flight per agent step; the viewer shows 10 steps a second."""


class IoTCollectionTask(ViewerTask):
    """``uavrl/IoTCollection-v0``: the UAV crosses the region and uploads the devices' data.

    Policies: ``planner`` (:class:`uavrl.controllers.iot_planner.IoTPlannerPolicy`), ``none``
    (path command 0, i.e. straight on at constant speed, with greedy allocation:
    :class:`~uavrl.controllers.iot_planner.GreedyAllocationPolicy`), or PATH /
    ``shipped:NAME`` through :func:`uavrl.eval.policies.resolve_policy`. Options: ``layout``
    (A, B, C, D, random, mixed) and the task's other config fields.
    """

    name = "iot-collection"
    keys = {"faster": (0, 1.0), "slower": (0, -1.0), "right": (1, 1.0), "left": (1, -1.0)}
    human_axes = 2
    outcomes = ("reached_destination", "energy_exhausted", "left_region", "time_out")
    record_metrics = (
        "data_fraction",
        "data_collected_bits",
        "energy_used_j",
        "flight_time_s",
        "devices_done",
    )

    def __init__(self, policy_spec: str | None, density: float = 0.0, **options: Any) -> None:
        from uavrl.controllers.iot_planner import (
            GreedyAllocationPolicy,
            IoTPlannerPolicy,
            PlannerConfig,
        )
        from uavrl.tasks.iot_collection import IoTCollectionEnv

        spec = policy_spec or "none"
        env_kwargs: dict[str, Any] = {}
        if spec not in ("none", "planner"):
            from uavrl.eval.policies import resolve_policy

            if not spec.startswith("shipped:") and not Path(spec).exists():
                raise ValueError(
                    f"policy {spec!r} is neither planner, none, shipped:NAME nor a checkpoint "
                    "directory"
                )

            resolved = resolve_policy(spec, task="iot-collection")
            self.policy, self.label = resolved.policy, resolved.label
            env_kwargs = dict(resolved.env_kwargs)
        self.env = IoTCollectionEnv(num_envs=1, **{**env_kwargs, **options})
        if spec == "none":
            self.policy = GreedyAllocationPolicy(ZeroPolicy(2), self.env.config)
            self.label = "none (straight on, greedy allocation)"
        elif spec == "planner":
            self.policy = IoTPlannerPolicy(PlannerConfig(config=self.env.config))
            self.label = "planner (TSP + greedy)"
        self.rate_hz = IOT_STEPS_PER_SECOND
        self.dt = float(self.env.config.agent_dt)

    def split_action(self, action: Any) -> np.ndarray:
        return super().split_action(action["path"])

    def join_action(self, command: np.ndarray, action: Any) -> Any:
        return {"path": torch.from_numpy(command)[None], "allocation": action["allocation"]}

    def hello(self) -> dict[str, Any]:
        cfg = self.env.config
        return {
            "agent_dt": cfg.agent_dt,
            "layout": self.env.layout.value,
            "num_devices": cfg.num_devices,
            "num_channels": cfg.num_channels,
            "initial_energy": cfg.initial_energy,
            "energy_reserve": cfg.energy_reserve,
            "max_flight_time": cfg.max_flight_time,
            "max_acceleration": self.env.aircraft.max_acceleration,
            "speed_limit": cfg.speed_limit,
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        env = self.env
        state = env.frame(0)
        remaining = state["remaining_bits"]
        initial = env.initial_data[0]
        total = float(initial.sum())
        left = float(sum(remaining))
        fraction = (env.remaining_data[0] / initial).tolist()
        velocity = state["uav_velocity"]
        return {
            "uav_position": _r(state["uav_position"]),
            "uav_velocity": _r(velocity),
            "speed": round(math.hypot(*velocity), 3),
            "energy_j": round(state["energy_j"], 1),
            "remaining_bits": [int(round(b)) for b in remaining],
            "remaining_fraction": _r(fraction, 4),
            "data_fraction": round(max(0.0, 1.0 - left / total), 5) if total > 0 else 0.0,
            "allocation": [int(a) for a in state["allocation"]],
            "flight_time": round(float(env.flight_time[0]), 3),
            "path_acceleration": _r([float(c) * env.aircraft.max_acceleration for c in command], 3),
        }


VIEWER_TASKS: dict[str, type[ViewerTask]] = {
    cls.name: cls for cls in (UrbanPursuitTask, AttitudeTrackingTask, IoTCollectionTask)
}
"""CLI task name -> adapter; every name here is also a key of :data:`uavrl.TASKS`."""


def task_name(task: str) -> str:
    """The CLI name of ``task`` (a CLI name or a Gymnasium id); ``ValueError`` if unknown."""
    if task in VIEWER_TASKS:
        return task
    for name, env_id in TASKS.items():
        if env_id == task and name in VIEWER_TASKS:
            return name
    known = ", ".join(VIEWER_TASKS)
    raise ValueError(f"the viewer does not show task {task!r}; known: {known}")


def make_task(
    task: str, policy_spec: str | None, density: float = 80.0, **options: Any
) -> ViewerTask:
    """The adapter of ``task`` with its env and agent built from ``policy_spec``."""
    return VIEWER_TASKS[task_name(task)](policy_spec, density=density, **options)
