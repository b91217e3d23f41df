"""Ground robots that are cars. ArduPilot Rover's default frame (Ackermann steering, Rover SITL's `rover` model)
turns only while it moves, within its turning radius; the skid-steer frame turns on the spot. The stand-in Rover
steers as Rover SITL's two models do and answers the servo-function parameters as Rover does; tnr-air reads how
its robot steers, and its check, adapter and controller ask a car only for turns it can make."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")

from ground.adapter import mavlink_rover  # noqa: E402
from tnr_air.config import ConfigError, load_config, replace  # noqa: E402
from tnr_air.standins.flight import PeerUav  # noqa: E402
from tnr_air.standins.mavlink_peer import MavlinkPeer  # noqa: E402
from tnr_air.values import VelocityCommand  # noqa: E402
from vehicle_helpers import fly, free_port, run_cli  # noqa: E402

GROUND_YAML = Path(__file__).resolve().parents[1] / "configs" / "ground.yaml"


def _held(uav: PeerUav, forward: float, yaw_rate: float, seconds: float = 3.0) -> float:
    """The yaw rate the stand-in's robot has after `seconds` of one command."""
    uav.command(forward, 0.0, 0.0, yaw_rate)
    for _ in range(int(seconds / 0.05)):
        uav.step(0.05)
    return uav.yaw_rate()


def test_the_stand_in_car_turns_only_while_moving_and_the_skid_steer_on_the_spot():
    car = PeerUav("ground")
    car.steer_as("ackermann", 0.9)
    car.motors_on = True
    assert _held(car, 0.0, math.radians(20)) == 0.0  # at rest a car does not turn
    assert _held(car, 0.5, math.radians(20)) == pytest.approx(math.radians(20), rel=0.02)  # within 0.5/0.9 rad/s
    assert _held(car, 0.3, 1.0) == pytest.approx(0.3 / 0.9, rel=0.02)  # full lock: speed / turning radius
    assert _held(car, -0.3, 0.2) == pytest.approx(0.2, rel=0.02)  # backing up: Rover reverses the steering
    skid = PeerUav("ground")
    skid.motors_on = True
    assert _held(skid, 0.0, math.radians(20)) == pytest.approx(math.radians(20), rel=0.02)


def _check(tmp_path, frame: str, *args) -> tuple[int, dict, str]:
    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", rover=True, rover_frame=frame).start()
    out = tmp_path / f"check-{frame}.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "rover", "--config", GROUND_YAML, "--connect",
                       f"udpin:127.0.0.1:{port}", "--json", out, *args, timeout=120)
    finally:
        peer.stop()
    return proc.returncode, json.loads(out.read_text()), proc.stdout + proc.stderr


@pytest.mark.parametrize("frame", ["ackermann", "skid"])
def test_the_rover_check_turns_each_frame_as_it_can(tmp_path, frame):
    """On a car the turns are driven at walking pace, and read against what the turning radius allows; a
    skid-steer turns on the spot. Rover's own default frame (a car) read ~0 deg/s on the spot and failed."""
    rc, report, text = _check(tmp_path, frame, "--camera", "", "--fly", "--step-s", "2.0")
    assert rc == 0, text
    steps = {s["name"]: s for s in report["steps"]}
    assert frame in steps["steering"]["note"]
    for name, sign in (("turn left", -1), ("turn right", 1)):
        assert steps[name]["commanded"] == pytest.approx(20.0 * sign)
        assert steps[name]["measured"] == pytest.approx(20.0 * sign, rel=0.3), text
    if frame == "ackermann":
        assert "turning radius 0.90 m" in steps["steering"]["note"]
        assert "while driving 0.50 m/s" in steps["turn left"]["note"]
        assert "31.8 deg/s" in steps["turn left"]["note"]  # |v| / R = 0.5 / 0.9 rad/s
    else:
        assert "on the spot" in steps["turn left"]["note"]


def test_an_empty_camera_means_none_and_a_broken_one_fails_only_the_camera_step(tmp_path):
    """configs/ground.yaml names camera '0': `--camera ""` means no camera (it was read as 'not given', and the
    check reported the camera it then could not open as a failed link)."""
    rc, report, text = _check(tmp_path, "ackermann", "--camera", "")
    steps = {s["name"]: s for s in report["steps"]}
    assert rc == 0 and steps["link"]["ok"] and steps["camera"]["ok"], text
    assert steps["camera"]["note"] == "none configured"
    rc, report, text = _check(tmp_path, "ackermann", "--camera", str(tmp_path / "no-such-video.mp4"))
    steps = {s["name"]: s for s in report["steps"]}
    assert rc == 1 and steps["link"]["ok"], text
    assert not steps["camera"]["ok"] and "no-such-video.mp4" in steps["camera"]["note"]


