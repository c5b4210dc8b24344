"""One ``reproduce`` trial up close: an interrupted trial continues from its checkpoint; the
landing line trains with its demonstrator; a local driver that dies takes its workers with it.

The trials are tiny (the IoT line's LSTM-HPPO at one or two updates of 4 x 16 steps; the
landing line's DDPG at 4 x 16 steps, all of them demonstrator warm-up) with one evaluation
episode: seconds each."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uavrl.algos import ALGORITHMS
from uavrl.scale import reproduce as rep
from uavrl.tasks.registry import get_task

IOT = dict(
    line="iot-collection",
    num_envs=4,
    sets=("rollout_steps=16",),
    eval_args="--layouts A --episodes 1",
    cpus=1,
    progress=False,
)


def _only_spec(options: rep.ReproduceOptions) -> dict:
    (spec,) = rep.build_specs(options.validate(), [options.line])
    return spec


def _train_part_way(spec: dict, steps: int) -> Path:
    """What an attempt interrupted at ``steps`` leaves: the trial's run folder with a
    checkpoint at that step (the trial's own config, ``steps`` fewer)."""
    task = get_task(spec["line"])
    recipe = task.recipes[rep.line_recipe(spec["line"]).recipe]
    config = rep._train_config(spec["line"], spec["seed"], steps, tuple(spec["sets"]))
    env_kwargs = rep._env_kwargs(spec["line"])
    env = task.make_env(num_envs=spec["num_envs"], **env_kwargs)
    run_dir = Path(spec["dir"]) / "run"
    ALGORITHMS[recipe.algorithm].train(
        env, config, out_dir=run_dir, progress=False, env_id=task.env_id, env_kwargs=env_kwargs
    )
    return run_dir


def test_an_interrupted_trial_continues_from_its_checkpoint(tmp_path):
    spec = _only_spec(rep.ReproduceOptions(seeds=1, budget_steps=128, out=str(tmp_path), **IOT))
    run_dir = _train_part_way(spec, 64)  # one update of two

    result = rep.run_trial(spec)
    assert result["resumed_from_step"] == 64 and result["env_steps"] == 128
    with open(run_dir / "progress.csv", newline="") as handle:
        steps = [int(row["step"]) for row in csv.DictReader(handle)]
    assert steps == [64, 128]  # one history: the first attempt's row, then the resumed one
    assert json.loads((run_dir / "checkpoint" / "config.json").read_text())["step"] == 128

    # cut during its evaluation: trained already, so only the evaluation runs again
    rep.result_path(spec).unlink()
    again = rep.run_trial(spec)
    assert again["resumed_from_step"] == 128 and again["train_wall_s"] is None
    assert again["metrics"] == result["metrics"]  # the same checkpoint on the same seeds


def test_an_attempt_without_a_checkpoint_starts_again(tmp_path):
    spec = _only_spec(rep.ReproduceOptions(seeds=1, budget_steps=64, out=str(tmp_path), **IOT))
    run_dir = Path(spec["dir"]) / "run"
    run_dir.mkdir(parents=True)
    (run_dir / "progress.csv").write_text("env_steps\n32\n")  # died before its first save
    result = rep.run_trial(spec)
    assert result["resumed_from_step"] is None and result["env_steps"] == 64


def test_the_landing_line_trains_with_its_demonstrator(tmp_path):
    options = rep.ReproduceOptions(
        line="runway-landing", seeds=1, budget_steps=64, num_envs=4,
        sets=("batch_size=16",), eval_args="--cases 1 --episodes 1 --eager", cpus=1,
        out=str(tmp_path), progress=False,
    )  # fmt: skip
    spec = _only_spec(options)
    line = rep.line_recipe("runway-landing")
    assert line.config_overrides["bc_weight"] > 0  # DDPG refuses bc_weight without one
    result = rep.run_trial(spec)
    assert result["status"] == "ok" and result["env_steps"] == 64
    for head in line.headline:  # case 1's headline numbers come from the protocol's JSON
        assert head.key in result["metrics"] or not head.key.startswith("cases/1/"), head.key
    assert 0.0 <= result["metrics"]["cases/1/success_rate"] <= 1.0


# ---------------------------------------------------------------------- the driver's death
def _children(pid: int) -> list[int]:
    """Pool workers (``spawn_main``) whose parent is ``pid``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"spawn_main" in cmdline:
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # an exited orphan may wait for its reaper


def _wait_for(condition, what: str, limit_s: float = 180.0) -> None:
    """Poll ``condition`` until true; ``limit_s`` only bounds a hung test (not a speed check)."""
    deadline = time.monotonic() + limit_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"never happened: {what}")
        time.sleep(0.2)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM], ids=["kill", "term"])
def test_a_dead_driver_leaves_no_worker_and_its_trial_resumes(tmp_path, how):
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "uavrl", "reproduce", "iot-collection", "--seeds", "1",
            "--budget-steps", "100000000", "--num-envs", "4", "--set", "rollout_steps=16",
            "--set", "checkpoint_every=64", "--eval-args", "--layouts A --episodes 1",
            "--cpus", "1", "--out", str(out)]  # fmt: skip
    driver = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: list[int] = []
    try:
        checkpoints = lambda: list(out.glob("trials/*/run/checkpoint/config.json"))  # noqa: E731
        _wait_for(lambda: checkpoints() or driver.poll() is not None, "a first checkpoint")
        assert driver.poll() is None, driver.stderr.read().decode()
        workers = _children(driver.pid)
        assert len(workers) == 1
        os.kill(driver.pid, how)
        driver.wait()
        _wait_for(lambda: not any(_alive(w) for w in workers), "the worker exits")
        if how == signal.SIGTERM:
            assert driver.returncode == 130  # stopped as Ctrl-C stops it
        (trial_dir,) = (out / "trials").iterdir()
        assert rep._resumable_checkpoint(trial_dir / "run") is not None  # the next run resumes
    finally:
        for pid in [driver.pid, *workers]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        driver.wait()
