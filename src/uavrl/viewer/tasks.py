"""The viewer's per-task adapters: which env, which policies, which keys, what the page shows.

What a task shows lives here, not in the task: each :class:`ViewerTask` reads its env's public
tensors and attributes and serialises them (the scene protocol):

* :meth:`ViewerTask.scene_of` ``(env, row) -> dict``: what stays fixed during an episode,
  JSON-able plain Python, with ``"task"`` (the Gymnasium id) so the page knows how to draw it;
  sent when an episode starts;
* :meth:`ViewerTask.state_of` ``(env, row) -> dict``: the per-step state, unrounded (a few
  ``.tolist()`` calls), which :meth:`ViewerTask.frame_fields` rounds and completes with
  derived values into the task's part of the wire's ``frame`` message, sent every step.

Besides, an adapter builds the env and the agent from a policy spec, names the logical keys of
a human takeover and how they enter the action (``blend``: ``clip(agent + 1.25 h, -1, 1)`` on
the keyed axes), and turns an episode's metrics into the wire's ``episode`` record.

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
``runway-landing``     autoland, PATH,         as attitude tracking (elevator, aileron,
                       shipped:NAME, none      rudder); the throttle stays the agent's
                       (zero action: the trim)
=====================  ======================  ==========================================

(Beard & McLain signs: positive elevator pitches nose down, positive rudder yaws left, so
"pitch up" is a negative elevator and "yaw right" a negative rudder.) See docs/viewer.md.
"""

from __future__ import annotations

import base64
import dataclasses
import math
from typing import Any

import numpy as np
import torch

