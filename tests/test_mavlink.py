"""The MAVLink backend through the real pymavlink stack against the ArduPilot- and PX4-flavoured peer on
127.0.0.1."""

from __future__ import annotations

import math
import os
import re
import socket
import struct
import threading
import time

import pytest

pytest.importorskip("pymavlink")

from tnr_air.config import MavlinkConfig  # noqa: E402
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.vehicles.mavlink import (HEIGHT_VELOCITY_YAW_RATE_MASK, VELOCITY_YAW_RATE_MASK, M, MavlinkVehicle,  # noqa: E402
                                     connection_args, load_signing_key)
from tnr_air.standins.mavlink_peer import MavlinkPeer  # noqa: E402
from vehicle_helpers import check_body_frame_motion, fly, free_port, mavlink_pair, quick_uav, run_cli, start_cli  # noqa: E402

FLAVOURS = ("ardupilot", "px4")


def pair(flavour: str, peer_kw: dict | None = None, **cfg_kw):
    return mavlink_pair(flavour, peer_kw, **cfg_kw)


def test_connection_strings_and_signing_keys(tmp_path):
    assert connection_args("/dev/ttyACM0,57600", 115200) == ("/dev/ttyACM0", 57600)
    assert connection_args("udpin:0.0.0.0:14550", 57600) == ("udpin:0.0.0.0:14550", 57600)
    assert connection_args("tcp:127.0.0.1:5760", 57600) == ("tcp:127.0.0.1:5760", 57600)
    with pytest.raises(VehicleError, match="baud"):
        connection_args("/dev/ttyUSB0,fast", 57600)
    key = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(key)
    (tmp_path / "hex.key").write_text(key.hex() + "\n")
    (tmp_path / "bad.key").write_text("short")
    assert load_signing_key(str(tmp_path / "raw.key")) == key
    assert load_signing_key(str(tmp_path / "hex.key")) == key
    with pytest.raises(VehicleError, match="32 raw bytes"):
        load_signing_key(str(tmp_path / "bad.key"))
    with pytest.raises(VehicleError, match="not found"):
        load_signing_key(str(tmp_path / "missing.key"))


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_connect_recognises_the_autopilot_and_gets_telemetry(flavour):
    peer, cfg = pair(flavour)
    try:
        with MavlinkVehicle(cfg) as v:
            info = v.info()
            assert info["autopilot"] == flavour
            assert info["firmware"] == ("4.5.7" if flavour == "ardupilot" else "1.15.2")
            assert wait_until(lambda: v.telemetry().battery_pct == 95.0 and v.position_estimate_ok(), 2.0)
            assert v.telemetry().mode == ("STABILIZE" if flavour == "ardupilot" else "POSCTL")
            assert wait_until(lambda: peer.gcs_heartbeats >= 1, 1.5)
            assert peer.companion_types == {M.MAV_TYPE_ONBOARD_CONTROLLER}
            asked = {msg_id for kind, msg_id, _ in peer.stream_requests if kind == "interval"}
            assert {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
                    M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE} <= asked
    finally:
        peer.stop()


def test_ardupilot_is_silent_until_asked_and_old_firmware_gets_data_streams():
    peer, cfg = pair("ardupilot", peer_kw=dict(message_interval_supported=False))
    try:
        with MavlinkVehicle(cfg) as v:
            wanted = {M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTENDED_STATUS}
            assert wait_until(lambda: wanted <= {gid for kind, gid, _ in peer.stream_requests
                                                 if kind == "data_stream"}, 1.0)
            assert wait_until(lambda: v.telemetry().yaw_rad is not None and v.telemetry().battery_pct, 2.0)
    finally:
        peer.stop()
    # without a request, nothing but heartbeats
    port = free_port()
    with MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}") as quiet:
        from pymavlink import mavutil

        listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)
        try:
            kinds = set()
            end = time.monotonic() + 1.2
            while time.monotonic() < end:
                msg = listener.recv_match(blocking=True, timeout=0.1)
                if msg is not None:
                    kinds.add(msg.get_type())
            assert kinds == {"HEARTBEAT"}
        finally:
            listener.close()
        assert quiet.mode == "STABILIZE"


@pytest.mark.parametrize("flavour,words", [("ardupilot", "PreArm: Need Position Estimate"),
                                           ("px4", "Arming denied: no valid position estimate")])
