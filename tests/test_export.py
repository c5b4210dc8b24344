"""``uavrl export``: every shipped policy's ONNX file against the torch evaluation policy.

Each shipped policy is exported once per session; the file is run in onnxruntime (one thread)
against the ``Policy`` that ``resolve_policy`` gives evaluation, on random observations and
step by step through an evaluation episode of the real env: continuous outputs within
float32 rounding (``ATOL``), discrete outputs (channel allocations) equal.
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from uavrl.core.policy import reset_state  # noqa: E402
from uavrl.core.seeding import evaluation_seed  # noqa: E402
from uavrl.eval.policies import SHIPPED_DIR, shipped_names  # noqa: E402
from uavrl.export import (  # noqa: E402
    OPSET,
    add_export_parser,
    cmd_export,
    export_policy,
    greedy_by_rate,
    onnx_session,
    policy_graph,
    resolve_export_policy,
)
from uavrl.sensors.radio import greedy_allocation  # noqa: E402
from uavrl.tasks.registry import get_task  # noqa: E402

ATOL = 1e-4
"""Largest |onnxruntime - torch| allowed on a continuous output: float32 rounding. The DDPG
actors' pre-tanh activations reach ~1e3 on random observations (3e-4 of float32 spacing),
and the largest differences measured are 2.0e-5 (ddpg-linear, random observations) and
1.0e-5 (ddpg-linear, in an episode); both runtimes are that far from a float64 evaluation
(test_random_observations_match_torch checks it)."""
SHIPPED = ["ddpg-greedy", "ddpg-landing", "ddpg-linear", "ddpg-sensing", "iot-set",
           "lstm-hppo", "mlp-hppo", "ppo-sensing", "sac-sensing"]  # fmt: skip
PROTOCOL_SEED = {"urban-pursuit": "urban-pursuit", "runway-landing": "landing",
                 "iot-collection": "iot"}  # fmt: skip


def test_every_shipped_policy_is_covered():
    assert sorted(shipped_names()) == SHIPPED


class Exported:
    def __init__(self, name: str, folder):
        self.name = name
        self.resolved, self.meta = resolve_export_policy(f"shipped:{name}")
        self.result = export_policy(f"shipped:{name}", folder / f"{name}.onnx")
        self.session = onnx_session(self.result.path, threads=1)
        self.graph = policy_graph(self.resolved.policy)
        self.input_names = [i.name for i in self.result.inputs]
        self.output_names = [o.name for o in self.result.outputs]

    @property
    def recurrent(self) -> bool:
        return "h" in self.input_names

    def run(self, obs: torch.Tensor, h=None, c=None) -> dict[str, np.ndarray]:
        feeds = {"obs": obs.numpy()}
        if self.recurrent:
            feeds |= {"h": h.numpy(), "c": c.numpy()}
        return dict(zip(self.output_names, self.session.run(None, feeds), strict=True))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    cache: dict[str, Exported] = {}

    def get(name: str) -> Exported:
        if name not in cache:
            cache[name] = Exported(name, folder)
        return cache[name]

    return get


def compare(ex: Exported, obs: torch.Tensor, state):
    """Torch evaluation policy vs the file on ``obs``: ``(largest continuous difference,
    the torch policy's action, its next state)``. Discrete outputs must be equal."""
    action, next_state = ex.resolved.policy.act(obs, state)
    if ex.recurrent:
        h, c = (torch.zeros(obs.shape[0], ex.resolved.policy.net.hidden),) * 2
        if state is not None:
            h, c = state[0], state[1]
        got = ex.run(obs, h, c)
    else:
        got = ex.run(obs)
    if isinstance(action, dict):
        assert got["allocation"].dtype == np.int64
        np.testing.assert_array_equal(got["allocation"], action["allocation"].numpy())
        diffs = [np.abs(got["path"] - action["path"].numpy()).max()]
    else:
        assert got["action"].dtype == np.float32
        diffs = [np.abs(got["action"] - action.numpy()).max()]
    if ex.recurrent:
        diffs += [np.abs(got["h_out"] - next_state[0].numpy()).max()]
        diffs += [np.abs(got["c_out"] - next_state[1].numpy()).max()]
    return float(max(diffs)), action, next_state


def random_observations(ex: Exported, n: int, seed: int) -> torch.Tensor:
    task = get_task(ex.meta["env_id"])
    env = task.make_env(1, **flight_kwargs(ex))
    space = env.single_observation_space
    space.seed(seed)
    return torch.as_tensor(np.stack([space.sample() for _ in range(n)]))


def flight_kwargs(ex: Exported) -> dict:
    kwargs = dict(ex.resolved.env_kwargs)
    for key in ("compile_physics", "compile_camera"):  # same physics, no compile in tests
        if key in kwargs:
            kwargs[key] = False
    return kwargs


@pytest.mark.parametrize("name", SHIPPED)
def test_random_observations_match_torch(exported, name):
    ex = exported(name)
    obs = random_observations(ex, 64 if name == "ddpg-landing" else 256, seed=7)
    state = ex.resolved.policy.initial_state(obs.shape[0])
    worst = 0.0
    for _ in range(5 if ex.recurrent else 1):  # the LSTM: its state carried 5 steps
        diff, _, state = compare(ex, obs, state)
        worst = max(worst, diff)
        obs = obs[torch.randperm(obs.shape[0], generator=torch.Generator().manual_seed(1))]
    assert worst <= ATOL, worst

    # both are float32 roundings of the same function: ONNX's error against a float64 run of
    # the graph is of the order of torch's own (not for the image actor: its encoder takes
    # the frames to float32 whatever the weights' type)
    if ex.result.inputs[0].dtype == "uint8":
        return
    obs = random_observations(ex, 64, seed=8)
    state = ex.resolved.policy.initial_state(obs.shape[0])
    inputs = (obs,) if not ex.recurrent else (obs, state[0] + 0.3, state[1] - 0.2)
    module64 = copy.deepcopy(ex.graph.module).double()
    with torch.no_grad():
        want = module64(*(x.double() if x.is_floating_point() else x for x in inputs))
        have32 = ex.graph.module(*inputs)
    want = (want,) if isinstance(want, torch.Tensor) else want
    have32 = (have32,) if isinstance(have32, torch.Tensor) else have32
    feeds = dict(zip(ex.input_names, (x.numpy() for x in inputs), strict=True))
    got = ex.session.run(None, feeds)
    for reference, torch32, onnx32 in zip(want, have32, got, strict=True):
        if not torch32.is_floating_point():
            continue
        err_torch = float((torch32.double() - reference).abs().max())
        err_onnx = float(np.abs(onnx32.astype(np.float64) - reference.numpy()).max())
        assert err_onnx <= 4.0 * err_torch + 1e-6, (err_onnx, err_torch)


def fly(ex: Exported, max_steps: int | None) -> tuple[int, float, bool]:
    """One evaluation episode (1 env, the protocol's first evaluation seed) flown by the torch
    policy, the file given the same observation and state at every step. Returns (steps,
    worst difference, episode finished)."""
    task = get_task(ex.meta["env_id"])
    env = task.make_env(1, **flight_kwargs(ex))
    obs, _ = env.reset(seed=evaluation_seed(PROTOCOL_SEED[task.name], 0))
    policy = ex.resolved.policy
    state = policy.initial_state(1)
    worst, steps, limit = 0.0, 0, max_steps or 100_000  # every task's episodes time out
    while steps < limit:
        diff, action, next_state = compare(ex, obs, state)
        worst = max(worst, diff)
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        done = terminated | truncated
        state = reset_state(policy, next_state, done)
        if bool(done.all()):
            return steps, worst, True
    return steps, worst, False


IOT = ("ddpg-greedy", "iot-set", "lstm-hppo", "mlp-hppo")
# the IoT episodes end within 100 steps; urban pursuit's and the landing's run longer: their
# first 100 (landing 30) steps here, whole episodes in the slow test below
FIRST_STEPS = {"ddpg-landing": 30}


@pytest.mark.parametrize("name", SHIPPED)
def test_episode_actions_match_torch(exported, name):
    ex = exported(name)
    steps, worst, finished = fly(ex, FIRST_STEPS.get(name, 100))
    assert worst <= ATOL, worst
    if name in IOT:
        assert finished, steps


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in SHIPPED if n not in IOT])
def test_whole_episode_actions_match_torch(exported, name):
    ex = exported(name)
    steps, worst, finished = fly(ex, None)
    assert finished
    assert worst <= ATOL, (steps, worst)


