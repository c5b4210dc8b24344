"""``uavrl reproduce``: trials over seeds on the local pool and on a local Ray runtime (2 CPUs,
loopback), resume without rerunning finished trials, failures reported, bad input refused.

The trials are the IoT line's LSTM-HPPO recipe at a tiny budget (one update of 16 x 4 steps)
evaluated on one episode of layout A: a few seconds each."""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
from pathlib import Path

import pytest

from uavrl.scale import reproduce as rep
from uavrl.scale.backends import RayBackend, Resources, check_address
from uavrl.scale.stats import mean_ci, t_quantile_975

LINE = "iot-collection"
KEY = "layouts/A/data_fraction"
TINY = dict(
    line=LINE,
    budget_steps=64,
    num_envs=4,
    sets=("rollout_steps=16",),
    eval_args="--layouts A --episodes 1",
    cpus=2,
    progress=False,
)


def _values(outcome: dict) -> dict[int, float]:
    """Seed -> the layout-A data fraction of every finished trial in ``outcome``'s report."""
    summary = json.loads((Path(outcome["report"]).parent / "summary.json").read_text())
    line = summary["lines"][LINE]
    head = next(h for h in line["headline"] if h["key"] == KEY)
    return dict(zip(line["seeds"], head["values"], strict=True))


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """``--seeds 2`` on the local backend (a spawn process pool)."""
    out = tmp_path_factory.mktemp("local")
    return out, rep.reproduce(rep.ReproduceOptions(seeds=2, out=str(out), **TINY))


@pytest.fixture(scope="module")
def ray_runs(tmp_path_factory, ray_runtime):
    """On the local Ray runtime, into one ``--out``: ``--seeds 1``, then ``--seeds 2`` with a
    third trial that fails, then ``--seeds 2`` once more; result files' mtimes after each."""
    out = tmp_path_factory.mktemp("ray")

    def add_failing(specs):
        broken = {**specs[0], "id": "broken-trial", "dir": str(out / "trials" / "broken")}
        return [*specs, {**broken, "fail": "boom"}]

    def mtimes():
        return {p.parent.name: p.stat().st_mtime_ns for p in out.glob("trials/*/result.json")}

    ray_tiny = {**TINY, "backend": "ray"}
    first = rep.reproduce(rep.ReproduceOptions(seeds=1, out=str(out), **ray_tiny))
    mtimes_first = mtimes()
    second = rep.reproduce(
        rep.ReproduceOptions(seeds=2, out=str(out), **ray_tiny), specs_hook=add_failing
    )
    mtimes_second = mtimes()
    second["report_text"] = Path(second["report"]).read_text()
    third = rep.reproduce(rep.ReproduceOptions(seeds=2, out=str(out), **ray_tiny))
    return out, (first, second, third), (mtimes_first, mtimes_second)


def test_local_run_writes_report_with_interval(local_run):
    out, outcome = local_run
    assert outcome["failed"] == {}
    for name in ("report.md", "summary.csv", "summary.json", f"{LINE}.png"):
        assert (out / name).is_file(), name
    values = _values(outcome)
    assert sorted(values) == [1, 2]
    assert all(0.0 <= v <= 100.0 for v in values.values())
    summary = json.loads((out / "summary.json").read_text())
    head = next(h for h in summary["lines"][LINE]["headline"] if h["key"] == KEY)
    expected = mean_ci(list(values.values()))
    assert head["mean"] == pytest.approx(expected["mean"])
    if expected["std"] > 0:
        assert head["half_width"] == pytest.approx(12.706 * expected["std"] / math.sqrt(2))
    report = (out / "report.md").read_text()
    assert "Student-t" in report and "| data collected % layout A |" in report
    assert "97.2" in report  # the current table's number beside ours


def test_ray_backend_gives_the_local_numbers(local_run, ray_runs):
    _, (_, second, _), _ = ray_runs
    assert _values(second) == _values(local_run[1])  # same seeds, same numbers, bit for bit