def test_arm_refusal_fails_with_the_autopilots_words(flavour, words):
    peer, cfg = pair(flavour, peer_kw=dict(position_estimate_after_s=60.0), arm_timeout_s=1.0)
    try:
        with MavlinkVehicle(cfg) as v:
            if flavour == "ardupilot":
                v.set_mode("GUIDED")  # accepted disarmed; ArduCopter wants the estimate to arm in GUIDED
            with pytest.raises(VehicleError) as err:
                v.arm()
            assert words in str(err.value) and "MAV_RESULT_" in str(err.value)
            assert not peer.armed
    finally:
        peer.stop()


@pytest.mark.parametrize("flavour", FLAVOURS)
def test_takeoff_waits_for_the_position_estimate_then_body_frame_velocity(flavour):
    peer, cfg = pair(flavour, peer_kw=dict(position_estimate_after_s=60.0))
    # the estimate comes once the backend is waiting for it (tnr_air.vehicles.autopilot.wait_ready)
    helper = threading.Timer(1.5, lambda: setattr(peer, "position_estimate_after_s", 0.0))
    helper.start()
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            helper.join()
            t = v.telemetry()
            assert t.flying and t.armed and t.altitude_m == pytest.approx(1.2, abs=0.3)
            assert t.mode == ("GUIDED" if flavour == "ardupilot" else "OFFBOARD")
            arm_results = [r for c, r in peer.acks if c == M.MAV_CMD_COMPONENT_ARM_DISARM]
            assert arm_results == [M.MAV_RESULT_ACCEPTED]  # not tried (nor refused) before the estimate

            yaw0 = peer.uav.pose().yaw_rad
            fly(v, VelocityCommand(yaw_rate_rad_s=math.radians(45)), 0.8)
            yaw1 = peer.uav.pose().yaw_rad
            assert yaw1 - yaw0 > math.radians(25)  # positive yaw rate turns clockwise (seen from above)
            assert v.telemetry().yaw_rad == pytest.approx(yaw1, abs=0.2)

            check_body_frame_motion(v, peer)
            if flavour == "ardupilot":  # GUIDED holds the height by itself
                assert peer.setpoint_masks == {VELOCITY_YAW_RATE_MASK}
                assert peer.setpoint_frames == {M.MAV_FRAME_BODY_OFFSET_NED}
            else:  # PX4 is given the height to hold with the velocity (and before it reports a heading, none)
                assert HEIGHT_VELOCITY_YAW_RATE_MASK in peer.setpoint_masks
                assert peer.setpoint_masks <= {HEIGHT_VELOCITY_YAW_RATE_MASK, VELOCITY_YAW_RATE_MASK}
                assert M.MAV_FRAME_LOCAL_NED in peer.setpoint_frames
        assert not peer.uav.is_airborne()  # leaving the block landed
        if flavour == "ardupilot":
            assert peer.mode_history[-1] == "LAND"
        else:  # PX4 lands in AUTO.LAND, then goes back to the mode it was in: OFFBOARD, as PX4 SITL does
            assert peer.mode_history[-2:] == ["AUTO.LAND", "OFFBOARD"]
    finally:
        peer.stop()


@pytest.mark.parametrize("flavour,pilot_mode", [("ardupilot", "LOITER"), ("px4", "POSCTL")])
def test_pilot_override_stops_commanding(flavour, pilot_mode):
    peer, cfg = pair(flavour)
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            fly(v, VelocityCommand(forward_m_s=0.5), 0.3)
            peer.pilot_set_mode(pilot_mode)
            assert wait_until(lambda: v.telemetry().pilot_override, 1.6)  # the next 1 Hz heartbeat
            n = peer.received_setpoints
            time.sleep(0.3)
            assert peer.received_setpoints == n
            with pytest.raises(VehicleError, match="pilot override"):
                v.send_velocity(VelocityCommand(forward_m_s=0.5))
            assert "override_reason" in v.telemetry().extra and pilot_mode in v.telemetry().extra["override_reason"]
        assert peer.mode == pilot_mode and peer.uav.is_airborne()  # leaving the block did not land
        assert peer.received_setpoints == n
    finally:
        peer.stop()


def test_link_loss_stops_commanding():  # the same code path for both flavours
    peer, cfg = pair("ardupilot")
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            v.send_velocity(VelocityCommand(forward_m_s=0.3))
            peer.go_silent()
            assert wait_until(lambda: not v.telemetry().link_ok, 2.5)
            n = peer.received_setpoints
            time.sleep(0.3)
            assert peer.received_setpoints == n
            with pytest.raises(VehicleError, match="link lost"):
                v.send_velocity(VelocityCommand(forward_m_s=0.3))
    finally:
        peer.stop()


