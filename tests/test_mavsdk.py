"""The MAVSDK backend through MAVSDK's native library against the PX4-flavoured MAVLink peer on 127.0.0.1."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")
mavsdk = pytest.importorskip("mavsdk")
if not hasattr(mavsdk, "Configuration"):
    pytest.skip("the MAVSDK backend needs mavsdk >= 4 (the native binding)", allow_module_level=True)

from tnr_air.config import MavlinkConfig, load_config, replace  # noqa: E402
from tnr_air.values import VelocityCommand
from tnr_air.vehicles import create_vehicle  # noqa: E402
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.vehicles.mavlink import M  # noqa: E402
from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle, mavsdk_url  # noqa: E402
from tnr_air.standins.mavlink_peer import MavlinkPeer  # noqa: E402
from vehicle_helpers import check_body_frame_motion, fly, free_port, mavlink_pair, run_cli  # noqa: E402


def px4_pair(**cfg_kw):
    """A started PX4 stand-in sending to a fresh port (as PX4 SITL does to 14540) and a config listening there."""
    return mavlink_pair("px4", url="mavsdk", **cfg_kw)


def test_connection_urls():
    assert mavsdk_url("udpin://0.0.0.0:14540", 57600) == "udpin://0.0.0.0:14540"
    assert mavsdk_url("udpin:0.0.0.0:14550", 57600) == "udpin://0.0.0.0:14550"
    assert mavsdk_url("udp://:14540", 57600) == "udpin://0.0.0.0:14540"  # MAVSDK 1.x's form
    assert mavsdk_url("serial:///dev/ttyS1:115200", 57600) == "serial:///dev/ttyS1:115200"
    assert mavsdk_url("udpout:192.168.1.10:14540", 57600) == "udpout://192.168.1.10:14540"
    assert mavsdk_url("tcp:127.0.0.1:5760", 57600) == "tcpout://127.0.0.1:5760"
    assert mavsdk_url("/dev/ttyACM0,921600", 57600) == "serial:///dev/ttyACM0:921600"
    assert mavsdk_url("/dev/ttyUSB0", 57600) == "serial:///dev/ttyUSB0:57600"
    with pytest.raises(VehicleError, match="baud"):
        mavsdk_url("/dev/ttyUSB0,fast", 57600)
    with pytest.raises(VehicleError, match="MAVSDK URL"):
        mavsdk_url("somewhere", 57600)
    with pytest.raises(VehicleError, match="signing"):
        MavsdkVehicle(MavlinkConfig(signing_key_file="link.key")).connect()


def test_connect_recognises_px4_and_gets_telemetry():
    peer, cfg = px4_pair()
    try:
        with create_vehicle("mavsdk", replace(load_config(), mavlink=cfg)) as v:
            info = v.info()
            assert info["autopilot"] == "px4" and info["firmware"] == "1.15.2"
            assert wait_until(lambda: v.telemetry().battery_pct == pytest.approx(95.0) and v.position_estimate_ok()
                              and v.telemetry().yaw_rad is not None, 3.0)
            t = v.telemetry()
            assert t.mode == "POSCTL" and not t.armed and not t.flying and t.link_ok
            assert t.position_ned_m == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
            assert wait_until(lambda: M.MAV_TYPE_ONBOARD_CONTROLLER in peer.companion_types, 1.5)
            # what MAVSDK asks a PX4 for, and gets
            assert (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED) in peer.acks
    finally:
        peer.stop()


def test_arm_refusal_fails_with_px4s_words():
    port = free_port()
    with MavlinkPeer("px4", f"udpout:127.0.0.1:{port}", position_estimate_after_s=60.0) as peer:
        with MavsdkVehicle(MavlinkConfig(connect=f"udpin://127.0.0.1:{port}", heartbeat_timeout_s=3.0,
                                         arm_timeout_s=1.0)) as v:
            with pytest.raises(VehicleError) as err:
                v.arm()
            assert "Arming denied: no valid position estimate" in str(err.value)
            assert "COMMAND_DENIED" in str(err.value)
        assert not peer.armed


def test_takeoff_then_body_frame_velocity_moves_the_vehicle_the_right_way():
    peer, cfg = px4_pair()
    try:
        with MavsdkVehicle(cfg) as v:
            v.takeoff()
            t = v.telemetry()
            assert t.flying and t.armed and t.altitude_m == pytest.approx(1.2, abs=0.3)
            assert t.mode == "OFFBOARD" and peer.mode == "OFFBOARD"
            assert peer.params["MIS_TAKEOFF_ALT"] == pytest.approx(1.2)

            yaw0 = peer.uav.pose().yaw_rad
            fly(v, VelocityCommand(yaw_rate_rad_s=math.radians(45)), 0.8)
            yaw1 = peer.uav.pose().yaw_rad
            assert yaw1 - yaw0 > math.radians(25)  # positive yaw rate turns clockwise (seen from above)
            assert wait_until(lambda: abs(math.remainder(v.telemetry().yaw_rad - peer.uav.pose().yaw_rad,
                                                         2 * math.pi)) < 0.2, 0.5)

            check_body_frame_motion(v, peer)
            assert peer.setpoint_frames == {M.MAV_FRAME_BODY_NED}  # PX4's body frame for offboard velocity

            # the caller goes quiet: the watchdog holds OFFBOARD with zero velocity, not the last command
            v.send_velocity(VelocityCommand(forward_m_s=1.0))
            time.sleep(cfg.command_timeout_s + 0.7)
            assert peer.mode == "OFFBOARD" and math.hypot(*peer.uav.velocity_ned()[:2]) < 0.15
        assert not peer.uav.is_airborne()  # leaving the block landed
        assert "AUTO.LAND" in peer.mode_history
    finally:
        peer.stop()


def test_pilot_override_stops_commanding_and_keeps_the_pilots_mode():
    peer, cfg = px4_pair()
    try:
        with MavsdkVehicle(cfg) as v:
            v.takeoff()
            fly(v, VelocityCommand(forward_m_s=0.5), 0.3)
            peer.pilot_set_mode("POSCTL")
            assert wait_until(lambda: v.telemetry().pilot_override, 1.6)  # the next 1 Hz heartbeat
            time.sleep(0.1)
            n = peer.received_setpoints
            time.sleep(0.3)
            assert peer.received_setpoints == n
            with pytest.raises(VehicleError, match="pilot override"):
                v.send_velocity(VelocityCommand(forward_m_s=0.5))
            assert "POSCTL" in v.telemetry().extra["override_reason"]
        assert peer.mode == "POSCTL" and peer.uav.is_airborne()  # no Hold over the pilot, no landing
        assert peer.received_setpoints == n
    finally:
        peer.stop()


def test_link_loss_stops_commanding():
    peer, cfg = px4_pair()
    try:
        with MavsdkVehicle(cfg) as v:
            v.takeoff()
            v.send_velocity(VelocityCommand(forward_m_s=0.3))
            peer.go_silent()
            assert wait_until(lambda: not v.telemetry().link_ok, 2.5)
            time.sleep(0.1)
            n = peer.received_setpoints
            time.sleep(0.3)
            assert peer.received_setpoints == n
            with pytest.raises(VehicleError, match="link lost"):
                v.send_velocity(VelocityCommand(forward_m_s=0.3))
    finally:
        peer.stop()


def _children(pid: int) -> list[int]:
    """Processes whose parent is `pid`, from /proc."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_vehicle_check_fly_with_mavsdk(tmp_path):
    """`tnr-air vehicle check --vehicle mavsdk --fly` end to end."""
    peer, cfg = px4_pair()
    out = tmp_path / "mavsdk.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "mavsdk", "--connect", cfg.connect, "--fly", "--height", "1.2",
                       "--step-s", "1.2", "--json", out, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        report = __import__("json").loads(out.read_text())
        assert report["ok"] and report["info"]["autopilot"] == "px4" and report["info"]["backend"] == "mavsdk"
        assert [s["name"] for s in report["steps"]] == [
            "link", "streams", "position estimate", "battery", "mode", "failsafe", "camera", "takeoff", "yaw left",
            "yaw right", "climb", "descend", "camera latency", "land"]
        assert not peer.uav.is_airborne()
    finally:
        peer.stop()