from uavrl.physics.fixed_wing import air_data
from uavrl.physics.rotations import quat_to_euler, quat_to_rotation_matrix
from uavrl.tasks.registry import all_tasks, get_task
from uavrl.tasks.runway_landing import wrap_angle
from uavrl.tasks.urban_pursuit import MAX_CORRIDOR_BUILDINGS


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
        return get_task(self.name).env_id

    @classmethod
    def scene_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """The ``scene`` of sub-env ``row`` of the task's ``env`` (meant right after its reset):
        plain Python with ``"task"``; see docs/viewer_protocol.md for each task's fields."""
        raise NotImplementedError

    @classmethod
    def state_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """The per-step state of sub-env ``row`` of ``env``, plain Python, unrounded."""
        raise NotImplementedError

    def scene(self) -> dict[str, Any]:
        """The scene of the adapter's env (row 0), as the ``scene`` message carries it."""
        return self.scene_of(self.env, 0)

    def _build(self, policy_spec: str | None, options: dict[str, Any]) -> None:
        """Set ``policy``, ``label`` and ``env`` (one sub-env) from ``policy_spec``: ``None``
        or ``"none"`` (:meth:`none_policy`), else anything
        :func:`uavrl.eval.policies.resolve_policy` resolves for the task (its baselines, built
        for ``options``; ``shipped:NAME``; a checkpoint), flown with the env kwargs it was
        trained with updated by ``options``, and wrapped as the policy observes it (a
        Saute-trained checkpoint's budget state, ``ResolvedPolicy.wrap_env``)."""
        spec = get_task(self.name)
        env_kwargs: dict[str, Any] = {}
        wrap_env = None
        if policy_spec not in (None, "none"):
            from uavrl.eval.policies import resolve_policy

            resolved = resolve_policy(policy_spec, self.name, env_kwargs=options)
            self.policy, self.label = resolved.policy, resolved.label
            env_kwargs = dict(resolved.env_kwargs)
            wrap_env = resolved.wrap_env
        self.env = spec.make_env(num_envs=1, **{**env_kwargs, **options})
        if wrap_env is not None:
            self.env = wrap_env(self.env)
        if policy_spec in (None, "none"):
            self.policy, self.label = self.none_policy()

    def none_policy(self) -> tuple[Any, str]:
        """``(policy, label)`` flown for ``--policy none`` (after ``env`` exists)."""
        return ZeroPolicy(self.human_axes), "none (zero action)"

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
        """The task's part of a ``frame`` message: :meth:`state_of` row 0, rounded, plus derived
        values (``command``: the blended action applied; ``info``: that step's, or ``None``
        before an episode's first step)."""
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

    def __init__(self, policy_spec: str | None, **options: Any) -> None:
        options.setdefault("density", 80.0)
        self._build(policy_spec, options)
        self.density = float(self.env.config.density)
        self.rate_hz = float(self.env.config.agent_hz)
        self.dt = 1.0 / self.rate_hz

    def none_policy(self) -> tuple[Any, str]:
        return ZeroPolicy(3), "none (hover)"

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

    @classmethod
    def scene_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``arena_half_size``, ``ceiling`` (m) and the active ``buildings`` as NED boxes
        ``{min, max, corridor}`` (m; the first ``MAX_CORRIDOR_BUILDINGS`` box slots are the
        corridor's, between drone and target)."""
        active = env.box_active[row]
        boxes = zip(env.box_min[row], env.box_max[row], strict=True)
        return {
            "task": get_task(cls.name).env_id,
            "arena_half_size": env.config.arena_half_size,
            "ceiling": env.config.ceiling,
            "buildings": [
                {
                    "min": lo.tolist(),
                    "max": hi.tolist(),
                    "corridor": bool(i < MAX_CORRIDOR_BUILDINGS),
                }
                for i, (lo, hi) in enumerate(boxes)
                if bool(active[i])
            ],
        }

    @classmethod
    def state_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """Drone ``drone_position`` (NED m), ``drone_quaternion`` (body FRD to NED, w x y z),
        ``drone_velocity`` (NED m/s), ``target_position`` (NED m), per ray ``ray_distance``
        (m) and ``ray_kind`` (:class:`uavrl.sensors.raycast.HitKind` values)."""
        return {
            "drone_position": env.quad.position[row].tolist(),
            "drone_quaternion": env.quad.quaternion[row].tolist(),
            "drone_velocity": env.quad.velocity[row].tolist(),
            "target_position": env.target_position[row].tolist(),
            "ray_distance": env.ray_distance[row].tolist(),
            "ray_kind": env.ray_kind[row].tolist(),
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        state = self.state_of(self.env, 0)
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

    def __init__(self, policy_spec: str | None, **options: Any) -> None:
        self._build(policy_spec, options)
        self.rate_hz = float(self.env.config.agent_hz)
        self.dt = 1.0 / self.rate_hz

    def none_policy(self) -> tuple[Any, str]:
        return ZeroPolicy(4), "none (neutral controls)"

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

    @classmethod
    def scene_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``aircraft``, its ``span`` and ``chord`` (m); ``change`` (this episode's preset);
        ``agent_hz``, ``episode_time`` (s); ``start_position`` (NED m), ``start_altitude`` (m),
        ``airspeed_reference`` (m/s); ``schedule``: the step commands as ``times`` (s since
        reset: 0 and the two incentives) with the ``pitch`` and ``yaw`` commands (rad) from each
        time on (:meth:`~uavrl.tasks.attitude_tracking.AttitudeTrackingEnv.commands` there),
        and ``step_amplitudes`` ``[incentive][channel]`` (rad, channel 0 pitch, 1 yaw);
        ``limits``: the safety envelope (``roll``, ``pitch``, ``alpha`` in deg,
        ``load_factor`` [min, max] g, ``altitude_floor`` m) and the loss-of-control bounds
        (``roll_terminate``, ``pitch_terminate``, deg); ``actuator_limits``: [lo, hi] of
        elevator, aileron, rudder (rad) and throttle. Meant right after the row's reset
        (``start_position`` is where the aircraft is then)."""
        cfg, p = env.config, env.params
        indices = (0, env.step_index_1, env.step_index_2)
        pitch, yaw = [], []
        for k in indices:
            time_index = torch.full((env.num_envs,), k, dtype=torch.int64, device=env.device)
            pc, yc = env.commands(time_index)
            pitch.append(float(pc[row]))
            yaw.append(float(yc[row]))
        return {
            "task": get_task(cls.name).env_id,
            "aircraft": cfg.aircraft,
            "span": p.span,
            "chord": p.chord,
            "change": env.episode_change(row).value,
            "agent_hz": cfg.agent_hz,
            "episode_time": cfg.episode_time,
            "start_position": env.fw.position[row].tolist(),
            "start_altitude": float(env.h_0[row]),
            "airspeed_reference": float(env.v_ref[row]),
            "schedule": {
                "times": [float(k) * env.agent_dt for k in indices],
                "pitch": pitch,
                "yaw": yaw,
            },
            "step_amplitudes": env.step_amplitudes[row].tolist(),
            "limits": {
                "roll": cfg.roll_limit_deg,
                "pitch": cfg.pitch_limit_deg,
                "alpha": cfg.alpha_limit_deg,
                "load_factor": [cfg.load_factor_min, cfg.load_factor_max],
                "altitude_floor": cfg.altitude_floor,
                "roll_terminate": cfg.roll_terminate_deg,
                "pitch_terminate": cfg.pitch_terminate_deg,
            },
            "actuator_limits": [list(lim) for lim in p.actuator_limits],
        }

    @classmethod
    def state_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``position`` (NED m), ``quaternion`` (FRD to NED, w x y z), ``velocity_body`` (FRD
        m/s, ground-relative), ``airspeed`` (m/s), ``alpha``, ``beta``, ``attitude`` (roll,
        pitch, yaw; rad), ``pitch_command`` and ``yaw_command`` (the references now, rad),
        ``altitude`` (m), ``actuator_command`` (what the last action commanded: elevator,
        aileron, rudder rad, throttle) and ``actuators`` (where the actuators are), ``wind``
        (NED m/s), ``change`` (this episode's preset)."""
        fw = env.fw
        pc, yc = env.commands()
        one = slice(row, row + 1)
        roll, pitch, yaw = quat_to_euler(fw.quaternion[one])
        va, alpha, beta = air_data(fw.index(one), env.wind[one])
        command = env.action_to_command(env.last_action[row])
        scalars = torch.stack(
            [va[0], alpha[0], beta[0], roll[0], pitch[0], yaw[0], pc[row], yc[row]]
        ).tolist()
        return {
            "position": fw.position[row].tolist(),
            "quaternion": fw.quaternion[row].tolist(),
            "velocity_body": fw.velocity[row].tolist(),
            "airspeed": scalars[0],
            "alpha": scalars[1],
            "beta": scalars[2],
            "attitude": scalars[3:6],
            "pitch_command": scalars[6],
            "yaw_command": scalars[7],
            "altitude": -float(fw.position[row, 2]),
            "actuator_command": command.tolist(),
            "actuators": fw.actuators[row].tolist(),
            "wind": env.wind[row].tolist(),
            "change": env.episode_change(row).value,
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        state = self.state_of(self.env, 0)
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

    def __init__(self, policy_spec: str | None, **options: Any) -> None:
        self._build(policy_spec, options)
        self.rate_hz = IOT_STEPS_PER_SECOND
        self.dt = float(self.env.config.agent_dt)

    def none_policy(self) -> tuple[Any, str]:
        from uavrl.controllers.iot_planner import GreedyAllocationPolicy

        policy = GreedyAllocationPolicy(ZeroPolicy(2), self.env.config)
        return policy, "none (straight on, greedy allocation)"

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

    @classmethod
    def scene_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``region_size``, ``altitude`` (m), ``start`` and ``destination`` (north, east m),
        ``destination_radius``, ``max_link_distance`` (m), ``layout`` (this episode's),
        ``devices`` (NED m) and their ``data_bits`` at the start."""
        cfg = env.config
        return {
            "task": get_task(cls.name).env_id,
            "region_size": cfg.region_size,
            "altitude": cfg.altitude,
            "start": list(cfg.start),
            "destination": list(cfg.destination),
            "destination_radius": cfg.destination_radius,
            "max_link_distance": cfg.max_link_distance,
            # a given scene (reset option) has no layout name
            "layout": getattr(env.episode_layout(row), "value", "scene"),
            "devices": env.device_position[row].tolist(),
            "data_bits": env.initial_data[row].tolist(),
        }

    @classmethod
    def state_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``uav_position`` (NED m), ``uav_velocity`` (north, east m/s), ``energy_j`` (J
        left), ``remaining_bits`` per device and ``allocation`` (device per channel, -1
        idle)."""
        return {
            "uav_position": env.state.position[row].tolist(),
            "uav_velocity": env.state.velocity[row].tolist(),
            "energy_j": float(env.state.energy[row]),
            "remaining_bits": env.remaining_data[row].tolist(),
            "allocation": env.allocation[row].tolist(),
        }

    def frame_fields(self, command, info) -> dict[str, Any]:
        env = self.env
        state = self.state_of(env, 0)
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


# ---------------------------------------------------------------------- runway landing
class _ZeroAction:
    """The landing task's ``none`` policy: the zero action for any observation (frames, a
    ``Dict`` of frames and proprio, or the state vector)."""

    def initial_state(self, num_envs: int) -> None:
        return None

    def act(self, obs: Any, state: Any) -> tuple[torch.Tensor, Any]:
        ref = obs["image"] if isinstance(obs, dict) else obs
        return torch.zeros(ref.shape[0], 4, device=ref.device), state


class RunwayLandingTask(ViewerTask):
    """``uavrl/RunwayLanding-v0``: the fixed-wing lands on the runway from its camera images.

    Policies: ``autoland`` (:class:`uavrl.controllers.autoland.AutolandPolicy`, on the true
    state: ``observation="state"``), ``none`` (the zero action: the trimmed glide with the
    task's default ``action_mode="trim"``, surfaces neutral and half throttle with
    ``"absolute"``; the env observes images) or a checkpoint trained on the task (PATH or
    ``shipped:NAME``, flown with the env kwargs it was trained with). Options: ``case`` (1, 2,
    3, random) and any other field of
    :class:`~uavrl.tasks.runway_landing.RunwayLandingConfig`.

    The frame carries the onboard camera's image (``camera``: base64 of the ``H x W`` uint8
    grey frame, row 0 at the top): the env's newest frame when it observes images, else the
    frame :func:`uavrl.sensors.camera.render` draws for the pose (noise-free), so that a
    state-based policy such as the autoland shows the same inset.
    """

    name = "runway-landing"
    keys = {
        "pitch_up": (0, -1.0),  # positive elevator pitches nose down
        "pitch_down": (0, 1.0),
        "roll_right": (1, 1.0),
        "roll_left": (1, -1.0),
        "yaw_left": (2, 1.0),  # positive rudder yaws left
        "yaw_right": (2, -1.0),
    }
    human_axes = 4  # elevator, aileron, rudder, throttle (never keyed)
    outcomes = ("success", "crash", "loss_of_control", "left_approach", "timeout")
    record_metrics = (
        "success",
        "case",
        "lateral_error_m",
        "sink_rate_mps",
        "heading_error_deg",
        "distance_past_threshold_m",
        "touchdown_roll_deg",
        "touchdown_pitch_deg",
        "envelope_violations",
    )

    def __init__(self, policy_spec: str | None, **options: Any) -> None:
        self._build(policy_spec, options)
        self.rate_hz = float(self.env.config.agent_hz)
        self.dt = 1.0 / self.rate_hz
        self.last_touchdown: dict[str, Any] | None = None

    def none_policy(self) -> tuple[Any, str]:
        mode = getattr(self.env.config, "action_mode", None)
        trim = getattr(mode, "value", mode) == "trim"
        return _ZeroAction(), "none (zero action: the trim)" if trim else "none (neutral controls)"

    def neutral(self) -> np.ndarray:
        return self.env.prev_action[0].cpu().numpy().astype(np.float32)

    def hello(self) -> dict[str, Any]:
        cfg = self.env.config
        return {
            "agent_hz": cfg.agent_hz,
            "aircraft": cfg.aircraft,
            "case": cfg.case.value,
            "observation": cfg.observation.value,
            "max_time": cfg.max_time,
            "camera_size": [cfg.camera_height, cfg.camera_width],
        }

    @classmethod
    def scene_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``aircraft``, ``span``, ``chord`` (m); ``case`` (this episode's start case, 1-3)
        and ``case_setting`` (the env's: 1, 2, 3 or random); ``agent_hz``, ``max_time`` (s);
        ``runway``: ``threshold`` (north, east m), ``heading`` (rad from north), ``length``,
        ``width`` (m) and ``markings`` (the camera world's layout, m: ``edge_line_width``,
        ``centreline_width``, ``dash_length``, ``dash_gap``, ``dash_start``, ``bar_width``,
        ``bar_length``, ``bar_start``, ``bar_margin``, ``tdz_length``, ``tdz_spacing``,
        ``tdz_start``, ``aim_start``, ``aim_length``, ``aim_offset``, ``aim_width``; mirrored
        at the far end); ``glide_slope`` (rad), ``aim_distance`` (m past the threshold);
        ``start_position`` (NED m), ``start_runway`` (x_r along, y_r right of the centreline,
        m), ``start_heading_error`` (rad); ``gear_depth`` (m); ``camera``: ``width``,
        ``height`` (px), ``hfov``, ``tilt`` (rad), ``mount_position`` (body FRD m);
        ``limits``: success at touchdown (``lateral`` m, ``heading`` deg, ``sink`` m/s,
        ``roll`` deg, ``pitch`` [min, max] deg) and the approach (``max_lateral``,
        ``max_height``, ``max_behind`` m); ``actuator_limits`` ([lo, hi] of elevator,
        aileron, rudder rad and throttle). Meant right after the row's reset."""
        cfg, p, world, cam, fw = env.config, env.params, env.world, env.camera, env.fw
        one = slice(row, row + 1)
        x_r, y_r = env.runway_coordinates(fw.position[one])[0].tolist()
        _, _, yaw = quat_to_euler(fw.quaternion[one])
        heading_error = math.remainder(float(yaw[0]) - env.runway_heading, 2.0 * math.pi)
        layout = {
            f.name: getattr(world, f.name)
            for f in dataclasses.fields(world)
            if f.name not in ("threshold", "heading", "length", "width", "markings")
        }
        return {
            "task": get_task(cls.name).env_id,
            "aircraft": cfg.aircraft,
            "span": p.span,
            "chord": p.chord,
            "case": int(env.row_case[row]),
            "case_setting": env.case.value,
            "agent_hz": cfg.agent_hz,
            "max_time": cfg.max_time,
            "runway": {
                "threshold": list(world.threshold),
                "heading": world.heading,
                "length": world.length,
                "width": world.width,
                "markings": layout if world.markings else None,
            },
            "glide_slope": env.gamma_gs,
            "aim_distance": cfg.aim_distance,
            "start_position": fw.position[row].tolist(),
            "start_runway": [x_r, y_r],
            "start_heading_error": heading_error,
            "gear_depth": cfg.gear_depth,
            "camera": {
                "width": cam.width,
                "height": cam.height,
                "hfov": cam.hfov,
                "tilt": cam.tilt,
                "mount_position": list(cam.mount_position),
            },
            "limits": {
                "lateral": cfg.lateral_limit,
                "heading": cfg.heading_limit_deg,
                "sink": cfg.sink_limit,
                "roll": cfg.roll_limit_deg,
                "pitch": [cfg.pitch_min_deg, cfg.pitch_max_deg],
                "max_lateral": cfg.max_lateral,
                "max_height": cfg.max_height,
                "max_behind": cfg.max_behind,
            },
            "actuator_limits": [list(lim) for lim in p.actuator_limits],
        }

    @staticmethod
    def camera_frame(env: Any, row: int = 0) -> torch.Tensor:
        """``(H, W)`` uint8, the onboard camera's image of sub-env ``row`` now (row 0 at the
        top): the env's newest frame when it renders (image observations), else
        :func:`uavrl.sensors.camera.render` of the pose with the env's camera and world
        (without sensor noise or jitter: they need the env's generator). RGB frames become
        grey (the channels' mean)."""
        if env.frames is not None:
            frame = env.frames.frames[row, -1]
        else:
            from uavrl.sensors.camera import render

            camera = env.camera
            if camera.random:
                camera = dataclasses.replace(
                    camera, noise_std=0.0, brightness_jitter=0.0, contrast_jitter=0.0
                )
            one = slice(row, row + 1)
            frame = render(env.fw.position[one], env.fw.quaternion[one], camera, env.world)[0]
        if frame.dim() == 3:  # (3, H, W) RGB
            frame = (frame.float().mean(0) + 0.5).to(torch.uint8)
        return frame

    @classmethod
    def encode_frame(cls, frame: torch.Tensor) -> str:
        """An ``(H, W)`` uint8 frame as the wire's ``camera`` string: base64 of its bytes, row
        by row from the top (``H x W`` bytes; the page decodes it into a canvas)."""
        data = frame.detach().to("cpu", torch.uint8).contiguous().numpy().tobytes()
        return base64.b64encode(data).decode("ascii")

    @staticmethod
    def decode_frame(text: str, height: int, width: int) -> np.ndarray:
        """Inverse of :meth:`encode_frame`: ``(height, width)`` uint8."""
        return np.frombuffer(base64.b64decode(text), dtype=np.uint8).reshape(height, width)

    @classmethod
    def state_of(cls, env: Any, row: int = 0) -> dict[str, Any]:
        """``position`` (NED m), ``quaternion`` (FRD to NED, w x y z), ``velocity`` (ground
        velocity, NED m/s), ``airspeed`` (m/s), ``alpha``, ``beta``, ``attitude`` (roll, pitch,
        yaw; rad), ``heading_error`` (yaw - runway heading, wrapped, rad), ``runway_position``
        (x_r along the runway from the threshold, y_r right of the centreline, m),
        ``gear_height`` (m above the ground), ``glide_deviation`` (gear height - glide-path
        height at x_r, m; + above), ``sink_rate`` (down velocity, m/s), ``actuator_command``
        (what the last action commanded: elevator, aileron, rudder rad, throttle),
        ``actuators`` (where they are), ``wind`` (NED m/s), ``case`` (this episode's start
        case) and ``camera`` (:meth:`encode_frame` of :meth:`camera_frame`)."""
        fw = env.fw
        one = slice(row, row + 1)
        rot = quat_to_rotation_matrix(fw.quaternion[one])
        v_ned = torch.einsum("nij,nj->ni", rot, fw.velocity[one])[0]
        roll, pitch, yaw = quat_to_euler(fw.quaternion[one])
        va, alpha, beta = air_data(fw.index(one), env.wind[one], rot)
        xy = env.runway_coordinates(fw.position[one])[0]
        gear = env.gear_height()[row]
        glide = gear - env.glide_height(xy[0])
        heading_error = wrap_angle(yaw[0] - env.runway_heading)
        scalars = torch.stack(
            [va[0], alpha[0], beta[0], roll[0], pitch[0], yaw[0], heading_error, gear, glide,
             v_ned[2]]
        ).tolist()  # fmt: skip
        return {
            "position": fw.position[row].tolist(),
            "quaternion": fw.quaternion[row].tolist(),
            "velocity": v_ned.tolist(),
            "airspeed": scalars[0],
            "alpha": scalars[1],
            "beta": scalars[2],
            "attitude": scalars[3:6],
            "heading_error": scalars[6],
            "runway_position": xy.tolist(),
            "gear_height": scalars[7],
            "glide_deviation": scalars[8],
            "sink_rate": scalars[9],
            "actuator_command": env.action_to_command(env.prev_action[row]).tolist(),
            "actuators": fw.actuators[row].tolist(),
            "wind": env.wind[row].tolist(),
            "case": int(env.row_case[row]),
            "camera": cls.encode_frame(cls.camera_frame(env, row)),
        }

    def _touchdown(self, info: dict[str, Any]) -> dict[str, Any] | None:
        """The touchdown of the episode that ended in this step (``info``), or ``None``."""
        episode = info["episode"]
        if float(episode["touchdown"][0]) < 0.5:
            return None
        lateral = float(episode["lateral_error_m"][0])
        side = 1.0 if float(info["final_state"][0, 1]) >= 0.0 else -1.0  # y_r / 100 m
        return {
            "success": bool(float(episode["success"][0]) > 0.5),
            "x": round(float(episode["distance_past_threshold_m"][0]), 3),
            "y": round(side * lateral, 3),
            "lateral_error": round(lateral, 3),
            "sink_rate": round(float(episode["sink_rate_mps"][0]), 3),
            "heading_error_deg": round(float(episode["heading_error_deg"][0]), 3),
        }

    def record(self, episode: dict[str, torch.Tensor]) -> dict[str, Any]:
        record = super().record(episode)
        record["success"] = bool(record["success"])
        record["case"] = int(record["case"])
        return record

    def frame_fields(self, command, info) -> dict[str, Any]:
        if info is not None and info.get("_episode") is not None and bool(info["_episode"][0]):
            self.last_touchdown = self._touchdown(info)
        state = self.state_of(self.env, 0)
        cost = float(info["cost"][0]) if info is not None else 0.0
        return {
            "position": _r(state["position"]),
            "quaternion": _r(state["quaternion"], 5),
            "velocity": _r(state["velocity"]),
            "airspeed": _r(state["airspeed"]),
            "alpha": _r(state["alpha"], 5),
            "beta": _r(state["beta"], 5),
            "attitude": _r(state["attitude"], 5),
            "heading_error": _r(state["heading_error"], 5),
            "runway_position": _r(state["runway_position"]),
            "gear_height": _r(state["gear_height"]),
            "glide_deviation": _r(state["glide_deviation"]),
            "sink_rate": _r(state["sink_rate"]),
            "actuator_command": _r(state["actuator_command"], 4),
            "actuators": _r(state["actuators"], 4),
            "wind": _r(state["wind"]),
            "case": state["case"],
            "camera": state["camera"],
            "violation": cost > 0.0,
            "violations": int(self.env.violations[0]),
            "last_touchdown": self.last_touchdown,
        }


def viewer_task_names() -> list[str]:
    """CLI names of the tasks the viewer shows (those whose ``TaskSpec.viewer`` is set)."""
    return [task.name for task in all_tasks() if task.viewer]


def task_name(task: str) -> str:
    """The CLI name of ``task`` (a CLI name, an alias or a Gymnasium id of a task the viewer
    shows); ``ValueError`` if unknown."""
    try:
        spec = get_task(task) if isinstance(task, str) else None
    except ValueError:
        spec = None
    if spec is None or spec.viewer is None:
        known = ", ".join(viewer_task_names())
        raise ValueError(f"the viewer does not show task {task!r}; known: {known}")
    return spec.name


def task_adapter(task: str) -> type[ViewerTask]:
    """The adapter class of ``task`` (named by its ``TaskSpec.viewer``)."""
    return get_task(task_name(task)).viewer_adapter()


def make_task(task: str, policy_spec: str | None, **options: Any) -> ViewerTask:
    """The adapter of ``task`` with its env and agent built from ``policy_spec``; ``options``
    are env kwargs of the task (urban pursuit ``density``, attitude ``change``, IoT
    ``layout``, ...)."""
    return task_adapter(task)(policy_spec, **options)
