"""Export a trained policy's deterministic evaluation policy to ONNX (``uavrl export``).

``uavrl export --policy shipped:NAME|PATH --format onnx --out FILE`` writes one
self-contained ``.onnx`` file (weights inside) holding exactly what evaluation runs for that
policy: the ``Policy`` that :func:`uavrl.eval.policies.resolve_policy` returns for the task the
checkpoint was trained on, its observation normaliser and action clipping included. Its
inputs and outputs, with ``batch`` a dynamic axis (any size >= 1):

* **Flat-observation actors** (DDPG, TD3, SAC, PPO, CPO, ... on urban pursuit, attitude
  tracking, runway landing with ``observation="state"``): ``obs`` ``[batch, obs_dim]``
  float32 -> ``action`` ``[batch, act_dim]`` float32, the deterministic action (DDPG/TD3: the
  actor; SAC: ``tanh`` of the Gaussian mean; PPO-family: the mean) clipped to ``[-1, 1]``:
  the task's normalised action space, which the env scales to its physical commands.
* **Image actors** (``ddpg-landing``): ``obs`` ``[batch, C, H, W]`` **uint8** camera frames
  exactly as the env gives them (``[batch, 3, 32, 32]`` for the shipped policy) ->
  ``action`` ``[batch, act_dim]`` float32 in ``[-1, 1]``; the ``x / 255 - 0.5`` scaling is in
  the graph.
* **IoT path policy with greedy channels** (``ddpg-greedy``): ``obs`` ``[batch, 8 + 5 D]``
  float32 -> ``path`` ``[batch, 2]`` float32 in ``[-1, 1]`` and ``allocation`` ``[batch, K]``
  int64 (device index per channel, ``D`` = idle): the greedy-by-rate allocation the task's
  ``adapt_checkpoint`` adds, computed in the graph from the observation.
* **Hybrid PPO, MLP** (``mlp-hppo``): ``obs`` ``[batch, obs_dim]`` float32 -> ``path``
  ``[batch, P]`` float32 (the Gaussian mean clipped to ``[-1, 1]``) and ``allocation``
  ``[batch, K]`` int64 (the ``K`` masked categorical heads taken greedily in slot order, each
  slot masked by the observation's availability mask, its last ``C`` entries, and by the
  devices earlier slots took; ``C`` = none).
* **Hybrid PPO, LSTM** (``lstm-hppo``): inputs ``obs`` ``[batch, obs_dim]``, ``h`` and ``c``
  ``[batch, hidden]`` float32 (the actor LSTM's state; zeros at an episode's first step) ->
  ``path``, ``allocation`` as for the MLP plus ``h_out``, ``c_out`` ``[batch, hidden]``, the
  state to feed at the next step. The torch policy also carries its critic's LSTM state; it
  never reaches an action, so the graph leaves it out.

The availability mask is part of the observation, so no policy takes a separate mask input.
A Saute-trained checkpoint (``use_saute``) observes the task's observation plus its budget
state; ``obs_dim`` is then that augmented width, and whoever runs the file keeps the budget
as :class:`uavrl.core.saute.SauteEnv` does.

The file's metadata (``metadata_props``) records the policy's name, source, algorithm, env id,
the env kwargs it must fly with and the inputs and outputs as JSON (``uavrl.inputs``,
``uavrl.outputs``). The default opset is :data:`OPSET`. After writing, the export runs the file
in onnxruntime on a few inputs and compares it with the torch policy (``ValueError`` if they
differ beyond float32 rounding or in any discrete choice).

The ``onnx`` extra (``pip install 'uavrl[onnx]'``: onnx, onnxruntime, onnxscript) is needed
only here; importing this module needs only torch.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from uavrl.core.jsonio import json_text

EXPORT_FORMATS = ("onnx",)
"""Formats ``--format`` accepts."""
OPSET = 18
"""Default ONNX opset (ai.onnx) of exported files."""
VERIFY_ATOL = 1e-4
"""Largest difference allowed between the file (onnxruntime) and the torch policy on the
export's check inputs (float32 outputs; integer outputs must be equal)."""


# ---------------------------------------------------------------------------- graphs
@dataclass(frozen=True)
class TensorInfo:
    """One input or output of an exported graph: ``shape`` with ``"batch"`` for the dynamic
    axis, ``dtype`` a numpy dtype name, ``doc`` what it holds."""

    name: str
    shape: tuple[int | str, ...]
    dtype: str
    doc: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "shape": list(self.shape), "dtype": self.dtype, "doc": self.doc}


