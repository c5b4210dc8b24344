"""The ``uavrl`` command: JSON outputs and exit status 2 with a clear message on bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from uavrl.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "uavrl.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "urban-pursuit", "--algo", "a2c"], "unknown algorithm 'a2c'"),
        (["train", "urban-pursuit", "--algo", "ddpg", "--preset", "fast"], "unknown preset"),
        (["train", "city", "--algo", "ddpg"], "invalid choice: 'city'"),
        (["train", "urban-pursuit", "--algo", "ddpg", "--density", "150"], "--density"),
        (
            ["train", "urban-pursuit", "--algo", "ddpg", "--seed", "1000001"],
            "reserved for evaluation",
        ),
        (
            ["train", "urban-pursuit", "--algo", "ddpg", "--set", "gama=0.9"],
            "no config field 'gama'",
        ),
        (["eval", "urban-pursuit", "--policy", "baseline", "--densities", "0,140"], "--densities"),
        (["eval", "urban-pursuit", "--policy", "shipped:nope"], "no shipped policy 'nope'"),
        (["eval", "urban-pursuit", "--policy", "/no/such/dir"], "neither a checkpoint"),
        (["bench", "env", "--task", "urban-pursuit", "--num-envs", "0"], "--num-envs"),
        (
            ["bench", "env", "--env-set", "compile_physic=true"],
            "UrbanPursuitConfig has no field 'compile_physic'",
        ),
        (["bench", "env", "--env-set", "compile_physics=yes"], "bad value 'yes'"),
        (["bench", "env", "--env-set", "density=150", "--num-envs", "2"], "density"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_corrupt_policy_file_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(SystemExit) as exc:
        main(["eval", "urban-pursuit", "--policy", str(tmp_path), "--rounds", "1", "--trials", "1"])
    assert exc.value.code == 2
    assert "config.json" in capsys.readouterr().err


def test_eval_json_has_the_success_per_20_summary():
    proc = run_cli(
        "eval", "urban-pursuit", "--policy", "baseline", "--densities", "0,100",
        "--rounds", "2", "--trials", "5", "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    summary = payload["success_per_20"]
    assert set(summary) == {"0", "100"}
    for stats in summary.values():
        assert set(stats) == {"max", "mean", "median", "min"}
        assert stats["min"] <= stats["median"] <= stats["max"]
        assert 0 <= stats["min"] and stats["max"] <= 5


def test_bench_env_json():
    proc = run_cli(
        "bench", "env", "--task", "urban-pursuit", "--num-envs", "8", "--seconds", "0.5", "--json"
    )
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload["task"] == "urban-pursuit" and payload["num_envs"] == 8
    assert payload["steps_per_second"] > 0 and payload["peak_rss_mb"] > 0


def test_smoke_bench_env_with_a_task_option(capsys):
    """--env-set sensing=false measures the linear env (that the values reach the env is shown
    by the env's own density error in the bad-argument cases)."""
    code = main(
        ["bench", "env", "--task", "urban-pursuit", "--num-envs", "2", "--seconds", "0.2",
         "--env-set", "sensing=false", "--json"]
    )  # fmt: skip
    assert code == 0
    assert json.loads(capsys.readouterr().out)["num_envs"] == 2


def test_help_config_lists_field_docstrings(capsys):
    assert main(["train", "urban-pursuit", "--algo", "ddpg", "--help-config"]) == 0
    out = capsys.readouterr().out
    assert "gamma" in out and "Discount factor" in out


def test_smoke_train_writes_a_loadable_checkpoint(tmp_path):
    out = tmp_path / "run"
    code = main(
        ["train", "urban-pursuit", "--algo", "ddpg", "--preset", "paper", "--steps", "256",
         "--num-envs", "4", "--out", str(out), "--no-progress", "--set", "learning_starts=128",
         "--set", "batch_size=32"]
    )  # fmt: skip
    assert code == 0
    assert (out / "checkpoint" / "config.json").is_file()
    assert (out / "progress.csv").is_file()
    assert (
        main(
            [
                "eval",
                "urban-pursuit",
                "--policy",
                str(out),
                "--densities",
                "0",
                "--rounds",
                "1",
                "--trials",
                "2",
            ]
        )
        == 0
    )


def test_trim_json_matches_the_published_aerosonde_trim():
    proc = run_cli("trim", "--aircraft", "aerosonde", "--airspeed", "25", "--json")
    assert proc.returncode == 0, proc.stderr
    trim = json.loads(proc.stdout)
    # Beard & McLain, Aerosonde at 25 m/s (shared/reference/fixed_wing_aerosonde.md).
    assert abs(trim["alpha"] - 0.0500) < 0.002
    assert abs(trim["elevator"] - -0.124778) < 0.005
    assert abs(trim["throttle"] - 0.676752) < 0.01
    assert trim["modes"]["spiral"]["real"] > 0
    assert all(mode["imag"] >= 0 for mode in trim["modes"].values())


def test_trim_unknown_aircraft_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["trim", "--aircraft", "cessna"])
    assert exc.value.code == 2
    assert "cessna" in capsys.readouterr().err


def test_unknown_hitl_mode_exits_2_before_evaluating(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "urban-pursuit", "--policy", "baseline", "--hitl", "human"])
    assert exc.value.code == 2
    assert "unknown --hitl 'human'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "devices", "layout"),
    [([], 20, "families"), (["--num-devices", "12", "--layout", "ring"], 12, "ring")],
)
def test_a_recipes_env_kwargs_beat_the_flags_defaults_and_given_flags_beat_the_recipe(
    tmp_path, flags, devices, layout
):
    """``--algo iot-set`` trains on 20 device slots and the training families although the
    task flags default to 10 devices and the mixed layout; flags given on the line win."""
    out = tmp_path / "run"
    args = ["train", "iot-collection", "--algo", "iot-set", "--steps", "64", "--num-envs", "4",
            "--out", str(out), "--no-progress", "--set", "rollout_steps=16"]  # fmt: skip
    assert main([*args, *flags]) == 0
    saved = json.loads((out / "checkpoint" / "config.json").read_text())["env_kwargs"]
    assert saved["num_devices"] == devices and saved["layout"] == layout
    assert saved["min_devices"] == 5 and saved["num_channels"] == 5 and saved["min_channels"] == 1


def test_an_hppo_run_resumes_with_its_first_command_line(tmp_path):
    """HPPO's config gets its action sizes from the env; the first command line (preset and
    --set given) with --resume and more steps must match the checkpoint's config."""
    out = tmp_path / "run"
    first = ["train", "iot-collection", "--algo", "lstm-hppo", "--preset", "set",
             "--num-devices", "6", "--env-set", "count_features=true", "--num-envs", "4",
             "--no-progress", "--set",
             "rollout_steps=16", "--out", str(out)]  # fmt: skip
    assert main([*first, "--steps", "64"]) == 0
    assert main([*first, "--steps", "128", "--resume", str(out)]) == 0
    saved = json.loads((out / "checkpoint" / "config.json").read_text())
    assert saved["step"] == 128 and saved["config"]["num_choices"] == 6
    assert saved["config"]["set_encoder"] is True