def test_io_names_shapes_and_metadata(exported):
    import onnx

    for name, inputs, outputs in (
        ("ddpg-sensing", {"obs": (["batch", 27], 1)}, {"action": (["batch", 3], 1)}),
        ("ddpg-landing", {"obs": (["batch", 3, 32, 32], 2)}, {"action": (["batch", 4], 1)}),
        (
            "lstm-hppo",
            {"obs": (["batch", 58], 1), "h": (["batch", 128], 1), "c": (["batch", 128], 1)},
            {
                "path": (["batch", 2], 1),
                "allocation": (["batch", 3], 7),
                "h_out": (["batch", 128], 1),
                "c_out": (["batch", 128], 1),
            },
        ),
        ("ddpg-greedy", {"obs": (["batch", 58], 1)},
         {"path": (["batch", 2], 1), "allocation": (["batch", 3], 7)}),
        (
            "iot-set",  # trained on 20 slots and 5 channels, flown on the line's 10 and 3
            {"obs": (["batch", 69], 1), "h": (["batch", 128], 1), "c": (["batch", 128], 1)},
            {
                "path": (["batch", 2], 1),
                "allocation": (["batch", 3], 7),
                "h_out": (["batch", 128], 1),
                "c_out": (["batch", 128], 1),
            },
        ),
    ):  # fmt: skip
        model = onnx.load(str(exported(name).result.path))
        assert model.opset_import[0].version == OPSET

        def described(values):
            out = {}
            for v in values:
                dims = v.type.tensor_type.shape.dim
                shape = [d.dim_param if d.dim_param else d.dim_value for d in dims]
                out[v.name] = (shape, v.type.tensor_type.elem_type)  # 1 float, 2 uint8, 7 int64
            return out

        batch_named = lambda d: {k: (["batch", *s[1:]], t) for k, (s, t) in d.items()}  # noqa: E731
        assert batch_named(described(model.graph.input)) == inputs
        assert batch_named(described(model.graph.output)) == outputs
        assert all(isinstance(s[0], str) for s, _ in described(model.graph.input).values())
        props = {p.key: p.value for p in model.metadata_props}
        assert [i["name"] for i in json.loads(props["uavrl.inputs"])] == list(inputs)
        assert props["uavrl.env_id"] == exported(name).meta["env_id"]