@dataclass
class PolicyGraph:
    """A policy as one traceable module: ``module(*inputs) -> outputs`` (a tuple)."""

    module: nn.Module
    kind: str
    """``actor``, ``image-actor``, ``greedy-allocation``, ``hybrid-mlp`` or ``hybrid-lstm``."""
    inputs: list[TensorInfo]
    outputs: list[TensorInfo]
    notes: list[str] = field(default_factory=list)

    def example_inputs(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        """Random inputs of ``batch`` rows (images uint8 0-255, states small floats, flat
        observations uniform in ``[-2, 2]`` with the availability entries of a hybrid policy
        0 or 1)."""
        out = []
        for info in self.inputs:
            shape = (batch, *info.shape[1:])
            if info.dtype == "uint8":
                out.append(torch.randint(0, 256, shape, generator=generator, dtype=torch.uint8))
            else:
                x = torch.rand(shape, generator=generator) * 4.0 - 2.0
                mask_width = getattr(self.module, "mask_width", 0)
                if info.name == "obs" and mask_width:
                    bits = torch.rand((batch, mask_width), generator=generator) > 0.4
                    x[:, -mask_width:] = bits.float()
                out.append(x if info.name == "obs" else 0.5 * x)
        return tuple(out)


class ActorGraph(nn.Module):
    """``obs -> clamp(actor.deterministic(obs_norm(float(obs))), -1, 1)``, as
    :meth:`uavrl.algos.policies.ActorPolicy.act` computes it."""

    def __init__(self, actor: nn.Module, obs_norm: nn.Module) -> None:
        super().__init__()
        self.actor, self.obs_norm = actor, obs_norm

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.to(torch.float32)
        return self.actor.deterministic(self.obs_norm(x)).clamp(-1.0, 1.0)


class GreedyAllocationGraph(nn.Module):
    """A path-only actor + the greedy-by-rate channel allocation of
    :class:`uavrl.controllers.iot_planner.GreedyAllocationPolicy`, from the observation."""

    def __init__(self, path: ActorGraph, task_config: Any) -> None:
        super().__init__()
        self.path = path
        self.task_config = task_config
        self.mask_width = int(task_config.num_devices)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        from uavrl.tasks.iot_collection import split_observation

        parts = split_observation(obs, self.mask_width)
        allocation = greedy_by_rate(parts.rate, parts.available, int(self.task_config.num_channels))
        return self.path(obs), allocation


def greedy_by_rate(rate: torch.Tensor, available: torch.Tensor, num_channels: int) -> torch.Tensor:
    """:func:`uavrl.sensors.radio.greedy_allocation` as action values, in ONNX-exportable ops.

    Channel ``k`` in turn takes the available device not taken yet with the highest rate
    (``argmax`` returns the first of equal maxima, in torch and in ONNX ``ArgMax``), else
    idles (``D``): the same choice as the stable descending sort the task computes it with
    (``aten.sort.stable`` has no ONNX translation).

    Args:
        rate: (N, D) observed rates. available: (N, D) bool. num_channels: K.

    Returns:
        (N, K) int64 device per channel, ``D`` = idle.
    """
    d = rate.shape[1]
    items = torch.arange(d, device=rate.device)[None, :]
    taken = torch.zeros_like(available)
    floor = torch.full_like(rate, -math.inf)
    choices = []
    for _ in range(num_channels):
        free = available & ~taken
        choice = torch.where(free, rate, floor).argmax(-1)
        choice = torch.where(free.any(-1), choice, torch.full_like(choice, d))
        choices.append(choice)
        taken = taken | (items == choice[:, None])
    return torch.stack(choices, dim=1)


class HybridGraph(nn.Module):
    """The actor half of :class:`uavrl.algos.hppo.HybridActorCritic` as
    :meth:`uavrl.algos.hppo.HybridPolicy.act` runs it: encoder, path mean clipped to
    ``[-1, 1]``, the masked slot heads taken greedily (``greedy_allocation_argmax``)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.mask_width = int(net.spec.num_choices)

    def _heads(self, obs: torch.Tensor, features: torch.Tensor):
        from uavrl.algos.hppo import greedy_allocation_argmax
        from uavrl.core.hybrid import availability_mask

        spec = self.net.spec
        logits = self.net.slot_logits(features).view(-1, spec.num_slots, spec.num_choices + 1)
        allocation = greedy_allocation_argmax(logits, availability_mask(obs, spec))
        return self.net.path_mean(features).clamp(-1.0, 1.0), allocation

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features, _ = self.net.actor(obs, None)
        return self._heads(obs, features)


class RecurrentHybridGraph(HybridGraph):
    """:class:`HybridGraph` with the actor's LSTM state as inputs ``h, c`` and outputs."""

    def forward(  # type: ignore[override]
        self, obs: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        features, (h_out, c_out) = self.net.actor(obs, (h, c))
        path, allocation = self._heads(obs, features)
        return path, allocation, h_out, c_out


class SetHybridGraph(nn.Module):
    """The actor half of :class:`uavrl.algos.set_encoder.SetActorCritic` as
    :meth:`uavrl.algos.hppo.HybridPolicy.act` runs it, with the actor's LSTM state as inputs
    ``h, c`` and outputs (zeros for the MLP variant, passed through)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, obs: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        from uavrl.algos.hppo import greedy_allocation_argmax
        from uavrl.algos.set_encoder import split_count_layout

        net = self.net
        devices, globals_, present, available, usable = split_count_layout(obs, net.spec.num_slots)
        emb, _, x = net.actor.prepare(devices, globals_, present)
        state = (h, c) if net.recurrent else None
        h_out, next_state = net.actor.step(x, state)
        c_out = next_state[1] if next_state is not None else c
        mean, _, logits = net.actor_heads(net.actor_features(emb, h_out, present, usable))
        allocation = greedy_allocation_argmax(logits, available)
        return mean.clamp(-1.0, 1.0), allocation, h_out if net.recurrent else h, c_out


def policy_graph(policy: Any) -> PolicyGraph:
    """The traceable graph of an evaluation ``Policy`` (as resolved for its task).

    Knows :class:`~uavrl.algos.policies.ActorPolicy` (flat or image observations),
    :class:`~uavrl.controllers.iot_planner.GreedyAllocationPolicy` around one and
    :class:`~uavrl.algos.hppo.HybridPolicy`; ``ValueError`` for any other policy (a classical
    controller is not a network).
    """
    from uavrl.algos.hppo import HybridPolicy
    from uavrl.algos.policies import ActorPolicy
    from uavrl.controllers.iot_planner import GreedyAllocationPolicy

    if isinstance(policy, GreedyAllocationPolicy) and isinstance(policy.path_policy, ActorPolicy):
        inner = _actor_graph(policy.path_policy)
        config = policy.config
        d, k = int(config.num_devices), int(config.num_channels)
        obs = inner.inputs[0]
        return PolicyGraph(
            GreedyAllocationGraph(inner.module, config).eval(),
            "greedy-allocation",
            [obs],
            [
                TensorInfo("path", inner.outputs[0].shape, "float32", "path command in [-1, 1]"),
                TensorInfo(
                    "allocation",
                    ("batch", k),
                    "int64",
                    f"device per channel, greedy by rate among available ones ({d} = idle)",
                ),
            ],
            inner.notes,
        )
    if isinstance(policy, ActorPolicy):
        return _actor_graph(policy)
    if isinstance(policy, HybridPolicy) and policy.any_counts:
        return _set_graph(policy)
    if isinstance(policy, HybridPolicy):
        net = policy.net.to("cpu").eval()
        spec, hidden = net.spec, int(net.hidden)
        obs_dim = int(net.actor.embed.in_features)
        obs = TensorInfo(
            "obs",
            ("batch", obs_dim),
            "float32",
            f"observation; its last {spec.num_choices} entries are the availability mask",
        )
        outputs = [
            TensorInfo("path", ("batch", spec.path_dim), "float32", "path command in [-1, 1]"),
            TensorInfo(
                "allocation",
                ("batch", spec.num_slots),
                "int64",
                "device per channel: masked heads taken greedily in slot order "
                f"({spec.num_choices} = none)",
            ),
        ]
        if not net.recurrent:
            return PolicyGraph(HybridGraph(net).eval(), "hybrid-mlp", [obs], outputs)
        state_in, state_out = _lstm_state_infos(hidden)
        return PolicyGraph(
            RecurrentHybridGraph(net).eval(),
            "hybrid-lstm",
            [obs, *state_in],
            outputs + state_out,
            ["the torch policy's critic LSTM state is left out: it never reaches an action"],
        )
    raise ValueError(
        f"a {type(policy).__name__} cannot be exported: only trained actors (ActorPolicy), "
        "hybrid PPO policies and path actors with the greedy allocation are networks"
    )


def _lstm_state_infos(hidden: int) -> tuple[list[TensorInfo], list[TensorInfo]]:
    """The actor LSTM's ``h, c`` inputs and ``h_out, c_out`` outputs."""
    state_in = [
        TensorInfo(n, ("batch", hidden), "float32", f"actor LSTM {n} (zeros at a start)")
        for n in ("h", "c")
    ]
    state_out = [
        TensorInfo(f"{n}_out", ("batch", hidden), "float32", f"next actor LSTM {n}")
        for n in ("h", "c")
    ]
    return state_in, state_out


def _set_graph(policy: Any) -> PolicyGraph:
    """The set-encoder policy as its protocol flies it: the task of ``spec.num_choices``
    devices and ``spec.num_slots`` channels (:func:`uavrl.controllers.iot_planner.
    for_counts` sets both; the weights are the same for every task)."""
    net = policy.net.to("cpu").eval()
    spec, hidden = net.spec, int(net.hidden)
    d = int(spec.num_choices)
    obs = TensorInfo(
        "obs",
        ("batch", 9 + 6 * d),
        "float32",
        f"the IoT count layout of {d} devices (count_features=True); its last {d} entries "
        "are the availability mask",
    )
    outputs = [
        TensorInfo("path", ("batch", spec.path_dim), "float32", "path command in [-1, 1]"),
        TensorInfo(
            "allocation",
            ("batch", spec.num_slots),
            "int64",
            f"device per channel, pointer heads taken greedily in slot order ({d} = none)",
        ),
    ]
    state_in, state_out = _lstm_state_infos(hidden)
    return PolicyGraph(
        SetHybridGraph(net).eval(),
        "hybrid-set",
        [obs, *state_in],
        outputs + state_out,
        ["the torch policy's critic is left out: it never reaches an action"],
    )


def _actor_graph(policy: Any) -> PolicyGraph:
    actor = policy.actor.to("cpu").eval()
    obs_norm = policy.obs_norm.to("cpu").eval()
    shape = policy.obs_shape
    if shape is None:
        first = next(m for m in actor.modules() if isinstance(m, nn.Linear | nn.Conv2d))
        shape = (int(first.in_features),)
    image = len(shape) == 3
    act_dim = _act_dim(actor)
    obs = TensorInfo(
        "obs",
        ("batch", *shape),
        "uint8" if image else "float32",
        "camera frames, 0-255, as the env gives them"
        if image
        else "observation, as the env gives it (normalised inside the graph)",
    )
    action = TensorInfo("action", ("batch", act_dim), "float32", "action in [-1, 1]")
    return PolicyGraph(
        ActorGraph(actor, obs_norm).eval(), "image-actor" if image else "actor", [obs], [action]
    )


def _act_dim(actor: nn.Module) -> int:
    """Width of the actor's action: its last Linear layer (the mean head for SAC)."""
    if hasattr(actor, "mean") and isinstance(actor.mean, nn.Linear):
        return int(actor.mean.out_features)
    linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
    return int(linears[-1].out_features)


# ---------------------------------------------------------------------------- export
@dataclass
class ExportResult:
    """What :func:`export_policy` wrote."""

    path: Path
    label: str
    source: str
    env_id: str
    env_kwargs: dict[str, Any]
    kind: str
    opset: int
    inputs: list[TensorInfo]
    outputs: list[TensorInfo]
    max_abs_diff: float
    """Largest |onnxruntime - torch| over the float outputs of the post-export check."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "label": self.label,
            "source": self.source,
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "kind": self.kind,
            "format": "onnx",
            "opset": self.opset,
            "inputs": [i.as_dict() for i in self.inputs],
            "outputs": [o.as_dict() for o in self.outputs],
            "max_abs_diff": self.max_abs_diff,
            "bytes": self.path.stat().st_size if self.path.exists() else None,
        }


def resolve_export_policy(spec: str):
    """``(ResolvedPolicy, checkpoint metadata)`` of ``shipped:NAME`` or a checkpoint path, for
    the task it was trained on. ``ValueError`` naming ``--policy`` for a bad spec."""
    from uavrl.algos.checkpoint import load_checkpoint_metadata
    from uavrl.eval.policies import checkpoint_location, resolve_policy, shipped_names
    from uavrl.tasks.registry import get_task

    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("--policy is empty; give shipped:NAME or a checkpoint path")
    available = ", ".join(shipped_names()) or "none"
    try:
        path, _ = checkpoint_location(
            spec, f"a checkpoint directory nor a training run folder (shipped: {available})"
        )
    except ValueError as err:
        raise ValueError(f"--policy: {err}") from err
    try:
        meta = load_checkpoint_metadata(path)
    except FileNotFoundError as err:
        raise ValueError(f"--policy {spec!r} is not a checkpoint: {err}") from err
    env_id = meta.get("env_id")
    if not env_id:
        raise ValueError(f"--policy {spec!r}: its checkpoint records no env id")
    try:
        get_task(env_id)
    except (KeyError, ValueError) as err:
        raise ValueError(f"--policy {spec!r} was trained on an unknown task {env_id}") from err
    return resolve_policy(spec, task=env_id), meta


def check_out_path(out: str | os.PathLike) -> Path:
    """``out`` as a path whose folder exists and which is not a folder itself."""
    path = Path(out)
    if not str(out).strip():
        raise ValueError("--out is empty; give the file to write, e.g. policy.onnx")
    if path.is_dir():
        raise ValueError(f"--out {str(out)!r} is a folder; give the file to write in it")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"--out {str(out)!r}: its folder {str(parent)!r} does not exist")
    return path


def check_format(fmt: str) -> str:
    if fmt not in EXPORT_FORMATS:
        raise ValueError(
            f"--format {fmt!r} is not supported; supported: {', '.join(EXPORT_FORMATS)}"
        )
    return fmt


def _need_onnx():
    try:
        import onnx
        import onnxruntime
    except ImportError as err:
        raise ValueError(
            f"the ONNX export needs the onnx extra ({err.name} is missing): "
            "pip install 'uavrl[onnx]'"
        ) from err
    return onnx, onnxruntime


def export_graph(graph: PolicyGraph, opset: int = OPSET):
    """The ONNX ``ModelProto`` of ``graph`` (dynamic batch axis, weights inside)."""
    _need_onnx()
    import warnings

    example = graph.example_inputs(3, torch.Generator().manual_seed(0))
    batch = torch.export.Dim("batch", min=1)
    dynamic = {info.name: {0: batch} for info in graph.inputs}
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)  # its notes on torchvision ops this graph does not use
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                graph.module,
                example,
                dynamo=True,
                input_names=[i.name for i in graph.inputs],
                output_names=[o.name for o in graph.outputs],
                dynamic_shapes=dynamic,
                opset_version=opset,
                external_data=False,
                verbose=False,
            )
    finally:
        logger.setLevel(level)
    return program.model_proto


def onnx_session(path: str | os.PathLike | bytes, threads: int = 1):
    """An onnxruntime CPU session of an exported file (or serialized model) using ``threads``
    intra-op threads."""
    _, ort = _need_onnx()
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    source = path if isinstance(path, bytes) else str(path)
    return ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])


def compare_outputs(graph: PolicyGraph, session, inputs: tuple[torch.Tensor, ...]) -> float:
    """Run ``inputs`` through ``graph.module`` (torch) and ``session``; the largest float
    difference. ``ValueError`` if an integer output differs anywhere."""
    with torch.no_grad():
        expected = graph.module(*inputs)
    if isinstance(expected, torch.Tensor):
        expected = (expected,)
    feeds = {info.name: x.numpy() for info, x in zip(graph.inputs, inputs, strict=True)}
    got = session.run([o.name for o in graph.outputs], feeds)
    worst = 0.0
    for info, want, have in zip(graph.outputs, expected, got, strict=True):
        want = want.numpy()
        if want.shape != have.shape or str(have.dtype) != info.dtype:
            raise ValueError(
                f"exported output {info.name!r} is {have.dtype}{list(have.shape)}, torch gives "
                f"{want.dtype}{list(want.shape)}"
            )
        if info.dtype.startswith("int"):
            if not (want == have).all():
                raise ValueError(f"exported output {info.name!r} differs from the torch policy")
        else:
            worst = max(worst, float(abs(want.astype("float64") - have).max(initial=0.0)))
    return worst


def export_policy(
    spec: str, out: str | os.PathLike, format: str = "onnx", opset: int = OPSET
) -> ExportResult:
    """Export the deterministic evaluation policy of ``spec`` (``shipped:NAME`` or a
    checkpoint path) to ``out``; see the module docstring for its inputs and outputs.

    ``ValueError`` naming the field for an unsupported ``format``, an ``out`` whose folder does
    not exist, an unknown shipped name or a missing path. The file is written atomically (a
    temporary sibling renamed into place) and checked in onnxruntime against torch.
    """
    check_format(format)
    path = check_out_path(out)
    if isinstance(opset, bool) or not isinstance(opset, int) or not 18 <= opset <= 23:
        raise ValueError(f"--opset must be an integer in [18, 23], got {opset!r}")
    resolved, meta = resolve_export_policy(spec)
    graph = policy_graph(resolved.policy)
    onnx, _ = _need_onnx()
    model = export_graph(graph, opset)
    graph_doc = f"uavrl {resolved.label} ({meta.get('algo')}, {meta['env_id']}): {graph.kind}"
    model.graph.doc_string = graph_doc
    props = {
        "uavrl.policy": resolved.label,
        "uavrl.source": str(spec),
        "uavrl.algo": str(meta.get("algo")),
        "uavrl.env_id": str(meta["env_id"]),
        "uavrl.env_kwargs": json.dumps(resolved.env_kwargs, sort_keys=True),
        "uavrl.kind": graph.kind,
        "uavrl.inputs": json.dumps([i.as_dict() for i in graph.inputs]),
        "uavrl.outputs": json.dumps([o.as_dict() for o in graph.outputs]),
        "uavrl.notes": json.dumps(graph.notes),
        "uavrl.env_wrapper": "saute" if resolved.env_wrapper is not None else "none",
    }
    del model.metadata_props[:]
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    data = model.SerializeToString()
    session = onnx_session(data)
    generator = torch.Generator().manual_seed(1)
    worst = max(compare_outputs(graph, session, graph.example_inputs(n, generator)) for n in (1, 5))
    if worst > VERIFY_ATOL:
        raise ValueError(
            f"the exported file differs from the torch policy by {worst:.3g} (> {VERIFY_ATOL})"
        )
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return ExportResult(
        path=path,
        label=resolved.label,
        source=str(spec),
        env_id=str(meta["env_id"]),
        env_kwargs=dict(resolved.env_kwargs),
        kind=graph.kind,
        opset=opset,
        inputs=graph.inputs,
        outputs=graph.outputs,
        max_abs_diff=worst,
    )


# ---------------------------------------------------------------------------- CLI
def add_export_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``export`` sub-command to ``subparsers`` (``func=cmd_export``)."""
    parser = subparsers.add_parser(
        "export",
        help="export a trained policy to ONNX (deterministic, normaliser inside)",
        description="Write the deterministic evaluation policy of a checkpoint as one ONNX "
        "file with a dynamic batch axis; see docs/export.md for its inputs and outputs.",
    )
    parser.add_argument(
        "--policy",
        required=True,
        help="shipped:NAME | PATH (a checkpoint directory or a training run folder)",
    )
    parser.add_argument("--format", default="onnx", help="onnx (the only format so far)")
    parser.add_argument("--out", required=True, help="file to write, e.g. policy.onnx")
    parser.add_argument("--opset", type=int, default=OPSET, help="ONNX opset (18-23)")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    parser.set_defaults(func=cmd_export)
    return parser


def cmd_export(args: argparse.Namespace) -> int:
    """``uavrl export``: export, then print where and what (inputs, outputs, check)."""
    result = export_policy(args.policy, args.out, format=args.format, opset=args.opset)
    if getattr(args, "json", False):
        print(json_text(result.as_dict()))
        return 0

    def line(info: TensorInfo) -> str:
        shape = ", ".join(str(n) for n in info.shape)
        return f"  {info.name:<10} {info.dtype:<8} [{shape}]  {info.doc}"

    print(
        f"wrote {result.path} ({result.path.stat().st_size / 1024:.0f} KiB, opset {result.opset})"
    )
    print(f"policy {result.label} ({result.kind}) for {result.env_id} {result.env_kwargs}")
    print("inputs:")
    print("\n".join(line(i) for i in result.inputs))
    print("outputs:")
    print("\n".join(line(o) for o in result.outputs))
    print(f"onnxruntime vs torch: max |diff| {result.max_abs_diff:.2g}, discrete outputs equal")
    return 0
