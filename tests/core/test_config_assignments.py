"""``parse_assignments``: repeated ``NAME=VALUE`` flags parsed against a config class."""

import pytest

from uavrl.core.config import parse_assignments
from uavrl.tasks.urban_pursuit import UrbanPursuitConfig


def test_items_parse_by_each_fields_type():
    items = ["density=40", " sensing = false ", "num_horizontal_rays=9"]
    assert parse_assignments(UrbanPursuitConfig, items, "--env-set") == {
        "density": 40.0, "sensing": False, "num_horizontal_rays": 9,
    }  # fmt: skip
    assert parse_assignments(UrbanPursuitConfig, [], "--env-set") == {}


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("density", "--env-set expects NAME=VALUE, got 'density'"),
        ("nope=1", "--env-set: UrbanPursuitConfig has no field 'nope'"),
        ("num_horizontal_rays=2.5", "--env-set: bad value '2.5' for num_horizontal_rays"),
    ],
)
def test_bad_items_name_the_flag(item, message):
    with pytest.raises(ValueError) as info:
        parse_assignments(UrbanPursuitConfig, [item], "--env-set")
    assert message in str(info.value)
