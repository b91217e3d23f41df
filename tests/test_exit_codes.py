"""Exit statuses through the real CLI (tnr_air/exit_codes.py): 0 only for success, and the failures apart.

A repeat that reaches the end of the route is a success whatever the end action: with `end_action: land` the
end arrives as a LAND decision, which once read as a stop."""

from __future__ import annotations

import pytest

from tnr_air.exit_codes import Exit
from vehicle_helpers import free_port, run_cli

SHORT_SCENARIO = """\
name: short
description: a 6 m straight, for the exit-status tests
scene: {kind: outdoor, seed: 1}
camera: {width: 320, height: 240, hfov_deg: 82.6}
vehicle: {preset: tello}
start: {x_m: 0.0, y_m: 0.0, altitude_m: 1.5, yaw_deg: 0.0}
route:
  - {type: hover, duration_s: 1.0}
  - {type: straight, speed_m_s: 1.0, distance_m: 6.0}
  - {type: hover, duration_s: 1.0}
repeat: {along_fraction: 0.0, lateral_m: 0.0}
lighting: {condition: day}
control_period_s: 0.1
"""


@pytest.fixture(scope="module")
def taught(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exit_codes")
    scenario = tmp / "short.yaml"
    scenario.write_text(SHORT_SCENARIO)
    route = tmp / "short.db"
    proc = run_cli("teach", "--vehicle", "sim", "--scenario", scenario, "--route", route, timeout=300)
    assert proc.returncode == Exit.OK, proc.stdout + proc.stderr
    return tmp, scenario, route


@pytest.mark.parametrize("end_action", ["hover", "land"])
def test_a_repeat_that_reaches_the_end_succeeds_whatever_the_end_action(taught, end_action):
    tmp, scenario, route = taught
    config = tmp / f"end_{end_action}.yaml"
    config.write_text(f"safety:\n  end_action: {end_action}\n")
    proc = run_cli("repeat", "--vehicle", "sim", "--scenario", scenario, "--route", route, "--start", "teach",
                   "--config", config, "--max-seconds", "90", "--log", tmp / f"{end_action}.mcap", timeout=300)
    assert proc.returncode == Exit.OK, proc.stdout + proc.stderr
    assert "completed: end of the route" in proc.stdout


def test_a_repeat_stopped_short_exits_1(taught):
    tmp, scenario, route = taught
    proc = run_cli("repeat", "--vehicle", "sim", "--scenario", scenario, "--route", route, "--start", "teach",
                   "--max-seconds", "2", "--log", tmp / "short.mcap", timeout=300)
    assert proc.returncode == Exit.FAILED, proc.stdout + proc.stderr
    assert "stopped: time limit" in proc.stdout


def test_bad_input_exits_2_and_an_unreachable_vehicle_3(tmp_path):
    proc = run_cli("repeat", "--vehicle", "sim", "--route", tmp_path / "missing.db", timeout=60)
    assert proc.returncode == Exit.USAGE, proc.stdout + proc.stderr
    config = tmp_path / "mav.yaml"
    config.write_text("mavlink:\n  heartbeat_timeout_s: 1.0\n")
    for command in (["vehicle", "check"], ["repeat", "--route", tmp_path / "missing.db"]):
        proc = run_cli(*command, "--vehicle", "mavlink", "--config", config, "--connect",
                       f"udpin:127.0.0.1:{free_port()}", timeout=60)
        expected = Exit.VEHICLE if command[0] == "vehicle" else Exit.USAGE  # the route is checked first
        assert proc.returncode == expected, proc.stdout + proc.stderr
    assert "no autopilot heartbeat" in run_cli("vehicle", "check", "--vehicle", "mavlink", "--config", config,
                                               "--connect", f"udpin:127.0.0.1:{free_port()}").stdout
