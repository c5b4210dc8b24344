"""Play and replay sessions: the simulation side of the viewer, free of any networking.

A :class:`PlaySession` owns one task env (``num_envs=1``, built by the task's
:class:`~uavrl.viewer.tasks.ViewerTask`: urban pursuit, attitude tracking or IoT collection)
and a ``Policy``, and advances one agent step per :meth:`PlaySession.tick`, blending in the
human's keyboard command. A :class:`ReplaySession` walks the frames of a recording. The server
(``webserver.py``) calls ``tick`` at the task's viewer rate and broadcasts what it returns.

Human blending (see docs/viewer.md). The line's paper configures "the force exerted through
keyboard input ... to be 1.25 times the force with which the drone moves autonomously". With
normalised actions in [-1, 1] per axis the agent's full authority on an axis is 1, so the
human's held keys give a per-axis vector ``h`` in {-1, 0, 1}^n over the task's keyed axes
(urban pursuit: the NED velocity command; attitude tracking: elevator, aileron, rudder; IoT:
the path command along and across the velocity) and::

    command = clip(agent_action + HUMAN_AUTHORITY * h, -1, 1),   HUMAN_AUTHORITY = 1.25

On an axis the human pushes, the sum has the human's sign whatever the agent does (the agent
contributes at most 1 < 1.25), so the human always wins that axis; axes the human leaves alone
stay the agent's (it keeps, say, its altitude while the person steers sideways, or its
throttle and channel allocation). The first movement key latches control to the human (one
intervention starts); Esc (``release``) hands it back and ends the intervention; an episode's
end also ends it. In urban pursuit forward/back/left/right are in the drone's heading frame,
which is world north/east because the task holds yaw north.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from uavrl.core.hitl import HUMAN_AUTHORITY, blend
from uavrl.viewer.protocol import REPLAY_MESSAGES, MessageError, check_rate_hz, play_messages
from uavrl.viewer.tasks import UrbanPursuitTask, ViewerTask, make_task


class Control(enum.Enum):
    """Who commands the vehicle."""

    AGENT = "agent"
    HUMAN = "human"


def human_vector(held: list[str] | tuple[str, ...] | set[str]) -> np.ndarray:
    """Urban pursuit's human command in {-1, 0, 1}^3, NED, from held logical keys."""
    return UrbanPursuitTask.human_vector(held)


@dataclass
class Interventions:
    """Human takeovers in one episode: how many and for how long (simulated seconds)."""

    count: int = 0
    duration: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"count": self.count, "duration": round(self.duration, 4)}


class Stats:
    """Finished episodes and the count of each outcome (the task's outcomes and ``reset``)."""

    def __init__(self, outcomes: tuple[str, ...]) -> None:
        self.episodes = 0
        self.counts = {name: 0 for name in (*outcomes, "reset")}

    def add(self, outcome: str) -> None:
        self.episodes += 1
        self.counts[outcome] += 1

    def __getattr__(self, name: str) -> int:  # stats.success, stats.reset, ...
        counts = self.__dict__.get("counts", {})
        if name in counts:
            return counts[name]
        raise AttributeError(name)

    def as_dict(self) -> dict[str, int]:
        return {"episodes": self.episodes, **self.counts}


@dataclass
class InputTiming:
    """When the latest input message arrived and when a step first applied it."""

    seq: int = -1
    received_step: int = -1
    received_at: float = 0.0
    client_time_ms: float | None = None
    applied_seq: int = -1
    applied_step: int = -1
    applied_latency_ms: float | None = None
    """Client key event (its ``t``, epoch ms) to the step that applied it, same-host clocks."""
    log: list[dict[str, float]] = field(default_factory=list)


