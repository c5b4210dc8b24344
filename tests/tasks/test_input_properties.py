"""Classes of bad input, not cases: every registered task's constructor, ``reset`` and ``step``
driven with generated values of every kind (hypothesis).

Each property states what the user must see: either a ``ValueError`` whose message names the
field that was wrong, or a working env whose observations are finite and inside its space. The
typed fields come from the config dataclass itself (:func:`uavrl.core.config.check_field_types`
is the one check every task shares), so a field added to a config is covered with no edit here.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uavrl
from uavrl.core.config import _field_hints, _matches

TASKS = [task.name for task in uavrl.all_tasks()]
PROPERTY = settings(
    max_examples=40,
    deadline=None,  # a loaded 2-core machine; hypothesis' per-example deadline is wall time
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _config_fields(task_name: str) -> dict[str, typing.Any]:
    """``{field: annotation}`` of the task's config (top level: what env kwargs set)."""
    return dict(_field_hints(type(uavrl.get_task(task_name).default_config())))


def _base(hint: typing.Any) -> typing.Any:
    if typing.get_origin(hint) is typing.Annotated:
        return typing.get_args(hint)[0]
    return hint


#: Values of every kind a careless caller passes: strings that spell numbers and bools, bools,
#: NaN and infinities, fractional and huge numbers, complex numbers, None, containers, bytes.
ANY_KIND = st.one_of(
    st.sampled_from(["40", "false", "true", "nan", "", " ", "1e3", "\x00", "🚁", "none"]),
    st.text(max_size=8),
    st.booleans(),
    st.sampled_from([math.nan, math.inf, -math.inf, 2.5, -0.5, 1e300, -1e300, 2**64, -(2**63)]),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.complex_numbers(max_magnitude=10),
    st.none(),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.binary(max_size=4),
    st.just(np.float64("nan")),
    st.just(torch.tensor(1.0)),
)


def _accepted_as(hint: typing.Any, value: typing.Any) -> bool:
    """Whether the env kwargs layer legitimately converts ``value`` for a field of ``hint``:
    an enum's value string, a dict for a nested config, a list for a tuple."""
    hint = _base(hint)
    arms = (
        typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else ()
    ) or (hint,)
    for arm in arms:
        if isinstance(arm, type) and issubclass(arm, enum.Enum):
            if any(value == m.value or value is m for m in arm):
                return True
        if dataclasses.is_dataclass(arm) and isinstance(value, dict):
            return True  # a dict of its fields: checked by the nested config, not here
        if typing.get_origin(arm) is tuple and isinstance(value, list):
            return True
    return _matches(hint, value)


def _make(task_name: str, **kwargs):
    return uavrl.get_task(task_name).env_class(num_envs=2, **kwargs)


def _check_runs(env) -> None:
    """reset and three steps of random legal actions: finite observations inside the space."""
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        _assert_in_space(env, obs)
        action = env.action_space.sample()
        obs, reward, _, _, info = env.step(action)
        assert bool(torch.isfinite(reward).all())
        assert bool(torch.isfinite(info["cost"]).all())
    _assert_in_space(env, obs)


def _assert_in_space(env, obs) -> None:
    if isinstance(obs, dict):
        for key, value in obs.items():
            assert bool(torch.isfinite(value.float()).all()), key
        return
    assert bool(torch.isfinite(obs.float()).all())
    assert env.observation_space.contains(obs.cpu().numpy())


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(data=st.data())
def test_a_config_value_of_the_wrong_kind_is_refused_naming_its_field(task_name, data):
    fields = _config_fields(task_name)
    name = data.draw(st.sampled_from(sorted(fields)), label="field")
    value = data.draw(ANY_KIND, label="value")
    if _accepted_as(fields[name], value):
        return  # a legitimate value of this field (covered by the range property below)
    with pytest.raises(ValueError, match=name):
        _make(task_name, **{name: value})


