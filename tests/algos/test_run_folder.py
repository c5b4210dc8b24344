"""A training run's folder is append-only history (issue 12): ``--resume`` into the same
``--out`` keeps ``progress.csv``'s rows up to the checkpoint and adds a line to
``command.txt``; a resume that would train nothing or silently change the config is refused;
a killed save's temporaries are cleaned up; a ``config.json`` that does not match its weights
is refused before any network is built."""

from __future__ import annotations

import csv
import json
import re
import shutil
from pathlib import Path

import pytest

from uavrl.algos.checkpoint import (
    CheckpointError,
    check_config_fits_weights,
    load_policy,
    recover_checkpoint,
)
from uavrl.cli import main

RESUME = ["train", "urban-pursuit", "--algo", "ddpg", "--num-envs", "2"]
TRAIN = [*RESUME, "--preset", "paper"]
FIRST = [
    "--steps", "64", "--seed", "7", "--no-progress",
    "--set", "learning_starts=16", "--set", "batch_size=8", "--set", "log_every=16",
    "--set", "checkpoint_every=32", "--set", "actor_hidden=16,16",
    "--set", "critic_hidden=16,16",
]  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    assert main([*TRAIN, *FIRST, "--out", str(out)]) == 0
    return out


@pytest.fixture
def run(trained, tmp_path) -> Path:
    copy = tmp_path / "run"
    shutil.copytree(trained, copy)
    return copy


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "progress.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _step(out: Path) -> int:
    return json.loads((out / "checkpoint" / "config.json").read_text())["step"]


