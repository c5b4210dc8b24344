"""What ``compile_*="auto"`` and ``--threads auto`` choose (uavrl.core.fastpath), the
settings' validation, and the envs and the CLI obeying them."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
import torch

import uavrl
from uavrl.core import fastpath
from uavrl.core.config import parse_field_value
from uavrl.core.fastpath import (
    COMPILE_ENV_VAR,
    KERNELS,
    choose_threads,
    parse_threads,
    resolve_compile,
    resolve_compiled,
)
from uavrl.tasks.urban_pursuit import UrbanPursuitConfig

COMPILED_TASKS = [t.name for t in uavrl.all_tasks() if t.compile_kernels]


@pytest.fixture
def auto(monkeypatch):
    """No process-wide override (the suite sets UAVRL_COMPILE=off) and a C++ compiler."""
    monkeypatch.delenv(COMPILE_ENV_VAR, raising=False)
    monkeypatch.setattr(fastpath, "compiler_available", lambda: True)


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_auto_compiles_from_the_kernels_break_even_batch_on_a_cpu(auto, kernel):
    threshold = KERNELS[kernel].min_envs
    assert not resolve_compile("auto", kernel, threshold - 1, "cpu")
    assert resolve_compile("auto", kernel, threshold, "cpu")
    assert resolve_compile("auto", kernel, 4 * threshold, "cpu")
    # CUDA: compiled kernels there need triton and are not measured here: auto stays eager.
    assert not resolve_compile("auto", kernel, 4 * threshold, "meta")


def test_on_and_off_are_obeyed_whatever_the_batch(auto):
    for setting, expected in (("on", True), (True, True), ("off", False), (False, False)):
        for num_envs in (1, 100_000):
            assert resolve_compile(setting, "raycast", num_envs, "cpu") is expected


def test_auto_without_a_compiler_stays_eager_and_on_says_what_is_missing(monkeypatch):
    monkeypatch.delenv(COMPILE_ENV_VAR, raising=False)
    monkeypatch.setattr(fastpath, "compiler_available", lambda: False)
    assert not resolve_compile("auto", "quadrotor_physics", 100_000, "cpu")
    with pytest.raises(ValueError, match="C\\+\\+ compiler"):
        resolve_compile("on", "quadrotor_physics", 1, "cpu")
    with pytest.raises(ValueError, match="compile_physics: compiling quadrotor_physics"):
        uavrl.get_task("urban-pursuit").make_env(num_envs=1, compile_physics="on")


def test_the_process_override_replaces_auto_only(auto, monkeypatch):
    monkeypatch.setenv(COMPILE_ENV_VAR, "off")
    assert not resolve_compile("auto", "raycast", 100_000, "cpu")
    assert resolve_compile("on", "raycast", 1, "cpu")  # an explicit setting wins
    monkeypatch.setenv(COMPILE_ENV_VAR, "on")
    assert resolve_compile("auto", "raycast", 1, "cpu")
    assert not resolve_compile("off", "raycast", 100_000, "cpu")
    monkeypatch.setenv(COMPILE_ENV_VAR, "sometimes")
    with pytest.raises(ValueError, match=COMPILE_ENV_VAR):
        resolve_compile("auto", "raycast", 1, "cpu")


@pytest.mark.parametrize("bad", ["maybe", "", None, 1, 0, "ON "])
def test_a_bad_compile_setting_is_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="compile_sensors"):
        uavrl.get_task("urban-pursuit").env_class(num_envs=1, compile_sensors=bad)


def test_compile_settings_parse_from_the_command_line():
    parse = lambda raw: parse_field_value(UrbanPursuitConfig, "compile_physics", raw)  # noqa: E731
    assert [parse(r) for r in ("auto", "on", "off", "true", "false")] == [
        "auto", "on", "off", True, False,
    ]  # fmt: skip
    with pytest.raises(ValueError, match="compile_physics.*'auto', 'on', 'off'"):
        parse("sometimes")


@pytest.mark.parametrize("task_name", COMPILED_TASKS)
def test_each_env_reports_what_auto_chose_for_its_batch(auto, task_name):
    """``env.compiled`` is the rule's answer for the env's batch (built, not stepped: no
    compile happens in this test)."""
    spec = uavrl.get_task(task_name)
    kernels = dict(spec.compile_kernels)
    assert kernels and set(kernels.values()) <= set(KERNELS)
    largest = max(KERNELS[k].min_envs for k in kernels.values())
    for num_envs in (1, largest):
        env = spec.make_env(num_envs=num_envs)
        config = spec.default_config()
        assert env.compiled == resolve_compiled(config, kernels, num_envs, "cpu")
        assert env.compiled == {
            field: num_envs >= KERNELS[kernel].min_envs for field, kernel in kernels.items()
        }
        env.close()


def test_threads_one_on_two_cores_and_for_small_batches_all_cores_for_large_ones():
    for compiled in (True, False):
        for num_envs in (1, 16, 4096):
            assert choose_threads(compiled=compiled, num_envs=num_envs, cpus=2) == 1
        assert choose_threads(compiled=compiled, num_envs=1, cpus=16) == 1
        assert choose_threads(compiled=compiled, num_envs=4096, cpus=16) == 16


@pytest.mark.parametrize("raw, expected", [("auto", None), ("AUTO", None), ("1", 1), ("16", 16)])
def test_threads_parse(raw, expected):
    assert parse_threads(raw) == expected


@pytest.mark.parametrize("raw", ["0", "-1", "257", "2.5", "two", ""])
def test_bad_threads_are_refused_naming_the_flag_and_the_range(raw):
    allowed = r"--threads must be 'auto' or a whole number in \[1, 256\]"
    with pytest.raises(ValueError, match=allowed):
        parse_threads(raw)


def test_apply_threads_sets_torch_and_honours_the_environment_variable(monkeypatch):
    before = torch.get_num_threads()
    try:
        assert fastpath.apply_threads(1, compiled=False, num_envs=1) == 1
        assert torch.get_num_threads() == 1
        monkeypatch.setenv(fastpath.THREADS_ENV_VAR, "2")
        assert fastpath.apply_threads(None, compiled=True, num_envs=4096) == 2
        assert torch.get_num_threads() == 2
        assert fastpath.apply_threads(1, compiled=True, num_envs=4096) == 1  # the flag wins
    finally:
        torch.set_num_threads(before)


def test_cpu_info_names_a_model_and_a_vector_extension():
    info = fastpath.cpu_info()
    assert info["cpu_model"]
    assert info["vector"] in ("avx512", "avx2", "avx", "neon", "unknown")


def _uavrl(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "uavrl", *argv], capture_output=True, text=True, timeout=600
    )  # timeout: a hang guard only


def test_bench_json_records_the_path_it_ran():
    """Smoke test of the CLI wiring, as a user runs it (``python -m uavrl``): the JSON
    records the thread count, the compile choice and the CPU."""
    import json

    run = _uavrl(
        "bench", "env", "--task", "attitude-tracking", "--num-envs", "8", "--seconds", "0.2",
        "--threads", "1", "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["threads"] == 1 and result["compiled"] == {"compile_physics": False}
    assert result["cpu_model"] and result["vector"]


@pytest.mark.parametrize(
    "flag, value, message",
    [("--threads", "0", "--threads must be 'auto'"), ("--compile", "maybe", "--compile")],
)
def test_bench_refuses_bad_fast_path_settings(capsys, flag, value, message):
    from uavrl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bench", "env", "--num-envs", "8", flag, value])
    assert exc.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile on CPU needs g++")
def test_auto_at_a_large_batch_flies_compiled_with_the_same_results(monkeypatch):
    """End to end with the default config: ``auto`` at the raycast's break-even batch compiles
    the cast, and the episode is the eager one bit for bit (the cast is exact). The threshold
    is lowered to 64 envs, the batch that tests/tasks/test_urban_pursuit.py compiles already
    (one compile for both in a suite run)."""
    monkeypatch.delenv(COMPILE_ENV_VAR, raising=False)
    n = 64
    monkeypatch.setitem(KERNELS, "raycast", fastpath.KernelRule(min_envs=n))
    kwargs = {"density": 80, "compile_physics": "off"}
    fast = uavrl.get_task("urban-pursuit").make_env(num_envs=n, **kwargs)
    slow = uavrl.get_task("urban-pursuit").make_env(num_envs=n, compile_sensors="off", **kwargs)
    assert fast.compiled["compile_sensors"] and not slow.compiled["compile_sensors"]
    a, _ = fast.reset(seed=3)
    b, _ = slow.reset(seed=3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        action = torch.rand((n, 3), generator=gen) * 2 - 1
        a, *_ = fast.step(action)
        b, *_ = slow.step(action)
        assert torch.equal(a, b)


def test_bench_and_train_say_which_path_they_run(capsys, tmp_path):
    from uavrl.cli import main

    bench = ["bench", "env", "--task", "attitude-tracking", "--num-envs", "4", "--seconds", "0.1"]
    assert main([*bench, "--threads", "1"]) == 0
    assert "(eager, 1 torch thread)" in capsys.readouterr().out
    train = ["train", "attitude-tracking", "--algo", "ppo", "--steps", "8", "--num-envs", "2"]
    assert main([*train, "--no-progress", "--out", str(tmp_path / "run")]) == 0
    assert "steps/s; eager, 1 torch thread); checkpoint" in capsys.readouterr().out


def test_eval_sets_the_thread_count_it_is_given_and_refuses_a_bad_one(capsys):
    from uavrl.cli import main

    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        args = ["eval", "iot-collection", "--policy", "planner", "--layouts", "A"]
        assert main([*args, "--episodes", "1", "--json", "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1
        with pytest.raises(SystemExit) as exc:
            main([*args, "--threads", "many"])
        assert exc.value.code == 2 and "--threads must be 'auto'" in capsys.readouterr().err
    finally:
        torch.set_num_threads(before)


def test_score_refuses_a_bad_thread_count_before_flying(capsys, tmp_path):
    from uavrl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["score", "attitude", "--threads", "0", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2 and "--threads must be 'auto'" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_compile_on_without_a_compiler_is_a_usage_error_naming_the_field(monkeypatch, capsys):
    from uavrl.cli import main

    monkeypatch.setattr(fastpath, "compiler_available", lambda: False)
    with pytest.raises(SystemExit) as exc:
        main(["bench", "env", "--num-envs", "2", "--seconds", "0.1", "--compile", "on"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "compile_physics: compiling" in err and "C++ compiler" in err