@pytest.mark.parametrize("frame", ["ackermann", "skid"])
def test_the_adapter_reads_how_the_rover_steers_and_asks_a_car_only_for_turns_it_can_make(frame):
    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", rover=True, rover_frame=frame).start()
    cfg = load_config(GROUND_YAML)
    cfg = replace(cfg, mavlink=replace(cfg.mavlink, connect=f"udpin:127.0.0.1:{port}", camera="",
                                       heartbeat_timeout_s=3.0, arm_timeout_s=10.0))
    try:
        with mavlink_rover(cfg) as rover:
            assert rover.steering == frame
            assert rover.min_turn_radius_m == (pytest.approx(0.9) if frame == "ackermann" else None)  # REAL32
            rover.takeoff()
            fly(rover, VelocityCommand(yaw_rate_rad_s=0.5), 0.5)
            assert peer._setpoint[3] == (0.0 if frame == "ackermann" else 0.5)  # no turn on the spot for a car
            fly(rover, VelocityCommand(forward_m_s=0.3, yaw_rate_rad_s=1.0), 0.5)
            assert peer._setpoint[3] == pytest.approx(0.3 / 0.9 if frame == "ackermann" else 1.0, rel=1e-5)
    finally:
        peer.stop()


def test_the_config_names_the_steering_and_the_turning_radius(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("platform: {kind: ground, steering: tank}\n")
    with pytest.raises(ConfigError, match="platform.steering"):
        load_config(bad)
    bad.write_text("platform: {kind: ground, steering: ackermann, min_turn_radius_m: 0}\n")
    with pytest.raises(ConfigError, match="platform.min_turn_radius_m"):
        load_config(bad)
    good = load_config(GROUND_YAML)
    assert good.platform.steering == "auto" and good.platform.min_turn_radius_m is None


def test_a_car_is_never_asked_for_a_turn_tighter_than_its_radius():
    from tnr_air.control.controller import Controller, limit_turn_to_radius
    from tnr_air.control.profile import TaughtProfile

    assert limit_turn_to_radius(1.0, 0.3, 0.9) == pytest.approx(0.3 / 0.9)
    assert limit_turn_to_radius(-1.0, -0.3, 0.9) == pytest.approx(-0.3 / 0.9)  # backing up: the sign stays
    assert limit_turn_to_radius(0.5, 0.0, 0.9) == 0.0
    assert limit_turn_to_radius(0.5, 0.0, None) == 0.5  # skid-steer: on the spot
    import numpy as np

    # a route taught by a skid-steer robot that turned 90 degrees on the spot half-way
    d, t = [0.0, 2.0, 2.0, 4.0], [0.0, 4.0, 4.0 + math.pi, 8.0 + math.pi]
    v = [[0.5, 0, 0, 0], [0, 0, 0, 0.5], [0.5, 0, 0, 0], [0, 0, 0, 0]]
    profile = TaughtProfile(d, t, np.array(v, float), [0.0, 2.0, 4.0])
    car = Controller(profile, 500.0, 500.0, kind="ground", min_turn_radius_m=0.9)
    for reverse in (False, True):
        out = car.command(2.0, 1.0, 1, 40.0, 0.0, reverse=reverse)
        v, w = out.command.forward_m_s, out.command.yaw_rate_rad_s
        assert abs(v) > 0.05  # it slows down for the turn, and keeps going
        assert abs(w) == pytest.approx(abs(v) / 0.9)  # at full lock, never tighter
        assert out.turn_limited


@pytest.mark.parametrize("command", ["teach", "repeat"])
def test_teach_and_repeat_without_a_camera_are_a_usage_error(tmp_path, command):
    proc = run_cli(command, "--vehicle", "rover", "--config", GROUND_YAML, "--route", tmp_path / "r.db",
                   "--camera", "", timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"{command} steers and records by the camera: --camera ''" in proc.stderr
    assert not (tmp_path / "r.db").exists()
