"""Scenario sections plate / world / sensors / physics: physically meaningless values are rejected
on load with a message naming the key."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from contract.config.loader import ConfigError, builtin_dir
from contract.config.scenario import load_scenario

BASE = yaml.safe_load((builtin_dir("scenarios") / "plate_hold.yaml").read_text())


def write(tmp_path: Path, **changes) -> str:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    for dotted, value in changes.items():
        node = data
        *parents, last = dotted.split("__")
        for p in parents:
            node = node.setdefault(p, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_plate_hold_loads_with_its_sections():
    sc = load_scenario("plate_hold")
    assert sc.plate is not None and sc.plate.mass_kg == 15.0 and sc.plate.mesh == (20, 13)
    assert sc.plate.friction.gamma1 == 0.5 and sc.physics.dt_s == 0.002
    assert sc.fleet.name == "five"


def test_scenario_without_plate_has_none():
    assert load_scenario("formation_acquisition").plate is None


@pytest.mark.parametrize(
    "change, key, words",
    [
        ({"plate__mass_kg": 0.0}, "plate.mass_kg", "> 0"),
        ({"plate__mass_kg": -3.0}, "plate.mass_kg", "> 0"),
        ({"plate__thickness_m": 0.0}, "plate.thickness_m", "> 0"),
        ({"plate__thickness_m": 0.9}, "plate.thickness_m", "well below"),
        ({"plate__youngs_modulus_pa": -1.0}, "plate.youngs_modulus_pa", "> 0"),
        ({"plate__poisson_ratio": 0.5}, "plate.poisson_ratio", "< 0.5"),
        ({"plate__friction__gamma1": 0.0}, "plate.friction.gamma1", "> 0"),
        ({"plate__friction__gamma1": 3.0}, "plate.friction.gamma1", "<= 2"),
        ({"plate__friction__gamma2_s_per_m": -1.0}, "plate.friction.gamma2_s_per_m", "> 0"),
        ({"plate__size_m": [2.0, -1.0]}, "plate.size_m", "> 0"),
        ({"plate__mesh": [1, 13]}, "plate.mesh", "2..100"),
        ({"plate__mesh": [80, 60]}, "plate.mesh", "at most 2601 nodes"),
        ({"plate__mesh": [20.5, 13]}, "plate.mesh", "integers"),
        ({"plate__colour": "red"}, "plate.colour", "unknown key"),
        ({"physics__dt_s": 0.003}, "physics.dt_s", "divide"),
        ({"physics__dt_s": 0.0}, "physics.dt_s", "> 0"),
        ({"plate__pose": [5.0, 5.0, 0.0]}, "start.r1", "not under the plate"),
        ({"start__r1": [1.0, 1.1]}, "start.r5", "overlaps robot r1"),
        ({"sensors__scanner__robots": ["r9"]}, "sensors.scanner.robots[0]", "no robot"),
        ({"sensors__scanner__dropout": 1.0}, "sensors.scanner.dropout", "< 1"),
        ({"world__obstacles": [{"name": "bow", "polygon": [[0, 0], [2, 2], [2, 0], [0, 1]]}]},
         "world.obstacles[0].polygon", "intersect"),
        ({"world__obstacles": [{"polygon": [[0, 0], [1, 1]]}]}, "world.obstacles[0].polygon", "3 vertices"),
        ({"world__obstacles": [{"name": "box", "polygon": [[0, 0], [0.4, 0], [0.4, 0.4], [0, 0.4]]}]},
         "start.r2", "overlaps obstacle 'box'"),
    ],
)
def test_meaningless_values_are_rejected_naming_the_key(tmp_path, change, key, words):
    with pytest.raises(ConfigError) as err:
        load_scenario(write(tmp_path, **change))
    assert err.value.key == key
    assert words in err.value.message


def test_plate_on_aligned_robots_is_rejected(tmp_path):
    start = {"r1": [0.2, 1.0], "r2": [0.6, 1.0], "r3": [1.0, 1.0], "r4": [1.4, 1.0], "r5": [1.8, 1.0]}
    with pytest.raises(ConfigError) as err:
        load_scenario(write(tmp_path, start=start))
    assert err.value.key == "plate.pose" and "three non-aligned" in err.value.message


def test_plate_whose_centre_is_off_the_support_polygon_is_rejected(tmp_path):
    with pytest.raises(ConfigError) as err:
        load_scenario(write(tmp_path, plate__pose=[1.9, 1.0, 0.0], plate__size_m=[4.0, 1.3]))
    assert err.value.key == "plate.pose" and "centre of mass outside" in err.value.message


def test_obstacles_and_sensors_parse(tmp_path):
    obstacles = [{"name": "wall", "polygon": [[3, 0], [3.2, 0], [3.2, 2], [3, 2]]}]
    sc = load_scenario(write(tmp_path, world__obstacles=obstacles, sensors__infrared__robots=["r1", "r2"]))
    assert sc.world.obstacles[0].name == "wall"
    assert np.array_equal(sc.world.obstacles[0].polygon_m[1], [3.2, 0])
    assert sc.sensors.infrared.robots == ("r1", "r2") and sc.sensors.scanner.robots == ()
