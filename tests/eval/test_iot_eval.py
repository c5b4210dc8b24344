"""The IoT protocol and its CLI: per-layout means, the JSON schema, reports, bad input."""

from __future__ import annotations

import json

import pytest
import torch

from uavrl.cli import main
from uavrl.controllers.iot_planner import IoTPlannerPolicy
from uavrl.core.seeding import evaluation_seed
from uavrl.eval.iot_collection import (
    PLANNER_LABEL,
    REFERENCE_LABEL,
    IoTEvalConfig,
    evaluate_grid,
    evaluate_layouts,
    evaluate_reference,
    evaluation_scenes,
    layout_seed,
    run_layout,
    share_of_reference,
    write_report,
)
from uavrl.tasks.iot_collection import IoTCollectionEnv


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class StraightGreedy:
    """Fly straight to the destination (zero path) with the env's greedy allocation."""

    def initial_state(self, n):
        return None

    def act(self, obs, state):
        return torch.zeros(obs.shape[0], 2), state


def test_layout_means_equal_a_plain_loop_over_episodes():
    """The protocol's mean equals the mean of each row's own first episode, stepped by hand."""
    episodes = 3
    result = run_layout(StraightGreedy(), {"allocation_mode": "greedy"}, "A", episodes)
    env = IoTCollectionEnv(num_envs=episodes, layout="A", allocation_mode="greedy")
    env.reset(seed=layout_seed("A"))
    fractions = [None] * episodes
    for _ in range(env.config.max_steps + 1):
        _, _, _, _, info = env.step(torch.zeros(episodes, 2))
        if "episode" in info:
            for row in info["_episode"].nonzero().flatten().tolist():
                if fractions[row] is None:
                    fractions[row] = float(info["episode"]["data_fraction"][row])
        if all(f is not None for f in fractions):
            break
    assert result.means["data_fraction"] == pytest.approx(sum(fractions) / episodes, rel=1e-6)
    assert result.means["reached_destination"] == 1.0  # straight flight always arrives
    # the first episode's path starts at the start corner and ends within the destination radius
    assert result.path[0] == pytest.approx(list(env.config.start))
    end = torch.tensor(result.path[-1])
    assert float((end - torch.tensor(env.config.destination)).norm()) < 100.0


def test_evaluation_is_reproducible_and_uses_evaluation_seeds():
    assert layout_seed("A") >= 1_000_000 and len({layout_seed(x) for x in "ABCD"}) == 4
    config = IoTEvalConfig(layouts=("C",), episodes=2)
    first = evaluate_layouts(IoTPlannerPolicy(), {}, config, progress=False)
    second = evaluate_layouts(IoTPlannerPolicy(), {}, config, progress=False)
    assert first["C"].means == second["C"].means


def test_bad_eval_config_names_the_problem():
    with pytest.raises(ValueError, match="unknown layout 'E'"):
        IoTEvalConfig(layouts=("A", "E")).validate()
    with pytest.raises(ValueError, match="episodes"):
        IoTEvalConfig(episodes=0).validate()
    with pytest.raises(ValueError, match="reference must be one of none, optimised"):
        IoTEvalConfig(reference="best").validate()
    with pytest.raises(ValueError, match="reference_generations"):
        IoTEvalConfig(reference_generations=0).validate()


def test_the_lines_layouts_keep_their_evaluation_seeds():
    """The families' seeds come after A-D and random, so the line's tables do not move."""
    for index, layout in enumerate(("A", "B", "C", "D", "random")):
        assert layout_seed(layout) == evaluation_seed("iot", 1000 * index)
    families = ("uniform", "clustered", "line", "s-curve", "arc", "ring")
    seeds = {layout_seed(x) for x in ("A", "B", "C", "D", "random", *families)}
    assert len(seeds) == 11


def test_the_reference_row_flies_the_optimised_schedules_on_the_evaluation_scenes(tmp_path):
    config = IoTEvalConfig(layouts=("ring",), episodes=3, reference="optimised",
                           reference_generations=1)  # fmt: skip
    reference = evaluate_reference({}, config, progress=False, cache_dir=tmp_path)["ring"]
    [file] = tmp_path.glob("*.json")
    stored = json.loads(file.read_text())
    # flown by run_layout on the protocol's scenes = flown in the search's own batch
    assert reference.data_fractions == pytest.approx(stored["data_fraction"], abs=1e-6)
    assert share_of_reference(reference, reference) == 1.0
    quality = reference.reference
    assert quality["scenes"] == 3 and quality["feasible"] == 3 and quality["cached"] is False
    assert quality["beats_planner"] + quality["ties_planner"] <= 3
    positions, _ = evaluation_scenes({}, "ring", 3)
    assert torch.equal(torch.tensor(reference.devices)[:, :2], positions[0])
    again = evaluate_reference({}, config, progress=False, cache_dir=tmp_path)["ring"]
    assert again.reference["cached"] is True
    assert again.data_fractions == reference.data_fractions