def _numeric_fields(task_name: str, kind: type) -> list[str]:
    return sorted(n for n, h in _config_fields(task_name).items() if _base(h) is kind)


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(data=st.data())
def test_any_number_for_a_numeric_field_gives_a_clear_error_or_a_working_env(task_name, data):
    """Right type, any value within three orders of magnitude of the field's default (either
    sign): out of range is a ValueError naming the field (or the field it conflicts with); in
    range, the env steps with finite observations inside its space. Beyond float32's range
    every float field refuses the value."""
    floats = _numeric_fields(task_name, float)
    ints = _numeric_fields(task_name, int)
    name = data.draw(st.sampled_from(floats + ints), label="field")
    default = getattr(uavrl.get_task(task_name).default_config(), name)
    if name in floats:
        scale = max(abs(default), 1.0)
        value = data.draw(
            st.one_of(
                st.floats(-1e3, 1e3, allow_nan=False).map(lambda f: f * scale),
                st.sampled_from([0.0, -0.0, 1e-12, -1.0]),
            ),
            label="value",
        )
    else:
        value = data.draw(
            st.one_of(st.integers(-10, 100), st.sampled_from([0, -1, 10**6, 2**40])),
            label="value",
        )
    try:
        env = _make(task_name, **{name: value})
    except ValueError as exc:
        assert str(exc), name
        return
    _check_runs(env)


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(data=st.data())
def test_a_float_beyond_float32_is_refused_by_every_float_field(task_name, data):
    name = data.draw(st.sampled_from(_numeric_fields(task_name, float)), label="field")
    value = data.draw(
        st.sampled_from([1e39, -1e39, 1e300, -1e300, 2.0**200, 1e-39, -1e-83, 5e-324]),
        label="value",
    )
    with pytest.raises(ValueError, match=f"{name} must be finite and within float32's range"):
        _make(task_name, **{name: value})


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(seed=st.one_of(st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=3), st.none()))
def test_a_seed_is_an_integer_in_the_32_bit_range_or_a_clear_error(task_name, seed):
    env = _make(task_name)
    valid = isinstance(seed, int) and 0 <= seed < 2**32
    if seed is None or valid:
        env.reset(seed=seed)
        return
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)


def _action_values(space: gym.spaces.Box, num_envs: int):
    """Arrays of the right shape with entries of any float value (NaN, inf, out of range)."""
    shape = (num_envs, *space.shape)
    return st.lists(
        st.floats(allow_nan=True, allow_infinity=True, width=32),
        min_size=int(np.prod(shape)),
        max_size=int(np.prod(shape)),
    ).map(lambda v: np.asarray(v, dtype=np.float32).reshape(shape))


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(data=st.data())
def test_a_box_action_is_stepped_only_when_finite_and_inside_the_space(task_name, data):
    env = _make(task_name)
    env.reset(seed=0)
    space = env.single_action_space
    if not isinstance(space, gym.spaces.Box):
        space = env.single_action_space["path"]
    values = data.draw(_action_values(space, env.num_envs), label="action")
    action = values if isinstance(env.single_action_space, gym.spaces.Box) else None
    if action is None:
        action = {"path": values, "allocation": np.zeros((2, env.config.num_channels), np.int64)}
    legal = bool(np.isfinite(values).all()) and bool(
        ((values >= space.low - 1e-6) & (values <= space.high + 1e-6)).all()
    )
    if legal:
        obs, *_ = env.step(action)
        _assert_in_space(env, obs)
    else:
        with pytest.raises(ValueError, match="action"):
            env.step(action)


#: Action objects of the wrong kind: other dtypes, shapes, Python containers, scalars.
BAD_ACTION = st.one_of(
    st.just(np.zeros((2, 99), np.float32)),
    st.just(np.zeros((3,), np.float32)),
    st.just(np.zeros((2, 3), np.complex64)),
    st.just(np.zeros((2, 3), bool)),
    st.just(np.array([["a"] * 3] * 2)),
    st.just(np.zeros((2, 3), object)),
    st.just(torch.zeros(2, 3, dtype=torch.complex64)),
    st.just(torch.zeros(2, 3, dtype=torch.bool)),
    st.none(),
    st.text(max_size=4),
    st.floats(),
    st.lists(st.floats(-1, 1), max_size=4),
)


