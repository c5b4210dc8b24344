"""Property-based tests of the command line (issue 12): for every numeric and path flag of
``train``, ``eval``, ``bench``, ``score`` and ``trim``, generated bad values (wrong types as
strings, NaN and inf, negative and huge numbers, empty strings, odd text, paths that do not
exist or cannot be written) exit with status 2 and a message that names the flag, and good
values get past validation. The long work itself (training, evaluating, measuring, flying
the score episodes) is replaced by a stub that raises :class:`Reached`, so a generated value
that validates costs nothing; ``trim`` runs for real (it takes milliseconds)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from uavrl.cli import MAX_NUM_ENVS, MAX_THREADS, main

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


class Reached(Exception):
    """The stubbed long work was reached: every argument validated."""


def _reached(*args, **kwargs):
    raise Reached


@pytest.fixture
def stubbed(monkeypatch):
    """Training, evaluation, the throughput loop and the score episodes raise Reached."""
    import uavrl.eval.attitude_score as attitude_score
    import uavrl.eval.throughput as throughput
    import uavrl.eval.urban_pursuit as urban_pursuit
    from uavrl.algos import ALGORITHMS

    for name, entry in list(ALGORITHMS.items()):
        monkeypatch.setitem(ALGORITHMS, name, dataclasses.replace(entry, train=_reached))
    monkeypatch.setattr(urban_pursuit.DensityProtocol, "evaluate", _reached)
    monkeypatch.setattr(throughput, "measure_env_throughput", _reached)
    monkeypatch.setattr(attitude_score, "run_attitude_score", _reached)


def outcome(args: list[str]) -> tuple[str, str]:
    """``("ok" | "reached" | "exit <code>", stderr)`` of ``uavrl ARGS``."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(args)
        except SystemExit as exc:
            return f"exit {exc.code}", err.getvalue()
        except Reached:
            return "reached", err.getvalue()
    return ("ok" if code == 0 else f"exit {code}"), err.getvalue()


def assert_refused(args: list[str], flag: str) -> None:
    result, err = outcome(args)
    assert result == "exit 2", (args, result, err)
    assert flag in err, (args, err)
    assert "Traceback" not in err


def _as_int(text: str) -> int | None:
    try:
        return int(text)
    except ValueError:
        return None


def _as_float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


# ----------------------------------------------------------------- value strategies
ODD_TEXT = st.sampled_from(
    ["", " ", "nan", "NaN", "inf", "-inf", "+inf", "1e400", "-1e400", "abc", "1,5", "0x10",
     "1.5.2", "--", "None", "true", "\u00e9t\u00e9", "\udcff", "\x00", "1\x002", "\u202e42",
     "\uff11\uff12", "12abc", "[1]"]
)  # fmt: skip
"""Wrong types as strings, non-finite numbers, empty strings, odd encodings (a lone
surrogate as an undecodable byte becomes, NUL, a right-to-left mark, full-width digits)."""

ANY_TEXT = st.one_of(ODD_TEXT, st.text(max_size=12))
NEG_OR_ZERO = st.integers(max_value=0).map(str)
HUGE = st.integers(min_value=MAX_NUM_ENVS + 1, max_value=10**40).map(str)
NUMBERS = st.one_of(ANY_TEXT, NEG_OR_ZERO, HUGE, st.floats(allow_nan=True).map(repr))


def _flag(flag: str, value: str) -> str:
    return f"{flag}={value}"  # "=" so that "-1" is a value, not an option


TRAIN = ["train", "urban-pursuit", "--algo", "ddpg", "--no-progress"]


def _out(tmp: str) -> list[str]:
    return ["--out", os.path.join(tmp, "run")]


# ----------------------------------------------------------------- train
@pytest.mark.parametrize(
    "flag, low, high",
    [("--num-envs", 1, MAX_NUM_ENVS), ("--threads", 1, MAX_THREADS), ("--steps", 1, None),
     ("--seed", 0, 999_999)],
)  # fmt: skip
@SETTINGS
@given(value=NUMBERS)
@example(value="0")
@example(value="-1")
@example(value="nan")
def test_train_integer_flags(stubbed, flag, low, high, value):
    number = _as_int(value)
    with tempfile.TemporaryDirectory() as tmp:
        args = [*TRAIN, "--num-envs", "2", "--steps", "8", *_out(tmp), _flag(flag, value)]
        if number is not None and number >= low and (high is None or number <= high):
            if flag == "--num-envs" and number > 4:
                return  # a valid count; building that many sub-envs is not this test's job
            result, err = outcome(args)
            assert result == "reached", err
        else:
            assert_refused(args, flag)


