"""``--densities`` takes the densities the urban-pursuit protocol offers and nothing else
(issue 12): whole percents 0, 10, ..., 100. A fraction is refused, not truncated (12.7 was
evaluated as 12), and NaN/infinity are a ValueError naming the flag (inf was an
OverflowError)."""

from __future__ import annotations

import math

import pytest

from uavrl.eval.urban_pursuit import PursuitEvalConfig, check_density, parse_densities


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("0,20,40,60,80,100", (0, 20, 40, 60, 80, 100)),
        ("100", (100,)),
        (" 10 , 30 ", (10, 30)),
        ("20.0,1e2", (20, 100)),  # whole numbers written as floats are those numbers
    ],
)
def test_densities_the_protocol_offers(text, expected):
    assert parse_densities(text) == expected
    assert all(type(v) is int for v in parse_densities(text))


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("12.7", "not a whole percent"),
        ("20,12.7", "not a whole percent"),
        ("inf", "not a whole percent"),
        ("-inf", "not a whole percent"),
        ("nan", "not a whole percent"),
        ("1e400", "not a whole percent"),  # float('1e400') is inf
        ("140", "is not offered"),
        ("-10", "is not offered"),
        ("15", "is not offered"),  # 15 % would fly 20 %'s two buildings
        ("", "names no density"),
        (" , ", "names no density"),
        ("0,,20", "is not a number"),
        ("twenty", "is not a number"),
        ("20,20", "repeats [20]"),
    ],
)
def test_anything_else_is_refused_naming_the_flag_and_the_rule(text, why):
    with pytest.raises(ValueError) as exc:
        parse_densities(text)
    message = str(exc.value)
    assert message.startswith("--densities") and why in message, message
    if why not in ("repeats [20]",):
        assert "0 to 100 in steps of 10" in message, message


def test_the_config_checks_the_same_rule():
    assert PursuitEvalConfig(densities=(0, 50, 100)).validate().densities == (0, 50, 100)
    for bad in (12.7, 15, 110, math.inf, math.nan):
        with pytest.raises(ValueError, match="steps of 10"):
            PursuitEvalConfig(densities=(bad,)).validate()
    with pytest.raises(ValueError, match="a number"):
        check_density("20")
    with pytest.raises(ValueError, match="a number"):
        check_density(True)


@pytest.mark.parametrize("text", ["12.7", "inf", "15"])
def test_cli_refuses_with_status_2_naming_the_flag(text, capsys):
    from uavrl.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["eval", "urban-pursuit", "--policy", "baseline", "--densities", text])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--densities" in err and "steps of 10" in err and "Traceback" not in err