def test_interrupted_reproduce_resumes_without_rerunning(ray_runs):
    _, (first, second, third), (mtimes_first, mtimes_second) = ray_runs
    (seed1,) = first["ran"]
    assert second["skipped"] == [seed1]
    assert sorted(second["ran"]) == sorted(["broken-trial", *(set(mtimes_second) - {seed1})])
    assert mtimes_second[seed1] == mtimes_first[seed1]  # never written again
    assert third["ran"] == [] and sorted(third["skipped"]) == sorted(mtimes_second)
    assert _values(third) == _values(second)


def test_a_failing_trial_is_reported_and_does_not_stop_the_others(ray_runs, ray_runtime):
    out, (_, second, _), _ = ray_runs
    assert second["failed"] == {"broken-trial": "RuntimeError: boom"}
    assert len(_values(second)) == 2  # both seeds finished beside it
    error = json.loads((out / "trials" / "broken" / "error.json").read_text())
    assert "RuntimeError: boom" in error["traceback"]
    assert "`broken-trial`: RuntimeError: boom" in second["report_text"]
    assert ray_runtime.is_initialized()  # a runtime the backend did not start is left running
    assert ray_runtime.get_runtime_context().gcs_address.startswith("127.0.0.1:")  # loopback


def test_eval_only_replicate_zero_is_uavrl_eval(ray_runtime, tmp_path):
    from uavrl.eval.policies import resolve_policy
    from uavrl.tasks.registry import get_task

    options = rep.ReproduceOptions(
        line=LINE, seeds=2, eval_only=True, eval_args="--layouts A --episodes 1",
        cpus=2, out=str(tmp_path), progress=False, backend="ray",
    )  # fmt: skip
    values = _values(rep.reproduce(options))
    protocol = get_task(LINE).evaluation_protocol()
    config = rep._protocol_config(LINE, "--layouts A --episodes 1", "cpu")
    resolved = resolve_policy("shipped:lstm-hppo", LINE)
    direct = protocol.to_json(protocol.evaluate(resolved, config, False), config)
    assert values[0] == pytest.approx(100 * direct["methods"][resolved.label]["layouts"]["A"][
        "data_fraction"], abs=1e-9)  # fmt: skip
    assert values[1] != values[0]  # replicate 1 flies other scenes


# ---------------------------------------------------------------------- bad input
def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="uavrl")
    rep.add_reproduce_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["reproduce", *argv])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["nope"], "unknown line 'nope'; known: urban-pursuit, attitude-tracking, runway-"),
        ([LINE, "--seeds", "0"], "--seeds must be in [1, 100]"),
        ([LINE, "--eval-only", "--seeds", "11"], "--seeds must be in [1, 10]"),
        ([LINE, "--budget-steps", "0"], "--budget-steps must be >= 1"),
        (["attitude-tracking", "--eval-only"], "ships no trained policy yet"),
        ([LINE, "--eval-args", "--rounds 2"], "--eval-args: --rounds 2 is not a flag"),
        ([LINE, "--eval-args", "--episodes 0"], "--eval-args: episodes must be"),
        ([LINE, "--set", "nope=1"], "--set: hppo has no config field 'nope'"),
        ([LINE, "--address", "auto"], "--address joins a Ray cluster; use it with --backend ray"),
        ([LINE, "--cpus", "1", "--cpus-per-trial", "2"], "no trial could ever be scheduled"),
        ([LINE, "--device", "nope"], "--device"),
        ([LINE, "--backend", "ray", "--address", "127.0.0.1:1"], "no Ray head reachable"),
    ],
)
def test_bad_input_is_a_clear_value_error(argv, message, tmp_path):
    args = _parse([*argv, "--out", str(tmp_path)])
    with pytest.raises(ValueError, match=None) as info:
        args.func(args)
    assert message in str(info.value)
    assert not (tmp_path / "trials").exists()  # refused before any trial