@SETTINGS
@given(value=st.one_of(ANY_TEXT, st.floats(allow_nan=True).map(repr)))
@example(value="nan")
@example(value="1.5")
@example(value="-0.1")
def test_train_demonstrator_noise(stubbed, value):
    number = _as_float(value)
    with tempfile.TemporaryDirectory() as tmp:
        args = [*TRAIN, "--num-envs", "2", "--steps", "8", "--demonstrator", "baseline",
                *_out(tmp), _flag("--demonstrator-noise", value)]  # fmt: skip
        if number is not None and 0.0 <= number <= 1.0:
            result, err = outcome(args)
            assert result == "reached", err
        else:
            assert_refused(args, "--demonstrator-noise")


@pytest.mark.parametrize("field", ["batch_size", "actor_lr", "gamma"])
@SETTINGS
@given(value=ODD_TEXT)
def test_train_set_values_of_the_wrong_type(stubbed, field, value):
    with tempfile.TemporaryDirectory() as tmp:
        args = [*TRAIN, "--num-envs", "2", *_out(tmp), "--set", f"{field}={value}"]
        result, err = outcome(args)
        number = _as_float(value)
        if result == "reached":  # Python reads some odd text as numbers: full-width digits
            assert number is not None and math.isfinite(number), value
        else:
            assert result == "exit 2", (value, result, err)
            assert field in err


PATHS = st.one_of(
    ODD_TEXT,
    st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=10),
)


@SETTINGS
@given(name=PATHS)
def test_train_resume_paths_that_hold_no_checkpoint(stubbed, name):
    with tempfile.TemporaryDirectory() as tmp:
        target = name if name in ("", " ") else os.path.join(tmp, "missing", name)
        assert_refused([*TRAIN, "--num-envs", "2", *_out(tmp), "--resume", target], "--resume")


OUT_NAMES = PATHS.filter(lambda n: not {".", ".."} & set(n.replace("\\", "/").split("/")))


@pytest.mark.parametrize("command", ["train", "eval", "score", "bench"])
@SETTINGS
@given(name=OUT_NAMES)
@example(name="")
@example(name="a\x00b")
def test_out_paths(stubbed, command, name):
    """An --out that is empty, holds a NUL byte or lies below a file is refused; any other
    name is created and the work is reached."""
    base = {
        "train": [*TRAIN, "--num-envs", "2", "--steps", "8"],
        "eval": ["eval", "urban-pursuit", "--policy", "baseline", "--rounds", "1"],
        "score": ["score", "attitude", "--episodes", "1"],
        "bench": ["bench", "env", "--num-envs", "2", "--seconds", "0.1"],
    }[command]
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        blocker = Path(tmp) / "file"
        blocker.write_text("x")
        if not name.strip() or "\x00" in name:
            assert_refused([*base, _flag("--out", name)], "--out")
            return
        assert_refused([*base, _flag("--out", str(blocker / name))], "--out")
        result, err = outcome([*base, _flag("--out", str(Path(tmp) / "ok" / name))])
        assert result == "reached", (name, err)
        assert (Path(tmp) / "ok").is_dir()


# ----------------------------------------------------------------- eval
@pytest.mark.parametrize("flag", ["--rounds", "--trials"])
@SETTINGS
@given(value=NUMBERS)
@example(value="0")
def test_eval_integer_flags(stubbed, flag, value):
    number = _as_int(value)
    args = ["eval", "urban-pursuit", "--policy", "baseline", _flag(flag, value)]
    if number is not None and number >= 1:
        result, err = outcome(args)
        assert result == "reached", err
    else:
        assert_refused(args, flag)


