"""Resolve a policy spec (checkpoint path, ``shipped:NAME`` or a baseline name) to a Policy.

Every spec resolves to a :class:`ResolvedPolicy`: the ``Policy`` plus the task keyword
arguments it must be evaluated with (a checkpoint trained without rays needs
``sensing=False``), so protocols never pair a policy with the wrong observation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavrl.core.policy import Policy

SHIPPED_DIR = Path(__file__).resolve().parent.parent / "data" / "policies"
BASELINES = ("baseline", "potential-field")
IOT_BASELINES = ("planner", "baseline")


@dataclass
class ResolvedPolicy:
    policy: Policy
    label: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    source: str = ""


def shipped_names() -> list[str]:
    """Names addressable as ``shipped:NAME``."""
    if not SHIPPED_DIR.is_dir():
        return []
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / "config.json").is_file())


def checkpoint_location(spec: str, alternatives: str) -> tuple[Path, str]:
    """``(checkpoint directory, label)`` of ``shipped:NAME``, a checkpoint directory or a
    training run folder; ``alternatives`` ends the error message "policy ... is neither ..."
    with the forms the caller accepts. Raises ``ValueError`` when there is no such checkpoint."""
    if spec.startswith("shipped:"):
        name = spec.split(":", 1)[1]
        path = SHIPPED_DIR / name
        if not (path / "config.json").is_file():
            raise ValueError(
                f"no shipped policy {name!r}; available: {', '.join(shipped_names()) or 'none'}"
            )
        return path, name
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"policy {spec!r} is neither {alternatives}")
    if (path / "checkpoint" / "config.json").is_file():
        path = path / "checkpoint"  # a training run folder
    return path, (path.name if path.name != "checkpoint" else path.parent.name)


def resolve_policy(spec: str, task: str = "urban-pursuit", device: str = "cpu") -> ResolvedPolicy:
    """``spec`` -> policy. Raises ``ValueError`` with the allowed forms on a bad spec."""
    from uavrl.algos.checkpoint import load_checkpoint_metadata, load_policy

    if task not in ("urban-pursuit", "iot-collection"):
        raise ValueError(f"unknown task {task!r}; known: urban-pursuit, iot-collection")
    if task == "iot-collection" and spec in IOT_BASELINES:
        from uavrl.controllers.iot_planner import IoTPlannerPolicy

        return ResolvedPolicy(IoTPlannerPolicy(), "planner (TSP + greedy)", {}, "planner")
    if task == "urban-pursuit" and spec in BASELINES:
        from uavrl.controllers.potential_field import PotentialFieldPolicy
        from uavrl.tasks.urban_pursuit import UrbanPursuitConfig

        return ResolvedPolicy(
            PotentialFieldPolicy(UrbanPursuitConfig()), "potential field", {}, "baseline"
        )
    baselines = IOT_BASELINES if task == "iot-collection" else BASELINES
    path, label = checkpoint_location(
        spec,
        f"a checkpoint directory, shipped:NAME (available: {', '.join(shipped_names()) or 'none'})"
        f" nor one of {baselines}",
    )
    meta = load_checkpoint_metadata(path)
    env_kwargs = dict(meta.get("env_kwargs") or {})
    policy = load_policy(path, device=device)
    if task == "iot-collection":
        if meta.get("env_id") != "uavrl/IoTCollection-v0":
            raise ValueError(f"policy {spec!r} was trained on {meta.get('env_id')}, not IoT")
        env_kwargs.pop("layout", None)  # the protocol sets the layout
        if env_kwargs.pop("allocation_mode", "agent") == "greedy":
            from uavrl.controllers.iot_planner import GreedyAllocationPolicy
            from uavrl.tasks.iot_collection import config_from_kwargs

            policy = GreedyAllocationPolicy(policy, config_from_kwargs(None, env_kwargs))
        return ResolvedPolicy(policy, label, env_kwargs, str(path))
    if meta.get("env_id") not in (None, "uavrl/UrbanPursuit-v0"):
        raise ValueError(f"policy {spec!r} was trained on {meta.get('env_id')}, not urban pursuit")
    # Protocols set the density themselves.
    env_kwargs.pop("density", None)
    env_kwargs.pop("randomize_density", None)
    return ResolvedPolicy(policy, label, env_kwargs, str(path))