def test_greedy_by_rate_is_the_tasks_greedy_allocation():
    g = torch.Generator().manual_seed(3)
    rate = torch.randint(0, 4, (500, 10), generator=g).float()  # many ties
    available = torch.rand(500, 10, generator=g) > 0.6
    for k in (1, 3, 10, 12):
        want = greedy_allocation(rate, available.float(), k)
        want = torch.where(want < 0, 10, want)
        assert torch.equal(greedy_by_rate(rate, available, k), want)


# ---------------------------------------------------------------------------- bad input
def parser():
    top = argparse.ArgumentParser(prog="uavrl")
    add_export_parser(top.add_subparsers(dest="command", required=True))
    return top


def test_cli_exports_and_describes(tmp_path, capsys):
    out = tmp_path / "p.onnx"
    args = parser().parse_args(["export", "--policy", "shipped:ppo-sensing", "--out", str(out)])
    assert args.func is cmd_export
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "obs" in text and "action" in text and "[batch, 27]" in text
    assert out.is_file()
    args = parser().parse_args(
        ["export", "--policy", "shipped:ppo-sensing", "--out", str(out), "--json"]
    )
    assert cmd_export(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["opset"] == OPSET and report["max_abs_diff"] <= ATOL
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--policy", "shipped:nope"], r"--policy.*no shipped policy 'nope'.*ddpg-sensing"),
        (["--policy", "/no/such/checkpoint"], r"--policy.*'/no/such/checkpoint'"),
        (["--policy", "shipped:ppo-sensing", "--format", "tflite"], r"--format 'tflite'.*onnx"),
        (["--policy", "shipped:ppo-sensing", "--out", "{tmp}/missing/p.onnx"],
         r"--out .*missing.*does not exist"),
        (["--policy", "shipped:ppo-sensing", "--out", "{tmp}"], r"--out .* is a folder"),
        (["--policy", "{tmp}"], r"--policy .* is not a checkpoint"),
        (["--policy", "shipped:ppo-sensing", "--opset", "12"], r"--opset .*\[18, 23\]"),
    ],
)  # fmt: skip
def test_bad_input_is_a_value_error_naming_the_field(tmp_path, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "p.onnx")]
    args = parser().parse_args(["export", *argv])
    with pytest.raises(ValueError, match=message):
        cmd_export(args)
    assert not (tmp_path / "p.onnx").exists()


def test_a_classical_controller_is_refused():
    from uavrl.eval.policies import resolve_policy

    baseline = resolve_policy("baseline", task="urban-pursuit").policy
    with pytest.raises(ValueError, match="cannot be exported"):
        policy_graph(baseline)


def test_shipped_dir_is_the_one_resolved():
    resolved, meta = resolve_export_policy("shipped:ddpg-sensing")
    assert resolved.source == str(SHIPPED_DIR / "ddpg-sensing")
    assert meta["algo"] == "ddpg"
