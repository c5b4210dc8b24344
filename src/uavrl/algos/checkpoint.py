"""Checkpoints: a directory with weights, config and (optionally) the state to resume training.

Layout of a checkpoint directory::

    model.safetensors   every module's weights and buffers (incl. the observation normaliser),
                        flat keys "<module>.<param>", e.g. "actor.0.weight", "obs_norm.mean"
    config.json         {"format_version": 1, "algo", "config", "env_id", "env_kwargs",
                         "obs_dim", "act_dim", "step", "uavrl_version"}
    train_state.pt      optimiser states, step, RNG states, noise state and (only when the
                        config asks for it, ``save_buffer``) the replay buffer; only needed to
                        resume training, loaded with ``torch.load(weights_only=True)``

Writes are atomic at directory level: everything is written into a temporary sibling directory,
which is renamed into place only when complete. An existing checkpoint is first renamed aside
and deleted after the new one is in place, so at every instant either the old or the new
complete checkpoint exists (between the two renames, only under the ``.<name>.old-*`` name;
:func:`save_checkpoint` never leaves half-written files under the checkpoint's name).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any
from unittest import mock

import safetensors
import safetensors.torch
import torch
from torch import nn

from uavrl.algos.policies import ActorPolicy
from uavrl.core.config import config_from_dict, config_to_dict

FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
TRAIN_STATE_FILE = "train_state.pt"


class CheckpointError(ValueError):
    """A checkpoint exists but cannot be used (corrupt file, wrong format, mismatched weights)."""


class MissingCheckpointError(CheckpointError, FileNotFoundError):
    """No checkpoint (or one of its files) where one was named: a ``FileNotFoundError`` that
    is also a ``ValueError``, so the CLI reports it as a bad argument (exit status 2)."""


def uavrl_version() -> str:
    try:
        return importlib.metadata.version("uavrl")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def modules_state_dict(modules: dict[str, nn.Module]) -> dict[str, torch.Tensor]:
    """Flat ``{"<name>.<key>": tensor}`` of every module, contiguous CPU copies."""
    flat: dict[str, torch.Tensor] = {}
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            flat[f"{name}.{key}"] = value.detach().to("cpu").contiguous().clone()
    return flat


def save_checkpoint(
    path: str | Path,
    *,
    algo: str,
    config: Any,
    modules: dict[str, nn.Module],
    obs_dim: int,
    act_dim: int,
    step: int,
    train_state: dict[str, Any] | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    obs_shape: tuple[int, ...] | None = None,
) -> Path:
    """Write a checkpoint directory at ``path`` atomically; returns ``path``. ``obs_shape``
    (recorded for observations that are not flat vectors: camera frames ``(C, H, W)``) lets
    :func:`load_policy` rebuild an image encoder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        "format_version": FORMAT_VERSION,
        "algo": algo,
        "config": config_to_dict(config),
        "env_id": env_id,
        "env_kwargs": dict(env_kwargs or {}),
        "obs_dim": int(obs_dim),
        "act_dim": int(act_dim),
        "step": int(step),
        "uavrl_version": uavrl_version(),
    }
    if obs_shape is not None and len(obs_shape) > 1:
        metadata["obs_shape"] = [int(n) for n in obs_shape]
    # Strict JSON (a NaN or inf would be written as a bare NaN no other reader parses);
    # fails before anything is written.
    try:
        config_text = json.dumps(metadata, indent=2, allow_nan=False)
    except ValueError as err:
        raise ValueError(f"checkpoint config or env_kwargs hold a NaN or inf: {err}") from None
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    old: Path | None = None
    try:
        tmp.mkdir()
        safetensors.torch.save_file(modules_state_dict(modules), str(tmp / WEIGHTS_FILE))
        if train_state is not None:
            torch.save(train_state, tmp / TRAIN_STATE_FILE)
        _write_text(tmp / CONFIG_FILE, config_text)
        _fsync_dir(tmp)
        if path.exists():
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(path, old)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        if old is not None and not path.exists():
            os.replace(old, path)  # put the previous checkpoint back
            old = None
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return path


