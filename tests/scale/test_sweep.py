"""``uavrl sweep`` on Ray Tune: a 2-trial grid on the local Ray runtime (2 CPUs, loopback)
writes the best trial as a ``--set`` line; bad spaces are refused before Ray starts."""

from __future__ import annotations

import argparse
import json

import pytest

from uavrl.scale import sweep


def _args(tmp_path, space_text: str, *extra: str) -> argparse.Namespace:
    space = tmp_path / "space.yaml"
    space.write_text(space_text)
    parser = argparse.ArgumentParser(prog="uavrl")
    sweep.add_sweep_parser(parser.add_subparsers(dest="command", required=True))
    argv = ["sweep", "iot-collection", "--algo", "lstm-hppo", "--space", str(space),
            "--steps", "128", "--num-envs", "4", "--set", "rollout_steps=8",
            "--set", "log_every=16", "--reports", "2",
            "--metric", "train/value_loss", "--mode", "min", "--cpus", "2",
            "--out", str(tmp_path / "out"), *extra]  # fmt: skip
    return parser.parse_args(argv)


def test_two_trial_grid_survives_a_killed_worker_and_writes_the_best_set_line(
    ray_runtime, tmp_path
):
    # a task field on the grid and an algorithm field beside it: both reach every trial
    space = "env.energy_penalty: {grid: [0.0, 1.0]}\nlr: {choice: [0.002]}\n"
    args = _args(tmp_path, space, "--env-set", "num_devices=8")
    args.kill_once = str(tmp_path / "killed")  # one trial's worker dies after its 1st report
    assert args.func(args) == 0
    assert (tmp_path / "killed").is_file()
    payload = json.loads((tmp_path / "out" / "best.json").read_text())
    trials = payload["trials"]
    assert sorted(t["config"]["env.energy_penalty"] for t in trials) == [0.0, 1.0]
    assert all(t["error"] is None and t["env_steps"] == 128 for t in trials)
    assert all(0.0 <= t["metric"] < float("inf") for t in trials)  # a logged value loss
    saved = [
        json.loads(p.read_text())
        for p in (tmp_path / "out").glob("tune/*/run/checkpoint/config.json")
    ]
    assert sorted(c["env_kwargs"]["energy_penalty"] for c in saved) == [0.0, 1.0]
    assert all(c["env_kwargs"]["num_devices"] == 8 and c["config"]["lr"] == 0.002 for c in saved)
    best = min(trials, key=lambda t: t["metric"])
    assert payload["best"]["config"] == best["config"]
    set_line, command = (tmp_path / "out" / "best.txt").read_text().splitlines()
    penalty = best["config"]["env.energy_penalty"]
    assert set_line == f"--env-set energy_penalty={penalty!r} --set lr=0.002"
    assert command == (
        "uavrl train iot-collection --algo lstm-hppo --set rollout_steps=8 --set log_every=16 "
        "--env-set num_devices=8 " + set_line
    )
    assert ray_runtime.is_initialized()


@pytest.mark.parametrize(
    ("space", "message"),
    [
        ("nope: {grid: [1]}\n", "HPPOConfig has no field 'nope'"),
        ("lr: {grid: [fast]}\n", "bad value 'fast' for lr (HPPOConfig)"),
        ("rollout_steps: {grid: [2.7]}\n", "bad value '2.7' for rollout_steps (HPPOConfig)"),
        ("lr: {uniform: [0.1]}\n", "uniform needs [low, high] with low < high"),
        ("lr: {normal: [0.1, 1]}\n", "unknown kind 'normal'"),
        ("rollout_steps: {uniform: [8, 16]}\n", "uniform needs a float field"),
        ("- lr\n", "must map config fields"),
        ("env.nope: {grid: [1]}\n", "IoTCollectionConfig has no field 'nope'; known: "),
        ("env.energy_penalty: {grid: [fast]}\n", "bad value 'fast' for energy_penalty"),
        ("env.num_devices: {grid: [0]}\n", "num_devices must be in [1, 256], got 0"),
        ("env.num_devices: {uniform: [4, 8]}\n", "uniform needs a float field"),
        ("energy_penalty: {grid: [1.0]}\n", "(a task config field is written env.NAME)"),
    ],
)
def test_bad_space_is_refused_before_ray(space, message, tmp_path):
    args = _args(tmp_path, space)
    with pytest.raises(ValueError) as info:
        args.func(args)
    assert message in str(info.value)


def test_unknown_algo_and_missing_file(tmp_path):
    args = _args(tmp_path, "lr: {grid: [0.001]}\n")
    args.algo = "nope"
    with pytest.raises(ValueError, match="unknown --algo 'nope' for iot-collection"):
        args.func(args)
    args = _args(tmp_path, "lr: {grid: [0.001]}\n")
    args.space = str(tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match="no such file"):
        args.func(args)


def test_sweep_without_ray_says_how_to_install(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    args = _args(tmp_path, "lr: {grid: [0.001]}\n")
    with pytest.raises(ValueError, match=r'pip install "uavrl\[ray\]"'):
        args.func(args)


def test_bad_env_set_is_refused_before_ray(tmp_path):
    args = _args(tmp_path, "lr: {grid: [0.001]}\n", "--env-set", "num_devices=0")
    with pytest.raises(ValueError, match=r"--env-set: .*num_devices must be in \[1, 256\]"):
        args.func(args)
    args = _args(tmp_path, "lr: {grid: [0.001]}\n", "--env-set", "nope=1")
    with pytest.raises(ValueError, match="--env-set: IoTCollectionConfig has no field 'nope'"):
        args.func(args)


def test_resume_without_a_sweep_is_refused_before_ray(tmp_path):
    args = _args(tmp_path, "lr: {grid: [0.001]}\n", "--resume")
    with pytest.raises(ValueError, match="--resume: no sweep to restore in"):
        args.func(args)