class PlaySession:
    """Live play: one env, one policy, the human's keys; one agent step per :meth:`tick`.

    Args:
        policy_spec: the agent, per task (see :mod:`uavrl.viewer.tasks`): urban pursuit a
            checkpoint path, ``shipped:NAME``, a baseline name or ``None``/``"none"``;
            attitude tracking ``pid``, a path or ``none``; IoT ``planner``, a path or ``none``.
        seed: seed of the first reset (later episodes follow the env's generator).
        task: CLI name (``urban-pursuit``, ``attitude-tracking``, ``iot-collection``) or
            Gymnasium id of the task.
        options: env kwargs of the task (urban pursuit ``density``, default 80 %; attitude
            ``change``; IoT ``layout``; ...).
    """

    message_types = "play"

    def __init__(
        self,
        policy_spec: str | None,
        seed: int | None = None,
        task: str = "urban-pursuit",
        options: dict[str, Any] | None = None,
    ):
        self.task: ViewerTask = make_task(task, policy_spec, **(options or {}))
        self.env = self.task.env
        self.policy, self.label = self.task.policy, self.task.label
        self.rate_hz = float(self.task.rate_hz)
        self.dt = float(self.task.dt)
        self.schema = play_messages(tuple(self.task.keys))
        self.global_step = 0
        self.episode = 0
        self.stats = Stats(self.task.outcomes)
        self.episode_log: list[dict[str, Any]] = []
        self.held: list[str] = []
        self.control = Control.AGENT
        self.paused = False
        self.input = InputTiming()
        self.last_outcome: str | None = None
        self.last_frame: dict[str, Any] | None = None
        self.recorder = None  # set by recording.Recorder
        self.on_episode = None  # optional callable(record) per finished episode
        self._reset_requested = False
        self._obs, _ = self.env.reset(seed=seed)
        self._start_episode()
        self.last_frame = self._neutral_frame()

    # ------------------------------------------------------------------ messages
    def hello(self) -> dict[str, Any]:
        return {
            "type": "hello",
            "mode": "play",
            "task": self.task.env_id,
            "policy": self.label,
            "rate_hz": self.rate_hz,
            "dt": self.dt,
            "human_authority": HUMAN_AUTHORITY,
            "keys": list(self.task.keys),
            **self.task.hello(),
        }

    def greeting(self) -> list[dict[str, Any]]:
        """Messages a newly connected client gets: hello, the scene, the latest frame."""
        return [self.hello(), self.scene_message(), self.decorate(self.last_frame)]

    def scene_message(self) -> dict[str, Any]:
        return {"type": "scene", "episode": self.episode, "scene": self._scene}

    def handle(self, message: dict[str, Any], now: float | None = None) -> list[dict[str, Any]]:
        """Apply one validated client message; return replies for that client."""
        kind = message["type"]
        if kind == "input":
            self.set_input(message["held"], message.get("seq"), message.get("t"), now)
        elif kind == "pause":
            self.paused = message.get("paused", not self.paused)
        elif kind == "reset":
            self._reset_requested = True
        elif kind == "release":
            self.release()
        elif kind == "ping":
            return [{"type": "pong", "t": message.get("t"), "server_time": time.time()}]
        else:  # pragma: no cover - the schema forbids it
            raise MessageError("unknown_type", kind)
        return []

    # ------------------------------------------------------------------ human input
    def set_input(self, held, seq=None, client_time_ms=None, now: float | None = None) -> None:
        """Set the held movement keys (the task's logical names); applied by the next step."""
        unknown = sorted(set(held) - set(self.task.keys))
        if unknown:
            raise MessageError(
                "bad_field", f"unknown key(s) {unknown} for {self.task.name}; known: "
                f"{list(self.task.keys)}"
            )  # fmt: skip
        self.held = sorted(set(held))
        t = self.input
        t.seq = t.seq + 1 if seq is None else int(seq)
        t.received_step = self.global_step
        t.received_at = time.time() if now is None else now
        t.client_time_ms = client_time_ms

    def clear_input(self) -> None:
        self.held = []

    def release(self) -> None:
        """Esc: hand control back to the agent (ends the current intervention)."""
        self.held = []
        self.control = Control.AGENT

    # ------------------------------------------------------------------ stepping
    def tick(self) -> list[dict[str, Any]]:
        """One agent step (unless paused); returns the messages to broadcast."""
        out: list[dict[str, Any]] = []
        if self._reset_requested:
            self._reset_requested = False
            out += self._end_episode("reset", None)
            self._obs, _ = self.env.reset()
            self._start_episode()
            out.append(self.scene_message())
            self.last_frame = self._neutral_frame()
            out.append(self.decorate(self.last_frame))
            return out
        if self.paused:
            return [self.decorate(self.last_frame)]
        with torch.no_grad():
            action, self._policy_state = self.policy.act(self._obs, self._policy_state)
        agent = self.task.split_action(action)
        if self.held and self.control is Control.AGENT:
            self.control = Control.HUMAN
            self.interventions.count += 1
        human = self.task.human_vector(self.held) if self.control is Control.HUMAN else None
        command = blend(agent, human) if human is not None else agent
        self._applied_input()
        self._obs, _, _, _, info = self.env.step(self.task.join_action(command, action))
        self.global_step += 1
        if self.control is Control.HUMAN:
            self.interventions.duration += self.dt
        if info.get("_episode") is not None and bool(info["_episode"][0]):
            episode = info["episode"]
            out += self._end_episode(self.task.outcome(episode), episode)
            # The env already reset itself (same-step autoreset): obs is the new episode's.
            self._start_episode()
            out.append(self.scene_message())
        self.last_frame = self._frame(command, agent, human, info)
        out.append(self.decorate(self.last_frame))
        return out

    def _applied_input(self) -> None:
        t = self.input
        if t.seq != t.applied_seq:
            t.applied_seq = t.seq
            t.applied_step = self.global_step + 1
            now = time.time()
            entry = {
                "seq": t.seq,
                "steps": t.applied_step - t.received_step,
                "receive_to_apply_ms": 1000.0 * (now - t.received_at),
            }
            if t.client_time_ms is not None:
                entry["client_to_apply_ms"] = now * 1000.0 - t.client_time_ms
                t.applied_latency_ms = round(entry["client_to_apply_ms"], 2)
            t.log.append(entry)
            del t.log[:-1000]

    def _start_episode(self) -> None:
        self.episode += 1
        self.interventions = Interventions()
        self.control = Control.AGENT
        self.held = []
        self._policy_state = self.policy.initial_state(1)
        self._scene = self.task.scene()
        if self.recorder is not None:
            self.recorder.scene(self.episode, self._scene)

    def _end_episode(self, outcome: str, episode: dict[str, torch.Tensor] | None):
        self.stats.add(outcome)
        self.last_outcome = outcome
        record: dict[str, Any] = {
            "episode": self.episode,
            "outcome": outcome,
            "interventions": self.interventions.as_dict(),
        }
        if episode is not None:
            record.update(self.task.record(episode))
        else:
            record["length"] = int(self.env.episode_length[0])
        self.episode_log.append(record)
        if self.recorder is not None:
            self.recorder.episode(record)
        if self.on_episode is not None:
            self.on_episode(record)
        return [{"type": "episode", "record": record}]

    def _neutral_frame(self) -> dict[str, Any]:
        neutral = self.task.neutral()
        return self._frame(neutral, neutral, None, None)

    def _frame(self, command, agent, human, info) -> dict[str, Any]:
        step = int(self.env.episode_length[0])
        human = human if human is not None else np.zeros(self.task.human_axes)
        frame = {
            "type": "frame",
            "episode": self.episode,
            "step": step,
            "time": round(step * self.dt, 4),
            **self.task.frame_fields(command, info),
            "command": _round([float(c) for c in command]),
            "agent_action": _round([float(c) for c in agent]),
            "human_input": [int(v) for v in human],
            "control": self.control.value,
            "interventions": self.interventions.as_dict(),
            "stats": self.stats.as_dict(),
            "outcome": self.last_outcome,
        }
        if self.recorder is not None:
            self.recorder.frame(frame)
        return frame

    def decorate(self, frame: dict[str, Any]) -> dict[str, Any]:
        """Add the live-only fields (not recorded) to a frame."""
        return {
            **frame,
            "paused": self.paused,
            "keys": self.held,
            "input_seq": self.input.applied_seq,
            "input_latency_ms": self.input.applied_latency_ms,
            "server_time": round(time.time(), 4),
        }


