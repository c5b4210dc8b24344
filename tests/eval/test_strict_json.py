"""Every report a user reads is strict JSON (issue 12): a metric that is NaN (no episode
touched down, no target reached) or infinite is written as ``null``, never as the bare word
``NaN`` that ``json.loads`` accepts but ``jq``, ``JSON.parse`` and most readers refuse."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from uavrl.core.jsonio import finite_or_none, json_text, write_json


def _strict(path) -> object:
    """``path`` parsed by a reader that refuses NaN, Infinity and -Infinity."""

    def refuse(word):
        raise AssertionError(f"{path.name} holds the non-JSON constant {word}")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


def test_json_text_writes_non_finite_numbers_as_null():
    payload = {"a": math.nan, "b": [math.inf, 1.5, (-math.inf, 2)], "c": {"d": np.float64("nan")}}
    text = json_text(payload)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5, [None, 2]], "c": {"d": None}}
    assert finite_or_none({"x": (1.0, math.nan)}) == {"x": [1.0, None]}


def test_write_json_is_strict_and_ends_with_a_newline(tmp_path):
    path = write_json(tmp_path / "r.json", {"mean": math.nan, "n": 3})
    assert path.read_text().endswith("\n")
    assert _strict(path) == {"mean": None, "n": 3}


def test_json_text_still_refuses_what_json_cannot_hold():
    with pytest.raises(TypeError):
        json_text({"x": object()})


def test_cli_json_text_is_the_shared_one():
    import uavrl.cli

    assert uavrl.cli.json_text is json_text


def test_urban_pursuit_results_json_with_a_nan_metric(tmp_path):
    from uavrl.eval.urban_pursuit import DensityResult, write_report

    # A method that never reaches the target has no mean time to target.
    rows = [DensityResult(20, [0, 0], math.nan, math.nan, math.inf)]
    write_report({"never": rows}, tmp_path, trials=20)
    payload = _strict(tmp_path / "results.json")
    assert payload["methods"]["never"]["mean_time_to_target_s"]["20"] is None
    assert payload["methods"]["never"]["collision_rate"]["20"] is None


def test_runway_landing_results_json_when_no_episode_touches_down(tmp_path):
    from uavrl.eval.runway_landing import CaseResult, LandingEvalConfig, write_report

    n = 2
    metrics = {
        key: np.zeros(n)
        for key in ("success", "touchdown", "crash", "loss_of_control", "left_approach",
                    "envelope_violations")
    }  # fmt: skip
    metrics["crash"][:] = 1.0
    for key in ("lateral_error_m", "sink_rate_mps", "heading_error_deg",
                "distance_past_threshold_m"):  # fmt: skip
        metrics[key] = np.full(n, math.nan)  # not defined without a touchdown
    metrics["case"] = np.full(n, 2)
    paths = np.zeros((n, 4, 3))
    result = CaseResult("2", n, metrics, paths, [np.zeros((8, 8), np.uint8)])
    write_report({"crasher": {"2": result}}, LandingEvalConfig(cases=("2",), episodes=n), tmp_path)
    case = _strict(tmp_path / "results.json")["methods"]["crasher"]["cases"]["2"]
    assert case["lateral_error_m_median"] is None and case["crash_rate"] == 1.0


def test_iot_results_json_with_a_nan_mean(tmp_path):
    from uavrl.eval.iot_collection import METRICS, LayoutResult, write_report
    from uavrl.tasks.iot_collection import IoTCollectionConfig

    means = dict.fromkeys(METRICS, 0.0) | {"flight_time_s": math.nan, "energy_used_j": math.inf}
    result = LayoutResult(
        "A", means, devices=[[10.0, 10.0, 0.0]], path=[[0.0, 0.0, -100.0], [5.0, 5.0, -100.0]],
        links=[[0], []], config=IoTCollectionConfig(),
    )  # fmt: skip
    write_report({"planner": {"A": result}}, tmp_path)
    layout = _strict(tmp_path / "results.json")["methods"]["planner"]["layouts"]["A"]
    assert layout["flight_time_s"] is None and layout["energy_used_j"] is None
    assert layout["data_fraction"] == 0.0


def test_attitude_results_json_with_a_nan_cost(tmp_path):
    from uavrl.eval.attitude_score import (
        AttitudeEvalConfig,
        MethodResult,
        ScoreBreakdown,
        write_report,
    )

    breakdown = ScoreBreakdown(50.0, 10.0, 20.0, 20.0, 0.5, 2)  # cost NaN: not flown
    results = {"pid autopilot": MethodResult({"nominal": breakdown})}
    write_report(results, AttitudeEvalConfig(("nominal",), 2), tmp_path)
    cell = _strict(tmp_path / "results.json")["methods"]["pid autopilot"]["changes"]["nominal"]
    assert cell["mean_episode_cost"] is None and cell["total"] == 50.0


def test_attitude_score_json_with_a_nan_cost(tmp_path, monkeypatch):
    import uavrl.eval.attitude_score as score

    breakdown = score.ScoreBreakdown(50.0, 10.0, 20.0, 20.0, 0.5, 2)
    traces = {"change": "nominal", "policy_stats": {"loss": [math.nan, 1.0]}}
    monkeypatch.setattr(score, "run_attitude_score", lambda *a, **k: (breakdown, traces))
    monkeypatch.setattr(score, "plot_step_responses", lambda traces, prefix: [])
    resolved = SimpleNamespace(policy=None, env_kwargs={}, env_wrapper=None, source="pid")
    payload = score.score_policy(resolved, 2, None, tmp_path)
    written = _strict(tmp_path / "score.json")
    assert math.isnan(payload["mean_episode_cost"])  # the returned dict keeps the float
    assert written["mean_episode_cost"] is None and written["mean_loss"] is None
    assert written["total"] == 50.0
