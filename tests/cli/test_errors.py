"""Bad command-line input is ``uavrl: error: ...`` with exit status 2, naming the flag, and
is found before any long work (issue 12)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from uavrl.cli import json_text, main


def _fails(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("uavrl: error: ") or "usage: uavrl" in err, err
    assert "Traceback" not in err
    return err


TRAIN = ["train", "urban-pursuit", "--algo", "ddpg", "--num-envs", "2", "--no-progress"]


def test_resume_of_a_missing_path_names_the_flag(tmp_path, capsys):
    err = _fails([*TRAIN, "--resume", str(tmp_path / "nope"), "--out", str(tmp_path / "r")], capsys)
    assert "--resume" in err and "no such run folder" in err


def test_resume_of_a_shipped_policy_is_refused(tmp_path, capsys):
    err = _fails([*TRAIN, "--resume", "shipped:ddpg-sensing", "--out", str(tmp_path / "r")], capsys)
    assert "--resume 'shipped:ddpg-sensing'" in err and "no training state" in err


def test_resume_of_a_folder_without_config_json(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    err = _fails([*TRAIN, "--resume", str(tmp_path / "run"), "--out", str(tmp_path / "r")], capsys)
    assert "--resume" in err and "config.json" in err


def test_eval_policy_folder_without_config_json(tmp_path, capsys):
    err = _fails(["eval", "urban-pursuit", "--policy", str(tmp_path), "--rounds", "1"], capsys)
    assert "--policy" in err and "has no config.json" in err


def test_score_controller_folder_without_config_json(tmp_path, capsys):
    err = _fails(
        ["score", "attitude", "--controller", str(tmp_path), "--out", str(tmp_path / "s")], capsys
    )
    assert "--controller" in err and "config.json" in err


def test_unknown_controller_names_the_flag(tmp_path, capsys):
    err = _fails(["score", "attitude", "--controller", "pdi", "--out", str(tmp_path)], capsys)
    assert "--controller" in err and "pid" in err


@pytest.mark.parametrize("device", ["nope", "cuda:99", "gpu"])
@pytest.mark.parametrize("command", ["train", "eval", "bench"])
def test_bad_device_names_the_flag(command, device, tmp_path, capsys):
    args = {
        "train": [*TRAIN, "--out", str(tmp_path / "r")],
        "eval": ["eval", "urban-pursuit", "--policy", "baseline", "--rounds", "1"],
        "bench": ["bench", "env", "--num-envs", "2", "--seconds", "0.1"],
    }[command]
    err = _fails([*args, "--device", device], capsys)
    assert "--device" in err


def test_cuda_device_without_cuda_says_so(capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    err = _fails(["bench", "env", "--num-envs", "2", "--device", "cuda"], capsys)
    assert "--device" in err and "CUDA is not available" in err


@pytest.mark.parametrize("policy", ["", ",", " , ", "baseline,", "baseline,,baseline"])
def test_empty_policy_list_or_item_is_refused(policy, capsys):
    err = _fails(["eval", "urban-pursuit", "--policy", policy, "--rounds", "1"], capsys)
    assert "--policy" in err


@pytest.mark.parametrize("seconds", ["nan", "inf", "-inf", "0", "-1", "1e300"])
def test_bench_seconds_must_be_finite_and_positive(seconds, capsys):
    err = _fails(["bench", "env", "--num-envs", "2", f"--seconds={seconds}"], capsys)
    assert "--seconds" in err and "(0, 86400]" in err


def _unwritable(tmp_path: Path) -> str:
    """A path below a file: no folder can be created there, whoever runs the test."""
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    return str(blocker / "out")


def test_eval_out_unwritable_fails_before_evaluating(tmp_path, capsys, monkeypatch):
    import uavrl.eval.protocol as protocol

    def no_evaluation(*args, **kwargs):
        raise AssertionError("evaluated before checking --out")

    monkeypatch.setattr(protocol, "run_evaluation", no_evaluation)
    err = _fails(
        ["eval", "urban-pursuit", "--policy", "baseline", "--out", _unwritable(tmp_path)], capsys
    )
    assert "--out" in err and "cannot be written" in err


def test_train_out_unwritable_fails_before_training(tmp_path, capsys):
    err = _fails([*TRAIN, "--steps", "8", "--out", _unwritable(tmp_path)], capsys)
    assert "--out" in err and "cannot be written" in err


def test_score_out_unwritable_fails_before_scoring(tmp_path, capsys):
    err = _fails(["score", "attitude", "--episodes", "1", "--out", _unwritable(tmp_path)], capsys)
    assert "--out" in err and "cannot be written" in err


def test_bench_out_unwritable_fails_before_measuring(tmp_path, capsys):
    err = _fails(["bench", "env", "--num-envs", "2", "--out", _unwritable(tmp_path)], capsys)
    assert "--out" in err and "cannot be written" in err


def test_bench_out_is_a_folder(tmp_path, capsys):
    err = _fails(["bench", "env", "--num-envs", "2", "--out", str(tmp_path)], capsys)
    assert "--out" in err and "is a folder" in err


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
def test_read_only_out_folder(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        err = _fails([*TRAIN, "--steps", "8", "--out", str(folder)], capsys)
    finally:
        folder.chmod(0o700)
    assert "--out" in err and "cannot be written" in err
    assert list(folder.iterdir()) == []


def test_bench_out_writes_strict_json(tmp_path, capsys):
    out = tmp_path / "deep" / "bench.json"
    code = main(["bench", "env", "--num-envs", "2", "--seconds", "0.05", "--out", str(out)])
    assert code == 0
    payload = json.loads(out.read_text())
    assert payload["num_envs"] == 2


def test_json_text_maps_non_finite_numbers_to_null():
    text = json_text({"a": math.nan, "b": [1.0, math.inf, -math.inf], "c": {"d": 2.5}, "e": "x"})
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": {"d": 2.5}, "e": "x"}


def test_trim_outside_the_limits_exits_2_naming_the_range(capsys):
    """Beard & McLain's Aerosonde at 3 m/s 'trims' at alpha 87 deg, elevator -240 deg and
    throttle 1.17: not a flight condition. At 25 m/s it trims (alpha 2.9 deg)."""
    err = _fails(["trim", "--airspeed", "3"], capsys)
    assert "--airspeed" in err
    assert "beyond the stall angle" in err and "elevator" in err and "throttle" in err
    assert "trims within its limits from about 16 to 37 m/s" in err


def test_trim_subprocess_reports_without_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "uavrl.cli", "trim", "--airspeed", "nan", "--json"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert "--airspeed" in proc.stderr and "finite" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["bench", "env", "--num-envs", "2", "--seconds=nan"], "--seconds"),
        (["train", "urban-pursuit", "--algo", "ddpg", "--resume", "shipped:ddpg-sensing"],
         "--resume 'shipped:ddpg-sensing'"),
        (["eval", "urban-pursuit", "--policy", "baseline,,baseline"], "--policy"),
    ],
)  # fmt: skip
def test_subprocess_errors_are_one_line_and_status_2(args, message, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "uavrl.cli", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("uavrl: error: ") and message in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert list(tmp_path.iterdir()) == []  # no run folder was left behind


def test_out_of_memory_is_status_2_with_a_hint(tmp_path, capsys, monkeypatch):
    """torch's CPU allocator raises RuntimeError (not MemoryError) for, e.g., --set
    actor_hidden=1000000,1000000 (a 4 TB layer); the allocation itself is stubbed here, since
    on a machine that overcommits memory a real one could be granted and then touched."""
    import dataclasses

    from uavrl.algos import ALGORITHMS

    def huge(*args, **kwargs):
        raise RuntimeError(
            "[enforce fail at alloc_cpu.cpp:127] err == 0. DefaultCPUAllocator: can't allocate "
            "memory: you tried to allocate 4000000000000 bytes. Error code 12"
        )

    monkeypatch.setitem(ALGORITHMS, "ddpg", dataclasses.replace(ALGORITHMS["ddpg"], train=huge))
    err = _fails([*TRAIN, "--steps", "8", "--out", str(tmp_path / "r")], capsys)
    assert "out of memory: you tried to allocate 4000000000000 bytes" in err
    assert "--num-envs" in err


def test_other_runtime_errors_are_not_hidden(tmp_path, monkeypatch):
    import dataclasses

    from uavrl.algos import ALGORITHMS

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setitem(ALGORITHMS, "ddpg", dataclasses.replace(ALGORITHMS["ddpg"], train=broken))
    with pytest.raises(RuntimeError, match="a bug"):
        main([*TRAIN, "--steps", "8", "--out", str(tmp_path / "r")])


@pytest.mark.parametrize(
    "extra, flag",
    [(["--rounds", "0"], "--rounds"), (["--train-steps=-5"], "--train-steps"),
     (["--device", "nope"], "--device")],
)  # fmt: skip
def test_demo_checks_its_flags_before_running(extra, flag, tmp_path, capsys):
    err = _fails(["demo", "--out", str(tmp_path / "demo"), *extra], capsys)
    assert flag in err


def test_demo_out_unwritable(tmp_path, capsys):
    err = _fails(["demo", "--out", _unwritable(tmp_path)], capsys)
    assert "--out" in err and "cannot be written" in err