def _write_text(file: Path, text: str) -> None:
    with open(file, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def recover_checkpoint(path: str | Path) -> list[Path]:
    """Clean up after a :func:`save_checkpoint` that was killed: remove the half-written
    ``.<name>.tmp-*`` siblings of checkpoint ``path``; if ``path`` itself is missing (a kill
    between the two renames), rename the newest complete ``.<name>.old-*`` back to it, else
    remove the ``.old-*`` leftovers. Returns the paths removed. Call it when a run starts or
    resumes, never while another process may be saving into the same folder."""
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        return []
    removed = []
    for tmp in parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(tmp, ignore_errors=True)
        removed.append(tmp)
    olds = sorted(parent.glob(f".{path.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if olds and not path.exists() and (olds[-1] / CONFIG_FILE).is_file():
        os.replace(olds.pop(), path)
    for old in olds:
        shutil.rmtree(old, ignore_errors=True)
        removed.append(old)
    return removed


def weight_shapes(path: str | Path) -> dict[str, tuple[int, ...]]:
    """``{key: shape}`` of ``model.safetensors`` from its header alone (no tensor is read)."""
    file = _checkpoint_file(path, WEIGHTS_FILE)
    try:
        with safetensors.safe_open(str(file), framework="pt") as handle:
            return {k: tuple(handle.get_slice(k).get_shape()) for k in handle.keys()}
    except Exception as err:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{file} is not a readable safetensors file: {err}") from err


def check_config_fits_weights(build: Any, path: str | Path, source: Any = None) -> None:
    """Build the modules of ``build() -> {name: module}`` on torch's ``meta`` device (shapes
    only, no memory) and compare their tensors' shapes with the checkpoint's saved tensors;
    :class:`CheckpointError` naming the mismatches, before the real modules are allocated.
    A ``config.json`` whose network sizes disagree with ``model.safetensors`` (e.g. hidden
    sizes of 10**6 edited in) is refused here instead of allocating gigabytes first."""
    saved = weight_shapes(path)
    keep_on_meta = mock.patch.object(nn.Module, "to", lambda module, *args, **kwargs: module)
    try:
        with torch.device("meta"), keep_on_meta:  # a policy's .to(device) would copy data
            modules = build()
    except (RuntimeError, NotImplementedError, TypeError):
        return  # a module that cannot be built on meta: load_modules still checks the shapes
    wrong, missing = [], []
    for name, module in modules.items():
        for key, value in module.state_dict().items():
            flat = f"{name}.{key}"
            if flat not in saved:
                missing.append(flat)
            elif tuple(value.shape) != saved[flat]:
                wrong.append(f"{flat}: checkpoint {saved[flat]} vs config {tuple(value.shape)}")
    if wrong or missing:
        details = []
        if missing:
            details.append(f"missing {missing[:8]}" + (" ..." if len(missing) > 8 else ""))
        if wrong:
            details.append(
                "shape mismatch " + "; ".join(wrong[:4]) + ("; ..." if len(wrong) > 4 else "")
            )
        raise CheckpointError(
            f"weights in {Path(path) / WEIGHTS_FILE} do not match the config in "
            f"{source or Path(path) / CONFIG_FILE} ({', '.join(details)}); the config was "
            "edited or belongs to another checkpoint"
        )


def _checkpoint_file(path: str | Path, name: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise MissingCheckpointError(f"checkpoint directory {path} does not exist")
    if not path.is_dir():
        raise MissingCheckpointError(f"checkpoint {path} is not a directory")
    file = path / name
    if not file.is_file():
        raise MissingCheckpointError(f"checkpoint {path} has no {name}")
    return file


def load_checkpoint_metadata(path: str | Path) -> dict[str, Any]:
    """The parsed ``config.json`` of a checkpoint (``config`` still a plain dict)."""
    file = _checkpoint_file(path, CONFIG_FILE)
    try:
        metadata = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{file} is not valid JSON: {err}") from err
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{file} must hold a JSON object, got {type(metadata).__name__}")
    missing = [
        k for k in ("format_version", "algo", "config", "obs_dim", "act_dim") if k not in metadata
    ]
    if missing:
        raise CheckpointError(f"{file} lacks the field(s) {missing}")
    if metadata["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{file} has format_version {metadata['format_version']!r}; this uavrl reads "
            f"version {FORMAT_VERSION}"
        )
    return metadata


def load_weights(path: str | Path, device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """All tensors of ``model.safetensors``."""
    file = _checkpoint_file(path, WEIGHTS_FILE)
    try:
        return safetensors.torch.load_file(str(file), device=str(device))
    except Exception as err:  # safetensors raises its own error types for corrupt headers
        raise CheckpointError(f"{file} is not a readable safetensors file: {err}") from err


def load_modules(
    weights: dict[str, torch.Tensor], modules: dict[str, nn.Module], source: Any
) -> None:
    """Load ``weights`` (flat keys) into ``modules`` by name prefix; extra keys are ignored.

    Raises :class:`CheckpointError` naming the missing keys or mismatched shapes.
    """
    for name, module in modules.items():
        prefix = f"{name}."
        own = {k[len(prefix) :]: v for k, v in weights.items() if k.startswith(prefix)}
        expected = module.state_dict()
        missing = sorted(set(expected) - set(own))
        unexpected = sorted(set(own) - set(expected))
        wrong = [
            f"{prefix}{k}: checkpoint {tuple(own[k].shape)} vs model {tuple(v.shape)}"
            for k, v in expected.items()
            if k in own and own[k].shape != v.shape
        ]
        if missing or unexpected or wrong:
            details = []
            if missing:
                details.append(f"missing {[prefix + k for k in missing]}")
            if unexpected:
                details.append(f"unexpected {[prefix + k for k in unexpected]}")
            if wrong:
                details.append("shape mismatch " + "; ".join(wrong))
            raise CheckpointError(
                f"weights in {source} do not match the {name!r} module: " + ", ".join(details)
            )
        module.load_state_dict(own)


def load_train_state(path: str | Path) -> dict[str, Any]:
    """The resume state ``train_state.pt`` of a checkpoint."""
    file = _checkpoint_file(path, TRAIN_STATE_FILE)
    try:
        return torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{file} cannot be read: {err}") from err


def _algorithm(algo: str) -> tuple[type, Any]:
    from uavrl.algos import ALGORITHMS  # late import: the algorithm modules import this one

    if algo not in ALGORITHMS:
        raise CheckpointError(f"unknown algorithm {algo!r}; known: {sorted(ALGORITHMS)}")
    return ALGORITHMS[algo].config, importlib.import_module(f"uavrl.algos.{algo}")


def load_config(path: str | Path) -> Any:
    """The checkpoint's config, rebuilt as its algorithm's config dataclass."""
    metadata = load_checkpoint_metadata(path)
    config_cls, _ = _algorithm(metadata["algo"])
    try:
        return config_from_dict(config_cls, metadata["config"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"config in {path} is invalid: {err}") from err


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> Any:
    """Rebuild the trained actor (+ observation normaliser) of a checkpoint as a ``Policy``.

    Returns an :class:`uavrl.algos.policies.ActorPolicy` (``initial_state(n) -> None`` and
    ``act(obs, state) -> (deterministic action clipped to [-1, 1], state)``), or for hybrid
    PPO checkpoints a :class:`uavrl.algos.hppo.HybridPolicy`.
    """
    metadata = load_checkpoint_metadata(path)
    config = load_config(path)
    _, module = _algorithm(metadata["algo"])
    shape = {"obs_shape": tuple(metadata["obs_shape"])} if "obs_shape" in metadata else {}

    def build() -> Any:
        return module.make_policy(
            int(metadata["obs_dim"]), int(metadata["act_dim"]), config, **shape
        )

    check_config_fits_weights(lambda: build().modules(), path, Path(path) / CONFIG_FILE)
    policy = build()
    load_modules(load_weights(path), policy.modules(), Path(path) / WEIGHTS_FILE)
    if not isinstance(policy, ActorPolicy):
        return policy.to(device)  # a hybrid-action policy (uavrl.algos.hppo.HybridPolicy)
    trained_shape = tuple(metadata.get("obs_shape", (int(metadata["obs_dim"]),)))
    return ActorPolicy(policy.actor, policy.obs_norm, device, obs_shape=trained_shape)