def test_px4_offboard_needs_a_prior_setpoint_stream_and_falls_back_when_it_stops():
    peer, cfg = pair("px4", ack_timeout_s=1.0, command_timeout_s=0.3)
    try:
        with MavlinkVehicle(cfg) as v:
            with pytest.raises(VehicleError, match="Offboard is currently not available"):
                v.set_mode("OFFBOARD")
            assert peer.mode == "POSCTL"
            v.takeoff()  # streams first, then switches
            assert peer.mode == "OFFBOARD"
            # the caller goes quiet: the keep-alive holds OFFBOARD with zero velocity (until the dead-man, whose
            # hand-back tests/test_faults.py checks on a real hung process)
            v.send_velocity(VelocityCommand(forward_m_s=1.0))
            time.sleep(1.0)
            assert peer.mode == "OFFBOARD" and abs(peer.uav.velocity_ned()[0]) < 0.1
    finally:
        peer.stop()


def test_garbage_on_the_link_does_not_crash_the_backend():  # one parser for both flavours
    flavour = "px4"
    peer, cfg = pair(flavour)
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            rng = __import__("random").Random(7)
            # (a 16-bit CRC lets about 1 in 65536 random frames through; a truncated ATTITUDE that slips
            # through only disturbs one attitude sample)
            att = peer.conn.mav.attitude_encode(0, 0.1, 0.1, 0.1, 0, 0, 0).pack(peer.conn.mav)
            for i in range(50):
                junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
                peer.inject_raw(junk)
                peer.inject_raw(att[: rng.randrange(1, len(att))])  # truncated frames
                peer.inject_raw(b"\xfd" + struct.pack("<B", 255) + junk[:20])  # a v2 start with a bad length
            before = v.telemetry().position_ned_m
            fly(v, VelocityCommand(forward_m_s=1.0), 0.8)
            after = v.telemetry().position_ned_m
            assert v.telemetry().link_ok and after[0] - before[0] > 0.3
            assert v.info()["autopilot"] == flavour
    finally:
        peer.stop()


def test_tcp_link_as_ardupilot_sitl_serves_it():
    port = free_port(socket.SOCK_STREAM)
    peer = MavlinkPeer("ardupilot", f"tcpin:127.0.0.1:{port}").start()
    try:
        with MavlinkVehicle(MavlinkConfig(connect=f"tcp:127.0.0.1:{port}", heartbeat_timeout_s=3.0)) as v:
            assert v.info()["autopilot"] == "ardupilot"
            assert wait_until(lambda: v.telemetry().battery_pct is not None, 2.0)
    finally:
        peer.stop()


def test_signing_with_a_shared_key_and_refusal_of_unsigned(tmp_path):
    key = os.urandom(32)
    (tmp_path / "link.key").write_bytes(key)
    port = free_port()
    with MavlinkPeer("px4", f"udpout:127.0.0.1:{port}", signing_key=key):
        cfg = MavlinkConfig(connect=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=3.0,
                            signing_key_file=str(tmp_path / "link.key"))
        with MavlinkVehicle(cfg) as v:
            assert v.info()["autopilot"] == "px4"
    port = free_port()
    with MavlinkPeer("px4", f"udpout:127.0.0.1:{port}"):  # unsigned autopilot
        cfg = MavlinkConfig(connect=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=1.0,
                            signing_key_file=str(tmp_path / "link.key"))
        with pytest.raises(VehicleError, match="signing"):
            MavlinkVehicle(cfg).connect()


def test_vehicle_check_fly_against_ardupilot_and_px4(tmp_path):
    """`tnr-air vehicle check --vehicle mavlink --fly` end to end against both flavours at once."""
    runs = []
    try:
        for flavour in FLAVOURS:
            port = free_port()
            peer = MavlinkPeer(flavour, f"udpout:127.0.0.1:{port}", climb_m_s=3.0, land_m_s=3.0,
                               uav=quick_uav(flavour)).start()
            out = tmp_path / f"{flavour}.json"
            proc = start_cli("vehicle", "check", "--vehicle", "mavlink", "--connect", f"udpin:127.0.0.1:{port}",
                             "--fly", "--height", "1.2", "--step-s", "1.2", "--json", out)
            runs.append((flavour, peer, proc, out))
        for flavour, peer, proc, out in runs:
            text, _ = proc.communicate(timeout=60)
            assert proc.returncode == 0, f"{flavour}:\n{text}"
            report = __import__("json").loads(out.read_text())
            assert report["ok"] and report["info"]["autopilot"] == flavour
            assert [s["name"] for s in report["steps"]] == [
                "link", "streams", "position estimate", "battery", "mode", "failsafe", "camera", "takeoff", "yaw left",
                "yaw right", "climb", "descend", "camera latency", "land"]
            climb = next(s for s in report["steps"] if s["name"] == "climb")
            assert climb["measured"] == pytest.approx(climb["commanded"], rel=0.5)
            assert not peer.uav.is_airborne()
    finally:
        for _, peer, proc, _ in runs:
            if proc.poll() is None:
                proc.kill()
            peer.stop()