def test_cli_eval_with_the_reference_reports_every_method_as_a_share_of_it(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setenv("UAVRL_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "report"
    assert main(["eval", "iot-collection", "--policy", "planner", "--layouts", "A,ring",
                 "--episodes", "2", "--reference", "optimised", "--reference-generations",
                 "1", "--out", str(out)]) == 0  # fmt: skip
    text = (out / "report.md").read_text()
    assert "% of the optimised reference" in text and "ring (held out)" in text
    payload = json.loads((out / "results.json").read_text())
    assert list(payload["methods"]) == [REFERENCE_LABEL, "planner (TSP + greedy)"]
    planner = payload["methods"]["planner (TSP + greedy)"]["layouts"]["ring"]
    reference = payload["methods"][REFERENCE_LABEL]["layouts"]["ring"]
    ratios = [p / r for p, r in zip(planner["data_fractions"], reference["data_fractions"],
                                    strict=True)]  # fmt: skip
    assert planner["share_of_reference"] == pytest.approx(sum(ratios) / 2)
    assert reference["share_of_reference"] == 1.0
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header.endswith(",share_of_reference")
    assert len(list((tmp_path / "cache" / "iot_reference").glob("*.json"))) == 2


def test_smoke_report_files(tmp_path):
    config = IoTEvalConfig(layouts=("A", "D"), episodes=2)
    results = {"planner": evaluate_layouts(IoTPlannerPolicy(), {}, config, progress=False)}
    report = write_report(results, tmp_path, sweeps={"num_channels": {1: 1e8, 2: 2e8}})
    assert report.is_file()
    for name in ("results.csv", "results.json", "data_per_layout.png", "flight_paths.png"):
        assert (tmp_path / name).stat().st_size > 0
    payload = json.loads((tmp_path / "results.json").read_text())
    assert set(payload["methods"]["planner"]["layouts"]) == {"A", "D"}


def test_cli_eval_json_schema(capsys):
    assert main(["eval", "iot-collection", "--policy", "planner", "--layouts", "A,B",
                 "--episodes", "2", "--json"]) == 0  # fmt: skip
    payload = json.loads(capsys.readouterr().out)
    for layout in ("A", "B"):
        means = payload["layouts"][layout]
        for key in ("data_fraction", "energy_used_j", "reached_destination"):
            assert isinstance(means[key], float)
        assert 0.0 < means["data_fraction"] <= 1.0


@pytest.mark.parametrize(
    "args, message",
    [
        (["eval", "iot-collection", "--policy", "planner", "--layouts", "A,Q"], "unknown layout"),
        (["eval", "iot-collection", "--policy", "planner", "--episodes", "0"], "episodes"),
        (["eval", "iot-collection", "--policy", "planner", "--reference", "x"], "--reference"),
        (["eval", "iot-collection", "--policy", "shipped:nope"], "no shipped policy 'nope'"),
        (["train", "iot-collection", "--algo", "ppo"], "unknown algorithm 'ppo' for iot"),
        (["train", "iot-collection", "--algo", "lstm-hppo", "--num-devices", "0"], "num_devices"),
        (["train", "iot-collection", "--algo", "lstm-hppo", "--num-channels", "0"], "num_channels"),
        (["train", "iot-collection", "--algo", "mlp-hppo", "--layout", "Z"], "layout"),
        (
            ["train", "iot-collection", "--algo", "mlp-hppo", "--env-set", "nope=1"],
            "no field 'nope'",
        ),
        (
            ["train", "iot-collection", "--algo", "mlp-hppo", "--env-set", "energy_penalty=x"],
            "bad value 'x' for energy_penalty",
        ),
    ],
)
def test_bad_arguments_exit_2(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_urban_pursuit_checkpoint_is_refused_for_iot(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "iot-collection", "--policy", "shipped:ddpg-sensing", "--episodes", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "'shipped:ddpg-sensing' was trained on uavrl/UrbanPursuit-v0, not" in err
    assert "uavrl/IoTCollection-v0" in err


def test_the_grid_flies_the_planner_and_the_reference_in_every_cell(tmp_path):
    config = IoTEvalConfig(episodes=2, grid=True, grid_layout="line", grid_devices=(4,),
                           grid_channels=(1, 2), reference_generations=1)  # fmt: skip
    grid = evaluate_grid(config, progress=False, cache_dir=tmp_path)
    assert list(grid) == [(4, 1), (4, 2)]
    for (n, k), cell in grid.items():
        reference, planner = cell[REFERENCE_LABEL], cell[PLANNER_LABEL]
        assert reference.config.num_devices == n and reference.config.num_channels == k
        assert len(reference.devices) == n
        # the planner and the reference fly the same scenes
        assert reference.devices == planner.devices
    report = write_report({"planner": {"A": grid[(4, 1)][PLANNER_LABEL]}}, tmp_path / "r",
                          grid=grid, grid_layout="line")  # fmt: skip
    assert (tmp_path / "r" / "devices_x_channels.png").stat().st_size > 0
    share = share_of_reference(grid[(4, 2)][PLANNER_LABEL], grid[(4, 2)][REFERENCE_LABEL])
    assert "| 4 | " in report.read_text() and f"{100 * share:.1f}" in report.read_text()
    cells = json.loads((tmp_path / "r" / "results.json").read_text())["grid"]["cells"]
    assert cells[1]["methods"][PLANNER_LABEL]["share_of_reference"] == pytest.approx(share)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"grid_layout": "hex"}, "unknown grid_layout 'hex'"),
        ({"grid_devices": ()}, "grid_devices must be a non-empty list"),
        ({"grid_channels": (0, 2)}, r"grid_channels must be .* in \[1, 32\]"),
    ],  # fmt: skip
)
def test_bad_grid_settings_name_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        IoTEvalConfig(**fields).validate()