@SETTINGS
@given(value=st.one_of(ANY_TEXT, st.lists(NUMBERS, min_size=1, max_size=3).map(",".join)))
@example(value="0,140")
@example(value="nan")
@example(value="")
def test_eval_densities(stubbed, value):
    args = ["eval", "urban-pursuit", "--policy", "baseline", _flag("--densities", value)]
    items = [_as_float(v) for v in value.split(",")]
    valid = all(x is not None and math.isfinite(x) and 0 <= x <= 100 for x in items)
    if valid and value.strip():
        result, err = outcome(args)
        assert result in ("reached", "exit 2"), err
        if result == "exit 2":  # e.g. a density the protocol does not offer
            assert "--densities" in err
    else:
        assert_refused(args, "--densities")


@SETTINGS
@given(value=st.one_of(PATHS, st.lists(PATHS, min_size=2, max_size=3).map(",".join)))
@example(value="")
@example(value="shipped:")
@example(value="baseline,")
def test_eval_policy_specs(stubbed, value):
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        assert_refused(["eval", "urban-pursuit", "--policy", value, "--rounds", "1"], "--policy")


@SETTINGS
@given(value=ANY_TEXT)
@example(value="cuda:7")
def test_device(stubbed, value):
    args = ["bench", "env", "--num-envs", "2", _flag("--device", value)]
    if value in ("cpu", "auto"):
        assert outcome(args)[0] == "reached"
    else:
        assert_refused(args, "--device")


# ----------------------------------------------------------------- bench
@SETTINGS
@given(value=NUMBERS)
@example(value="0")
@example(value="-1")
@example(value=str(MAX_NUM_ENVS + 1))
def test_bench_num_envs(stubbed, value):
    number = _as_int(value)
    args = ["bench", "env", "--seconds", "0.1", _flag("--num-envs", value)]
    if number is not None and 1 <= number <= MAX_NUM_ENVS:
        assert outcome(args)[0] == "reached"
    else:
        assert_refused(args, "--num-envs")


@SETTINGS
@given(value=st.one_of(NUMBERS, st.floats(allow_nan=True, allow_infinity=True).map(repr)))
@example(value="nan")
@example(value="1e300")
@example(value="0.5")
def test_bench_seconds(stubbed, value):
    number = _as_float(value)
    args = ["bench", "env", "--num-envs", "2", _flag("--seconds", value)]
    if number is not None and math.isfinite(number) and 0 < number <= 86400:
        assert outcome(args)[0] == "reached"
    else:
        assert_refused(args, "--seconds")


# ----------------------------------------------------------------- score
@SETTINGS
@given(value=NUMBERS)
@example(value="0")
def test_score_episodes(stubbed, value):
    number = _as_int(value)
    with tempfile.TemporaryDirectory() as tmp:
        args = ["score", "attitude", "--out", tmp, _flag("--episodes", value)]
        if number is not None and number >= 1:
            assert outcome(args)[0] == "reached"
        else:
            assert_refused(args, "--episodes")


@pytest.mark.parametrize("flag", ["--controller", "--change"])
@SETTINGS
@given(value=PATHS)
@example(value="")
@example(value="shipped:nope")
def test_score_string_flags(stubbed, flag, value):
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        args = ["score", "attitude", "--episodes", "1", "--out", tmp, _flag(flag, value)]
        result, err = outcome(args)
        if result == "reached":  # a change preset's name, in any case
            assert flag == "--change"
            return
        assert result == "exit 2", (value, err)
        assert flag in err


# ----------------------------------------------------------------- trim
@SETTINGS
@given(value=st.one_of(NUMBERS, st.floats(min_value=-1e6, max_value=1e6).map(repr)))
@example(value="3")
@example(value="25")
@example(value="nan")
@example(value="1e308")
def test_trim_airspeed(value):
    """Either a trim within the aircraft's limits (16-37 m/s for the Aerosonde, on the 1 m/s
    grid) or status 2 naming --airspeed."""
    result, err = outcome(["trim", "--json", _flag("--airspeed", value)])
    number = _as_float(value)
    if result == "ok":
        assert number is not None and 15 <= number <= 38
    else:
        assert result == "exit 2" and "--airspeed" in err, (value, err)
        if number is not None and 17 <= number <= 36:
            raise AssertionError(f"{value} m/s should trim: {err}")


@SETTINGS
@given(value=PATHS)
@example(value="")
@example(value="/etc")
def test_trim_aircraft(value):
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        result, err = outcome(["trim", _flag("--aircraft", value)])
        if result != "ok":
            assert result == "exit 2" and "--aircraft" in err, (value, err)
