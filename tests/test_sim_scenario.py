"""Scenario files: packaged ones load, validation names the offending key."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yaml

from tnr_air.config import ConfigError
from tnr_air.sim.scenario import SCENARIO_DIR, load_scenario, scenario_from_dict, scenario_names

BASE = {"name": "t", "route": [{"type": "straight", "speed_m_s": 1.0, "distance_m": 10.0}]}


def with_(**changes):
    d = yaml.safe_load(yaml.safe_dump(BASE))
    d.update(changes)
    return d


def test_packaged_scenarios_load():
    names = scenario_names()
    assert {"default", "curved", "corridor", "long"} <= set(names)
    for n in names:
        s = load_scenario(n)
        assert s.name == n and s.route
    assert load_scenario("corridor").scene.kind == "corridor"


def test_default_route_length_and_turns():
    s = load_scenario("default")
    path, yaws = s.taught_path()
    length = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum()
    assert 40 <= length <= 60
    assert sum(seg.type == "turn" for seg in s.route) >= 2
    assert sum(seg.type == "turn" for seg in load_scenario("curved").route) > 2


def test_repeat_start_is_beside_the_path_half_way():
    s = load_scenario("default")
    path, yaws = s.taught_path()
    p = s.repeat_start_pose()
    d = np.min(np.linalg.norm(path[:, :2] - [p.x_m, p.y_m], axis=1))
    assert d == pytest.approx(0.3, abs=0.05)


@pytest.mark.parametrize("changes, key", [
    ({"colour": "red"}, "colour"),
    ({"scene": {"kind": "outdoor", "sede": 1}}, "scene.sede"),
    ({"lighting": {"condition": "day", "brightness": 2}}, "lighting.brightness"),
    ({"route": [{"type": "straight", "speed_m_s": 1.0, "distance_m": 5.0},
                {"type": "turn", "yaw_rate_deg_s": 10.0, "angle_deg": 90.0, "radius_m": 3}]}, "route[1].radius_m"),
    ({"faults": {"events": [{"kind": "black", "start_s": 1.0, "duration_s": 1.0, "when": 2}]}},
     "faults.events[0].when"),
])
def test_unknown_key_is_an_error_naming_it(changes, key):
    with pytest.raises(ConfigError, match=re.escape(f"{key}: unknown key")):
        scenario_from_dict(with_(**changes))


@pytest.mark.parametrize("changes, key", [
    ({"route": []}, "route"),
    ({"route": [{"type": "straight", "speed_m_s": 1.0}]}, "route[0]"),
    ({"route": [{"type": "turn", "yaw_rate_deg_s": 10.0, "angle_deg": 90.0, "distance_m": 3}]}, "route[0].distance_m"),
    ({"route": [{"type": "jump", "duration_s": 1.0}]}, "route[0].type"),
    ({"lighting": {"condition": "noon"}}, "lighting.condition"),
    ({"scene": {"kind": "outdoor", "season": "spring"}}, "scene.season"),
    ({"vehicle": {"preset": "blimp"}}, "vehicle.preset"),
    ({"vehicle": {"time_constant_s": -1}}, "vehicle.time_constant_s"),
    ({"faults": {"drop_rate": 1.5}}, "faults.drop_rate"),
    ({"camera": {"hfov_deg": 200}}, "camera.hfov_deg"),
])
def test_bad_values_are_errors_naming_the_key(changes, key):
    with pytest.raises(ConfigError) as info:
        scenario_from_dict(with_(**changes))
    assert key in str(info.value)


def test_missing_route_is_named():
    with pytest.raises(ConfigError, match="route: required key is missing"):
        scenario_from_dict({"name": "x"})


def test_load_by_path_and_unknown_name(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text(yaml.safe_dump(with_(lighting={"condition": "night"})))
    s = load_scenario(p)
    assert s.lighting.condition == "night"
    with pytest.raises(ConfigError, match="no such scenario"):
        load_scenario("no-such-scenario")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(with_(wind={"gusts": 1})))
    with pytest.raises(ConfigError, match=r"bad.yaml: wind.gusts: unknown key"):
        load_scenario(bad)


def test_vehicle_overrides_preset():
    s = scenario_from_dict(with_(vehicle={"preset": "px4", "max_yaw_rate_deg_s": 45.0}))
    d = s.vehicle.dynamics()
    assert d.max_yaw_rate_rad_s == pytest.approx(math.radians(45.0))
    assert d.max_speed_m_s == 5.0  # from the preset


def test_scenario_dir_has_only_valid_yaml():
    for p in SCENARIO_DIR.glob("*.yaml"):
        assert isinstance(yaml.safe_load(p.read_text()), dict)


def test_season_is_read_and_defaults_to_summer():
    assert scenario_from_dict(with_()).scene.season == "summer"
    assert all(load_scenario(n).scene.season == "summer" for n in scenario_names())
    s = scenario_from_dict(with_(scene={"kind": "outdoor", "season": "winter"}), "mine.yaml")
    assert s.scene.season == "winter"
    with pytest.raises(ConfigError, match=re.escape("mine.yaml: scene.season: 'spring' is not one of "
                                                    "'summer', 'autumn', 'winter'")):
        scenario_from_dict(with_(scene={"season": "spring"}), "mine.yaml")
    with pytest.raises(ConfigError, match=re.escape("scene.season: a corridor has no seasons")):
        scenario_from_dict(with_(scene={"kind": "corridor", "season": "winter"}))
