"""The Tello backend through the real djitellopy client against the stand-in Tello on 127.0.0.1."""

from __future__ import annotations

import math
import time

import pytest

pytest.importorskip("djitellopy")
pytest.importorskip("av")

from tnr_air.config import TelloConfig  # noqa: E402
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.standins.tello_peer import TelloPeer  # noqa: E402
from vehicle_helpers import fly, free_port, quick_uav, run_cli, tello_config_yaml, tello_pair  # noqa: E402
from tnr_air.vehicles.tello import TelloVehicle, rc_from_velocity  # noqa: E402


@pytest.fixture(scope="module")
def state_port() -> int:
    # djitellopy binds its state socket once per process: every backend in this process shares the port
    return free_port()


def make(state_port: int, video: bool = False, **peer_kw):
    return tello_pair(state_port, video, **peer_kw)


def test_rc_mapping_is_frd_to_tello_axes():
    cfg = TelloConfig()
    rc = rc_from_velocity(VelocityCommand(forward_m_s=0.3, right_m_s=-0.2, down_m_s=-0.5,
                                          yaw_rate_rad_s=math.radians(20)), cfg)
    assert rc == (-20, 30, 50, 20)  # (left/right, forward/back, up/down, yaw)
    assert rc_from_velocity(VelocityCommand(forward_m_s=9.0), cfg)[1] == 100  # clamped


def test_connect_takeoff_rc_video_land(state_port):
    peer, cfg = make(state_port, video=True)
    try:
        with TelloVehicle(cfg) as tello:
            assert tello.telemetry().battery_pct == pytest.approx(90, abs=1)
            assert wait_until(lambda: tello.latest_frame() is not None, 3.0)
            first = tello.latest_frame()
            assert first.image.shape == (240, 320, 3) and first.image.dtype.name == "uint8"
            tello.takeoff()
            assert peer.flying and tello.telemetry().flying
            assert tello.telemetry().altitude_m == pytest.approx(1.0, abs=0.25)
            start = peer.uav.pose()
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                tello.send_velocity(VelocityCommand(forward_m_s=0.5, yaw_rate_rad_s=math.radians(30)))
                time.sleep(0.05)
            end = peer.uav.pose()
            assert end.x_m - start.x_m > 0.2  # forward at yaw ~0 is north
            assert end.yaw_rad - start.yaw_rad > math.radians(15)  # positive yaw rate is clockwise
            assert any(rc[1] == 50 and rc[3] == 30 for rc in peer.rc_history)
            assert tello.telemetry().yaw_rad > math.radians(10)
            later = tello.latest_frame()
            assert later.seq > first.seq and later.stamp > first.stamp
            assert not (later.image == first.image).all()  # the camera turned with the vehicle
            time.sleep(cfg.command_timeout_s + 0.2)  # the caller goes quiet: the keep-alive sends zero
            assert peer.rc_history[-1] == (0, 0, 0, 0)
        assert not peer.flying  # leaving the block landed
        assert "land" in peer.commands and peer.commands[-1] == "streamoff"
        n = len(peer.rc_history)
        time.sleep(0.3)
        assert len(peer.rc_history) == n  # nothing flows after close
    finally:
        peer.stop()


def test_lost_link_is_noticed_and_land_is_sent(state_port):
    peer, cfg = make(state_port)
    try:
        with TelloVehicle(cfg) as tello:
            tello.takeoff()
            tello.send_velocity(VelocityCommand.zero())
            peer.go_silent()
            assert wait_until(lambda: not tello.telemetry().link_ok, cfg.link_timeout_s + 1.0)
            with pytest.raises(VehicleError, match="link lost"):
                tello.send_velocity(VelocityCommand(forward_m_s=0.3))
            assert b"land" in peer.unheard
            n = len(peer.unheard)
            time.sleep(0.3)
            assert all(not m.startswith(b"rc") for m in peer.unheard[n:])  # no rc into a dead link
    finally:
        peer.stop()