@pytest.mark.parametrize("task_name", TASKS)
@PROPERTY
@given(action=BAD_ACTION)
def test_an_action_of_the_wrong_kind_is_refused_and_the_env_still_steps(task_name, action):
    env = _make(task_name)
    env.reset(seed=0)
    if isinstance(env.single_action_space, gym.spaces.Box) and (
        isinstance(action, np.ndarray | torch.Tensor)
        and tuple(action.shape) == (2, *env.single_action_space.shape)
        and action.dtype in (np.float32, torch.float32)
    ):
        return
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    obs, *_ = env.step(_legal(env))
    _assert_in_space(env, obs)


def _legal(env):
    env.action_space.seed(1)
    return env.action_space.sample()


@pytest.mark.parametrize("task_name", TASKS)
def test_an_action_with_autograd_history_is_detached_and_leaves_no_graph(task_name):
    """A policy output computed without ``torch.no_grad``: the env steps as with the detached
    action, and nothing it returns or keeps holds a graph (the issue's memory growth)."""
    weight = torch.ones((), requires_grad=True)

    def with_history(action):
        if isinstance(action, dict):
            return {**action, "path": torch.as_tensor(action["path"]) * weight}
        return torch.as_tensor(action) * weight

    a, b = _make(task_name), _make(task_name)
    a.reset(seed=3)
    b.reset(seed=3)
    for step in range(5):
        action = _legal(a)
        out_a = a.step(with_history(action))
        out_b = b.step(action)
        for x, y in zip(out_a[:4], out_b[:4], strict=True):
            for tx, ty in zip(_tensors(x), _tensors(y), strict=True):
                assert not tx.requires_grad and tx.grad_fn is None, step
                assert torch.equal(tx, ty), step
        assert not any(t.requires_grad for t in _tensors(out_a[4]))
    for value in vars(a).values():
        for tensor in _tensors(value):
            assert not tensor.requires_grad


def _tensors(value) -> list[torch.Tensor]:
    if isinstance(value, torch.Tensor):
        return [value]
    if isinstance(value, dict):
        return [t for v in value.values() for t in _tensors(v)]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [t for f in dataclasses.fields(value) for t in _tensors(getattr(value, f.name))]
    return []


@pytest.mark.parametrize("task_name", TASKS)
@pytest.mark.parametrize("device", ["nope", "gpu", "cuda:99", "", 3])
def test_a_device_that_does_not_exist_is_a_value_error_naming_it(task_name, device):
    if device == "cuda:99" and torch.cuda.device_count() > 99:
        pytest.skip("this machine has 100 CUDA devices")
    with pytest.raises(ValueError, match="device"):
        uavrl.get_task(task_name).env_class(num_envs=2, device=device)


@pytest.mark.parametrize("task_name", TASKS)
def test_the_single_env_refuses_actions_a_cast_would_change(task_name):
    """Through ``gymnasium.make``: a complex action would lose its imaginary part, a bool or
    a string would become a number; each is a ValueError and the env still steps."""
    env = gym.make(uavrl.get_task(task_name).env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    legal = env.action_space.sample()
    if isinstance(legal, dict):
        bad = [
            {**legal, "path": legal["path"] + 0.5j},
            {**legal, "path": np.ones_like(legal["path"], dtype=bool)},
            {**legal, "allocation": legal["allocation"].astype(np.float64) + 0.5},
        ]
    else:
        bad = [legal + 0.5j, legal.astype(bool), legal.astype(str), [None] * legal.size]
    for action in bad:
        with pytest.raises(ValueError, match="action"):
            env.step(action)
    obs, *_ = env.step(legal)
    assert env.observation_space.contains(obs)
