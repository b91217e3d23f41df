"""The Tello backend through the real djitellopy client against the stand-in Tello on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("djitellopy")
pytest.importorskip("av")

from tnr_air.config import TelloConfig  # noqa: E402
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.standins.flight import PeerUav  # noqa: E402
from tnr_air.standins.tello_peer import TelloPeer  # noqa: E402
from tnr_air.vehicles.tello import TelloVehicle, rc_from_velocity  # noqa: E402


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def state_port() -> int:
    # djitellopy binds its state socket once per process: every backend in this process shares the port
    return free_udp_port()


def quick_uav() -> PeerUav:
    """The Tello's dynamics, climbing and landing faster to keep the tests short."""
    return PeerUav("tello", max_vertical_m_s=2.0)


def make(state_port: int, video: bool = False, **peer_kw):
    video_port = free_udp_port()
    peer = TelloPeer(client_state_port=state_port, client_video_port=video_port, climb_m_s=2.0, uav=quick_uav(),
                     **peer_kw).start()
    cfg = TelloConfig(host="127.0.0.1", command_port=peer.address[1], local_command_port=0, state_port=state_port,
                      video_ip="127.0.0.1", video_port=video_port, video=video, response_timeout_s=2.0,
                      retry_count=1, link_timeout_s=0.6, takeoff_height_m=1.0)
    return peer, cfg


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
        other = TelloConfig(**{**cfg.__dict__, "state_port": free_udp_port()})
        with pytest.raises(VehicleError, match="once"):
            TelloVehicle(other).connect()
    finally:
        peer.stop()


def test_killed_process_stops_rc_and_the_tello_lands_itself(state_port, tmp_path):
    """When tnr-air dies mid-flight, no setpoint keeps flowing; the Tello's own 15 s (here 1 s) timeout lands it."""
    peer = TelloPeer(client_state_port=free_udp_port(), auto_land_s=1.0, climb_m_s=2.0, uav=quick_uav()).start()
    script = tmp_path / "fly.py"
    script.write_text(textwrap.dedent(f"""
        import time
        from tnr_air.config import TelloConfig
        from tnr_air.values import VelocityCommand
        from tnr_air.vehicles.tello import TelloVehicle
        cfg = TelloConfig(host="127.0.0.1", command_port={peer.address[1]}, local_command_port=0,
                          state_port={peer.client_state_port}, video=False, response_timeout_s=2, retry_count=1)
        v = TelloVehicle(cfg)
        v.connect()
        v.takeoff()
        print("flying", flush=True)
        for _ in range(600):  # bounded: 30 s
            v.send_velocity(VelocityCommand(forward_m_s=0.2))
            time.sleep(0.05)
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "flying"
        assert wait_until(lambda: len(peer.rc_history) > 5, 3.0)
        proc.kill()
        proc.wait(timeout=5)
        time.sleep(0.2)
        n = len(peer.rc_history)
        time.sleep(0.5)
        assert len(peer.rc_history) == n
        assert wait_until(lambda: not peer.flying, 4.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.stop()


def test_vehicle_check_fly_against_the_stand_in(tmp_path):
    """`tnr-air vehicle check --vehicle tello --fly` end to end, in its own process (djitellopy's ports)."""
    state = free_udp_port()
    peer = TelloPeer(client_state_port=state, climb_m_s=2.0, uav=quick_uav()).start()
    config = tmp_path / "tello.yaml"
    config.write_text(f"tello:\n  host: 127.0.0.1\n  command_port: {peer.address[1]}\n  local_command_port: 0\n"
                      f"  state_port: {state}\n  video: false\n  response_timeout_s: 2.0\n  retry_count: 1\n")
    out = tmp_path / "check.json"
    try:
        proc = subprocess.run([sys.executable, "-m", "tnr_air.cli", "vehicle", "check", "--vehicle", "tello",
                               "--config", str(config), "--fly", "--height", "1.0", "--step-s", "1.2",
                               "--json", str(out)], capture_output=True, text=True, timeout=60)
    finally:
        peer.stop()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = __import__("json").loads(out.read_text())
    names = [s["name"] for s in report["steps"]]
    assert names == ["connect", "takeoff", "yaw left", "yaw right", "climb", "descend", "land"]
    assert report["ok"] and all(s["ok"] for s in report["steps"])
    yaw_left = report["steps"][2]
    assert yaw_left["commanded"] < 0 and yaw_left["measured"] < 0 and yaw_left["unit"] == "deg/s"
    assert "commanded" in proc.stdout and "measured" in proc.stdout  # the table
    assert not peer.flying