def _fails(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    return capsys.readouterr().err


def test_resume_keeps_history_and_drops_rows_past_the_checkpoint(run):
    before = _rows(run)
    assert [int(float(r["step"])) for r in before] == [16, 32, 48, 64]
    assert _step(run) == 64
    # A run killed after its last checkpoint logged rows past it and left a half save.
    with open(run / "progress.csv", "a", newline="") as handle:
        handle.write("80,1.0,1.0,0\n96,2.0")  # the last line torn
    (run / ".checkpoint.tmp-deadbeef").mkdir()
    (run / ".checkpoint.tmp-deadbeef" / "model.safetensors").write_bytes(b"half")

    assert main([*RESUME, "--resume", str(run), "--out", str(run), "--steps", "96",
                 "--no-progress"]) == 0  # fmt: skip

    after = _rows(run)
    assert after[: len(before)] == before  # the first run's rows, unchanged
    assert [int(float(r["step"])) for r in after] == [16, 32, 48, 64, 80, 96]
    assert _step(run) == 96
    assert not list(run.glob(".checkpoint.*"))
    lines = (run / "command.txt").read_text().splitlines()
    assert len(lines) == 2
    for line, flag in zip(lines, ["--seed", "--resume"], strict=True):
        assert re.match(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ  uavrl train urban-pursuit", line)
        assert flag in line


def test_resume_keeps_the_checkpoint_config_without_config_flags(run):
    assert main([*RESUME, "--resume", str(run), "--out", str(run), "--steps", "80",
                 "--no-progress"]) == 0  # fmt: skip
    config = json.loads((run / "checkpoint" / "config.json").read_text())["config"]
    assert config["seed"] == 7 and config["batch_size"] == 8 and config["steps"] == 80


@pytest.mark.parametrize("steps", [None, "64", "32"])
def test_resume_that_would_train_nothing_is_refused(run, steps, capsys):
    extra = [] if steps is None else ["--steps", steps]
    err = _fails([*RESUME, "--resume", str(run), "--out", str(run), *extra], capsys)
    assert "--steps" in err and "is at step 64" in err
    assert len((run / "command.txt").read_text().splitlines()) == 1  # nothing was run


def test_resume_with_the_first_command_line_is_allowed(run):
    """The first run's command with --resume and a larger --steps: the same config."""
    assert main([*TRAIN, *FIRST, "--out", str(run), "--resume", str(run), "--steps", "80"]) == 0
    assert _step(run) == 80


@pytest.mark.parametrize("preset", [None, "paper"])
def test_resume_with_a_changed_config_is_refused_unless_allowed(run, preset, capsys):
    first = [*TRAIN, *FIRST] if preset else [*RESUME, "--no-progress"]
    args = [*first, "--set", "batch_size=4", "--resume", str(run), "--out", str(run),
            "--steps", "80"]  # fmt: skip
    err = _fails(args, capsys)
    assert "--resume" in err and "batch_size: 8 -> 4" in err and "--allow-config-change" in err
    assert "seed" not in err.split("(")[1].split(")")[0]  # unchanged fields are not listed
    assert _step(run) == 64
    assert main([*args, "--allow-config-change"]) == 0
    config = json.loads((run / "checkpoint" / "config.json").read_text())["config"]
    assert config["batch_size"] == 4 and _step(run) == 80


def test_resume_of_a_weights_only_snapshot_is_refused(run, tmp_path, capsys):
    snapshot = tmp_path / "snap"
    shutil.copytree(run / "checkpoint", snapshot)
    (snapshot / "train_state.pt").unlink()
    err = _fails([*RESUME, "--resume", str(snapshot), "--out", str(run), "--steps", "96"], capsys)
    assert "train_state.pt" in err


def test_recover_checkpoint_after_a_kill_between_the_renames(run):
    """save_checkpoint renames the old checkpoint aside, then the new one into place; a kill
    in between leaves only ``.checkpoint.old-*``: recovery puts it back."""
    ckpt = run / "checkpoint"
    ckpt.rename(run / ".checkpoint.old-0badc0de")
    (run / ".checkpoint.tmp-0badf00d").mkdir()
    removed = recover_checkpoint(ckpt)
    assert [p.name for p in removed] == [".checkpoint.tmp-0badf00d"]
    assert (ckpt / "config.json").is_file() and not list(run.glob(".checkpoint.*"))
    load_policy(ckpt)


def test_config_with_huge_layers_is_refused_before_allocating(run, capsys):
    """hidden sizes of 10**6 would be a 4 TB layer: the shapes are checked against the
    safetensors header first, on the meta device."""
    file = run / "checkpoint" / "config.json"
    meta = json.loads(file.read_text())
    meta["config"]["actor_hidden"] = [10**6, 10**6]
    file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match the config"):
        load_policy(run / "checkpoint")
    err = _fails(["eval", "urban-pursuit", "--policy", str(run), "--rounds", "1"], capsys)
    assert "actor" in err and "(1000000," in err and "do not match the config" in err


def test_check_config_fits_weights_passes_a_matching_config(run):
    from uavrl.algos import ddpg
    from uavrl.algos.checkpoint import load_checkpoint_metadata, load_config

    ckpt = run / "checkpoint"
    meta = load_checkpoint_metadata(ckpt)
    config = load_config(ckpt)
    check_config_fits_weights(
        lambda: ddpg.make_policy(meta["obs_dim"], meta["act_dim"], config).modules(), ckpt
    )


def test_resume_with_another_preset_is_refused(run, capsys):
    err = _fails([*RESUME, "--preset", "tuned", "--resume", str(run), "--steps", "96"], capsys)
    assert "the config differs from the checkpoint's" in err and "batch_size" in err


def test_checkpoint_json_is_strict(tmp_path):
    """A NaN in the recorded env kwargs would be written as a bare ``NaN`` (not JSON): the
    save refuses it before writing anything, and a run refuses it before training."""
    import math

    from torch import nn

    from uavrl.algos.checkpoint import save_checkpoint
    from uavrl.algos.ddpg import DDPGConfig
    from uavrl.algos.training import TrainingRun

    with pytest.raises(ValueError, match="NaN or inf"):
        save_checkpoint(
            tmp_path / "ckpt", algo="ddpg", config=DDPGConfig(), modules={"m": nn.Linear(1, 1)},
            obs_dim=1, act_dim=1, step=0, env_kwargs={"wind": math.nan},
        )  # fmt: skip
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="JSON-serialisable"):
        TrainingRun(
            algo="ddpg", config=DDPGConfig(), obs_dim=1, act_dim=1, num_envs=1, start_step=0,
            total_steps=1, log_every=1, checkpoint_every=0, out_dir=tmp_path / "run",
            progress=False, env_id=None, env_kwargs={"wind": math.inf},
        )  # fmt: skip


def test_run_logger_keeps_rows_when_a_resumed_run_widens_the_header(tmp_path):
    """Rows up to the resume step survive a rewrite with new columns (episode metrics that
    first appear after the resume); the rows past it are gone."""
    from uavrl.algos.logger import RunLogger

    first = RunLogger(tmp_path, tensorboard=False)
    for step in (10, 20, 30):
        first.log({"step": step, "loss": step / 10})
    first.close()
    resumed = RunLogger(tmp_path, tensorboard=False, keep_until=20)
    assert [r["step"] for r in resumed.kept_rows] == ["10", "20"]
    resumed.log({"step": 30, "loss": 0.5, "episode_success": 1.0})
    resumed.log({"step": 40, "loss": 0.25})
    resumed.close()
    rows = _rows(tmp_path)
    assert [(r["step"], r["loss"], r["episode_success"]) for r in rows] == [
        ("10", "1.0", ""), ("20", "2.0", ""), ("30", "0.5", "1.0"), ("40", "0.25", ""),
    ]  # fmt: skip
    assert resumed.rows[0]["step"] == 30 and len(resumed.rows) == 2
    assert not (tmp_path / ".progress.csv.tmp").exists()


def test_resume_into_another_folder_carries_the_history(run, tmp_path):
    other = tmp_path / "continued"
    assert main([*RESUME, "--resume", str(run), "--out", str(other), "--steps", "96",
                 "--no-progress"]) == 0  # fmt: skip
    assert [int(float(r["step"])) for r in _rows(other)] == [16, 32, 48, 64, 80, 96]
    assert len((other / "command.txt").read_text().splitlines()) == 2
    assert _rows(run)[-1]["step"] == "64" and _step(run) == 64  # the source is untouched