def test_vehicle_check_reads_a_late_yaw_at_its_rate(tmp_path):
    """A check's yaw step over MAVSDK began to turn half a second after the command and read -39, then -33 deg/s
    for a commanded -20: a late response was fitted as a slow vehicle and its steady rate extrapolated. A PX4
    whose setpoints take effect 0.45 s late must pass, with the dead time in the note."""
    port = free_port()
    peer = MavlinkPeer("px4", f"udpout:127.0.0.1:{port}", climb_m_s=3.0, land_m_s=3.0,
                       uav=quick_uav("px4", command_delay_s=0.45)).start()
    out = tmp_path / "late.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "mavlink", "--connect", f"udpin:127.0.0.1:{port}", "--fly",
                       "--height", "1.2", "--step-s", "1.2", "--json", out, timeout=60)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    finally:
        peer.stop()
    steps = {s["name"]: s for s in __import__("json").loads(out.read_text())["steps"]}
    for name in ("yaw left", "yaw right"):
        assert steps[name]["measured"] == pytest.approx(steps[name]["commanded"], rel=0.2), steps[name]
        dead = float(re.search(r"dead time ([\d.]+) s", steps[name]["note"]).group(1))
        assert 0.3 <= dead <= 0.6, steps[name]["note"]


def test_sim_camera_renders_from_the_pose_the_autopilot_reports():
    from tnr_air.standins.scene import PanoramaScene

    peer, cfg = pair("px4", camera="sim")
    scene = PanoramaScene(160, 120)
    seen = []

    def source(pose):
        seen.append(pose)
        return scene(pose)

    try:
        with MavlinkVehicle(cfg, frame_source=source) as v:
            assert wait_until(lambda: v.latest_frame() is not None, 2.0)
            assert v.latest_frame().image.shape == (120, 160, 3)
            assert seen[-1].x_m == pytest.approx(peer.uav.pose().x_m, abs=0.05)
    finally:
        peer.stop()


def test_vehicle_check_exits_non_zero_with_the_refusal_in_its_json(tmp_path):
    port = free_port()
    config = tmp_path / "px4.yaml"
    config.write_text("mavlink:\n  arm_timeout_s: 1.0\n  boot_timeout_s: 1.0\n  heartbeat_timeout_s: 3.0\n")
    out = tmp_path / "check.json"
    with MavlinkPeer("px4", f"udpout:127.0.0.1:{port}", position_estimate_after_s=60.0) as peer:
        proc = run_cli("vehicle", "check", "--vehicle", "mavlink", "--config", config, "--connect",
                       f"udpin:127.0.0.1:{port}", "--fly", "--json", out, timeout=60)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = __import__("json").loads(out.read_text())
    assert not report["ok"] and report["steps"][0] == {**report["steps"][0], "name": "link", "ok": True}
    steps = {s["name"]: s for s in report["steps"]}
    assert not steps["position estimate"]["ok"]
    assert "no position estimate from the autopilot within 1 s" in steps["position estimate"]["note"]
    assert report["steps"][-1] == {**report["steps"][-1], "name": "flight", "ok": False,
                                   "note": "not flown: no position estimate"}
    assert not any(c == M.MAV_CMD_COMPONENT_ARM_DISARM for c, _ in peer.acks)  # nothing was tried
    assert "FAIL" in proc.stdout


def test_opencv_camera_reads_a_file_as_rgb(tmp_path):
    cv2 = pytest.importorskip("cv2")
    import numpy as np

    from tnr_air.vehicles.camera import OpenCvCamera

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for _ in range(20):
        writer.write(np.full((48, 64, 3), (255, 0, 0), np.uint8))  # blue, in OpenCV's BGR order
    writer.release()
    cam = OpenCvCamera(str(path))
    cam.start()
    try:
        assert wait_until(lambda: cam.latest() is not None, 2.0)
        frame = cam.latest()
        assert frame.image.shape == (48, 64, 3)
        r, g, b = frame.image.reshape(-1, 3).mean(axis=0)
        assert b > 200 and r < 50  # RGB now
    finally:
        cam.close()
    with pytest.raises(VehicleError, match="cannot open"):
        OpenCvCamera(str(tmp_path / "missing.avi")).start()
