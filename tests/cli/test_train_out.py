"""``uavrl train`` keeps what a run folder holds (issue 12): a fresh run (or a resume of
another folder's checkpoint) into an ``--out`` that already holds a checkpoint is refused
with status 2 unless ``--overwrite``; ``--resume`` continues with the checkpoint's env
settings, and task flags or ``--env-set`` that change them are refused, listed, unless
``--allow-config-change``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from uavrl.cli import main

BASE = ["train", "urban-pursuit", "--algo", "ddpg", "--num-envs", "2", "--no-progress"]
SMALL = [
    "--steps", "64", "--seed", "3",
    "--set", "learning_starts=16", "--set", "batch_size=8", "--set", "log_every=16",
    "--set", "checkpoint_every=64", "--set", "actor_hidden=16,16",
    "--set", "critic_hidden=16,16",
]  # fmt: skip
DENSE = ["--density", "80", "--env-set", "num_background_buildings=4"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> dict[str, Path]:
    """Two finished 64-step runs: one at the task flags' defaults, one with ``DENSE``."""
    root = tmp_path_factory.mktemp("runs")
    runs = {"default": root / "default", "dense": root / "dense"}
    assert main([*BASE, *SMALL, "--out", str(runs["default"])]) == 0
    assert main([*BASE, *SMALL, *DENSE, "--out", str(runs["dense"])]) == 0
    return runs


@pytest.fixture
def run(trained, tmp_path):
    def copy(name: str = "default") -> Path:
        target = tmp_path / name
        shutil.copytree(trained[name], target)
        return target

    return copy


def _meta(out: Path) -> dict:
    return json.loads((out / "checkpoint" / "config.json").read_text())


def _fails(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("uavrl: error: ") and "Traceback" not in err, err
    return err


def test_a_fresh_run_into_a_folder_with_a_checkpoint_is_refused(run, capsys):
    out = run()
    before = (out / "checkpoint" / "model.safetensors").read_bytes()
    commands = (out / "command.txt").read_text()
    err = _fails([*BASE, *SMALL, "--out", str(out)], capsys)
    assert f"--out '{out}' already holds a checkpoint at step 64" in err
    assert f"--resume {out}" in err and "new --out" in err and "--overwrite" in err
    # nothing was written: the checkpoint, its history and command.txt are as they were
    assert (out / "checkpoint" / "model.safetensors").read_bytes() == before
    assert (out / "command.txt").read_text() == commands
    assert _meta(out)["step"] == 64


def test_overwrite_allows_it(run):
    out = run()
    assert main([*BASE, *SMALL, "--steps", "32", "--out", str(out), "--overwrite"]) == 0
    assert _meta(out)["step"] == 32  # a new run from step 0
    assert len((out / "command.txt").read_text().splitlines()) == 2


def test_a_killed_save_that_left_only_the_old_checkpoint_counts(run, capsys):
    out = run()
    (out / "checkpoint").rename(out / ".checkpoint.old-1234")
    err = _fails([*BASE, *SMALL, "--out", str(out)], capsys)
    assert "already holds a checkpoint" in err


def test_resuming_another_checkpoint_into_a_folder_with_one_is_refused(run, capsys):
    source, target = run("default"), run("dense")
    err = _fails([*BASE, "--resume", str(source), "--out", str(target), "--steps", "80"], capsys)
    assert "already holds a checkpoint" in err and "resuming another checkpoint" in err
    assert _meta(target)["step"] == 64


def test_a_folder_without_a_checkpoint_is_fine(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([*BASE, *SMALL, "--steps", "16", "--out", str(out)]) == 0
    assert (out / "notes.txt").read_text() == "mine"


def test_resume_without_task_flags_keeps_the_checkpoint_env_settings(run):
    out = run("dense")
    saved = _meta(out)["env_kwargs"]
    assert saved["density"] == 80.0 and saved["num_background_buildings"] == 4
    # no --density: the flag's default (40) does not replace the checkpoint's 80
    assert main([*BASE, "--resume", str(out), "--out", str(out), "--steps", "80"]) == 0
    assert _meta(out)["env_kwargs"] == saved and _meta(out)["step"] == 80


def test_resume_with_the_first_command_line_is_allowed(run):
    out = run("dense")
    args = [*BASE, *SMALL, *DENSE, "--resume", str(out), "--out", str(out), "--steps", "80"]
    assert main(args) == 0
    assert _meta(out)["env_kwargs"]["density"] == 80.0


@pytest.mark.parametrize(
    ("name", "flags", "listed"),
    [
        ("default", ["--density", "80"], "--density: 40.0 -> 80.0"),
        ("dense", ["--density", "40"], "--density: 80.0 -> 40.0"),  # the default, but given
        ("default", ["--randomize-density"], "--randomize-density: False -> True"),
        ("dense", ["--env-set", "num_background_buildings=6"],
         "--env-set num_background_buildings: 4 -> 6"),
    ],
)  # fmt: skip
def test_resume_with_changed_env_settings_is_refused_unless_allowed(
    run, name, flags, listed, capsys
):
    out = run(name)
    args = [*BASE, *flags, "--resume", str(out), "--out", str(out), "--steps", "80"]
    err = _fails(args, capsys)
    assert "the env settings differ from the checkpoint's" in err and listed in err, err
    assert "--allow-config-change" in err
    assert err.count("->") == 1  # unchanged settings are not listed
    assert _meta(out)["step"] == 64 and len((out / "command.txt").read_text().splitlines()) == 1
    assert main([*args, "--allow-config-change"]) == 0
    assert _meta(out)["step"] == 80


def test_allowed_change_is_recorded_with_the_checkpoint(run):
    out = run("default")
    args = [*BASE, "--density", "60", "--resume", str(out), "--out", str(out), "--steps", "80"]
    assert main([*args, "--allow-config-change"]) == 0
    assert _meta(out)["env_kwargs"]["density"] == 60.0