def _round(values: list[float], digits: int = 4) -> list[float | None]:
    return [round(v, digits) if np.isfinite(v) else None for v in values]


class ReplaySession:
    """Replay of a recording: play, pause and seek over its frames at the agent rate."""

    message_types = "replay"

    def __init__(self, recording) -> None:
        if not recording.frames:
            raise ValueError("the recording holds no frames")
        self.recording = recording
        header = recording.header
        rate = header.get("rate_hz", header.get("agent_hz", 30.0))
        self.rate_hz = check_rate_hz(rate, "the recording's rate_hz")
        self.schema = REPLAY_MESSAGES
        self.index = 0
        self.playing = True
        self._sent_episode: int | None = None

    @property
    def length(self) -> int:
        return len(self.recording.frames)

    def hello(self) -> dict[str, Any]:
        header = self.recording.header
        hello = {k: v for k, v in header.items() if k not in ("format", "version")}
        return {**hello, "type": "hello", "mode": "replay", "length": self.length}

    def greeting(self) -> list[dict[str, Any]]:
        return [self.hello(), *self._current(force_scene=True)]

    def handle(self, message: dict[str, Any], now: float | None = None) -> list[dict[str, Any]]:
        kind = message["type"]
        if kind == "play":
            if self.index >= self.length - 1:
                self.index = 0
            self.playing = True
        elif kind == "pause":
            self.playing = not message.get("paused", self.playing)
        elif kind == "seek":
            index = message["index"]
            if index >= self.length:
                raise MessageError("bad_field", f"index {index} outside [0, {self.length - 1}]")
            self.index = index
            self._seeked = True
        elif kind == "ping":
            return [{"type": "pong", "t": message.get("t"), "server_time": time.time()}]
        return []

    def tick(self) -> list[dict[str, Any]]:
        if getattr(self, "_seeked", False):
            self._seeked = False
            return self._current()
        if self.playing:
            if self.index < self.length - 1:
                self.index += 1
            else:
                self.playing = False
        return self._current()

    def _current(self, force_scene: bool = False) -> list[dict[str, Any]]:
        frame = self.recording.frames[self.index]
        out = []
        if force_scene or frame["episode"] != self._sent_episode:
            self._sent_episode = frame["episode"]
            scene = self.recording.scenes[frame["episode"]]
            out.append({"type": "scene", "episode": frame["episode"], "scene": scene})
        replay = {"index": self.index, "length": self.length, "playing": self.playing}
        out.append({**frame, "type": "frame", "replay": replay, "paused": not self.playing})
        return out