def test_low_battery_lands_by_itself(state_port):
    peer, cfg = make(state_port)
    try:
        with TelloVehicle(cfg) as tello:
            tello.takeoff()
            peer.set_battery(cfg.low_battery_pct - 3)
            assert wait_until(lambda: not peer.flying, 5.0)
            with pytest.raises(VehicleError, match="battery"):
                tello.send_velocity(VelocityCommand(forward_m_s=0.3))
    finally:
        peer.stop()


def test_refusal_carries_the_tellos_words(state_port):
    peer, cfg = make(state_port, battery_pct=8)
    try:
        with TelloVehicle(cfg) as tello:  # our own check comes first ...
            with pytest.raises(VehicleError, match="low_battery_pct"):
                tello.takeoff()
        with TelloVehicle(TelloConfig(**{**cfg.__dict__, "low_battery_pct": 5.0})) as tello:  # ... then the Tello's
            with pytest.raises(VehicleError, match="No valid imu"):
                tello.takeoff()
        assert "takeoff" in peer.commands and not peer.flying
    finally:
        peer.stop()


def test_silent_tello_fails_connect_clearly(state_port):
    peer, cfg = make(state_port)
    peer.go_silent()
    try:
        with pytest.raises(VehicleError, match="refused 'command'"):
            TelloVehicle(cfg).connect()
    finally:
        peer.stop()


def test_other_ports_in_same_process_are_refused(state_port):
    peer, cfg = make(state_port)
    try:
        with TelloVehicle(cfg):
            pass
        other = TelloConfig(**{**cfg.__dict__, "state_port": free_port()})
        with pytest.raises(VehicleError, match="once"):
            TelloVehicle(other).connect()
    finally:
        peer.stop()


def test_vehicle_check_fly_against_the_stand_in(tmp_path):
    """`tnr-air vehicle check --vehicle tello --fly` end to end, in its own process (djitellopy's ports)."""
    state = free_port()
    peer = TelloPeer(client_state_port=state, climb_m_s=2.0, uav=quick_uav("tello")).start()
    config = tmp_path / "tello.yaml"
    config.write_text(tello_config_yaml(peer, state))
    out = tmp_path / "check.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "tello", "--config", config, "--fly", "--height", "1.0",
                       "--step-s", "1.2", "--json", out, timeout=60)
    finally:
        peer.stop()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = __import__("json").loads(out.read_text())
    names = [s["name"] for s in report["steps"]]
    assert names == ["link", "sdk", "battery", "state telemetry", "camera", "takeoff", "yaw left", "yaw right",
                     "climb", "descend", "camera latency", "land"]
    assert report["ok"] and all(s["ok"] for s in report["steps"])
    yaw_left = report["steps"][6]
    assert yaw_left["commanded"] < 0 and yaw_left["measured"] < 0 and yaw_left["unit"] == "deg/s"
    assert "commanded" in proc.stdout and "measured" in proc.stdout  # the table
    assert not peer.flying


def test_a_video_lag_that_the_config_does_not_know_is_measured_in_flight(state_port):
    """The stream lags 1.2 s (tello.video_latency_s says 0): once the vehicle has yawed, the backend stamps its
    frames 1.2 s old, and the safety layer sees them as stale."""
    peer, cfg = make(state_port, video=True, video_delay_s=1.2)
    try:
        with TelloVehicle(cfg) as tello:
            assert wait_until(lambda: tello.latest_frame() is not None, 5.0)
            tello.takeoff()
            assert tello.video_latency_s() == 0.0
            for sign in (1, -1, 1, -1):
                fly(tello, VelocityCommand(yaw_rate_rad_s=sign * math.radians(40)), 2.0)
            fly(tello, VelocityCommand.zero(), 3.0)
            assert wait_until(lambda: tello.latency.latency_s is not None, 6.0)
            assert tello.video_latency_s() == pytest.approx(1.2, abs=0.25)
            frame = tello.latest_frame()
            assert time.monotonic() - frame.stamp == pytest.approx(1.2, abs=0.3)
    finally:
        peer.stop()