def test_help_texts_format(capsys):
    from uavrl.scale.sweep import add_sweep_parser

    parser = argparse.ArgumentParser(prog="uavrl")
    sub = parser.add_subparsers(dest="command", required=True)
    rep.add_reproduce_parser(sub)
    add_sweep_parser(sub)
    for argv in (["--help"], ["reproduce", "--help"], ["sweep", "--help"]):
        with pytest.raises(SystemExit):
            parser.parse_args(argv)
    assert "95 % CI" in capsys.readouterr().out


def test_unreachable_address_is_refused_quickly():
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(ValueError, match=f"--address 127.0.0.1:{port}: no Ray head reachable"):
        check_address(f"127.0.0.1:{port}")
    with pytest.raises(ValueError, match="--address must be auto or HOST:PORT"):
        check_address("somewhere")


def test_ray_backend_without_ray_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ValueError, match=r'pip install "uavrl\[ray\]"'):
        RayBackend(Resources(2))


# ---------------------------------------------------------------------- pieces
def test_t_interval_by_hand():
    stats = mean_ci([1.0, 2.0, 3.0])
    assert stats["mean"] == 2.0 and stats["std"] == pytest.approx(1.0)
    assert stats["half_width"] == pytest.approx(4.303 / math.sqrt(3))
    assert math.isnan(mean_ci([5.0])["half_width"]) and mean_ci([5.0])["mean"] == 5.0
    assert mean_ci([1.0, math.nan, 3.0])["n"] == 2
    assert t_quantile_975(35) == 2.042 and t_quantile_975(1000) == 1.960


def test_shifted_evaluation_seeds_restores_the_protocol():
    from uavrl.eval import iot_collection
    from uavrl.tasks.registry import get_task

    protocol = get_task(LINE).evaluation_protocol()
    before = iot_collection.layout_seed("A")
    with rep.shifted_evaluation_seeds(protocol, 2 * rep.EVAL_REPLICATE_STRIDE):
        assert iot_collection.layout_seed("A") == before + 20_000
    assert iot_collection.layout_seed("A") == before


def test_flatten_numbers_keeps_numbers_only():
    flat = rep.flatten_numbers({"a": {"b": 1, "c": [1, 2], "d": True, "e": None}, "f": 2.5})
    assert flat.keys() == {"a/b", "a/e", "f"} and math.isnan(flat["a/e"])


def test_all_with_eval_only_skips_lines_without_a_shipped_policy():
    lines, notes = rep.resolve_lines("all", eval_only=True)
    assert lines == ["urban-pursuit", "runway-landing", "iot-collection"]
    assert notes == ["attitude-tracking: skipped (--eval-only and no shipped policy)"]
    assert rep.resolve_lines("all", eval_only=False)[0] == [
        "urban-pursuit", "attitude-tracking", "runway-landing", "iot-collection"
    ]  # fmt: skip


def test_every_line_is_declared_by_its_task_and_names_what_exists():
    from uavrl.algos import ALGORITHMS
    from uavrl.eval.policies import shipped_names
    from uavrl.tasks.registry import all_tasks, get_task

    declared = [t.name for t in all_tasks() if t.reproduce is not None]
    assert rep.line_names() == declared == [t.name for t in all_tasks()]  # every line has one
    for name in declared:
        line = rep.line_recipe(name)
        assert line.recipe in get_task(name).recipes
        assert line.shipped is None or line.shipped in shipped_names(name)
        assert line.headline, name
        config = rep._train_config(name, 1, line.steps, ())  # the overrides are real fields
        algorithm = get_task(name).recipes[line.recipe].algorithm
        assert type(config) is type(ALGORITHMS[algorithm].make_config(None))
        if line.demonstrator is not None:
            assert get_task(name).find_baseline(line.demonstrator) is not None
    with pytest.raises(ValueError, match="unknown line 'nope'"):
        rep.line_recipe("nope")
