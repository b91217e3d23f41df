"""Missions as pilots fly them, through the real pymavlink and MAVSDK stacks against the stand-ins: starting from
the RC switch, ground robots from the command line, and teach-then-repeat on one autopilot without a restart."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("pymavlink")

from tnr_air.route import RouteMap  # noqa: E402
from tnr_air.standins.mavlink_peer import MavlinkPeer  # noqa: E402
from tnr_air.values import VelocityCommand  # noqa: E402
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.vehicles.mavlink import M, MavlinkVehicle  # noqa: E402
from vehicle_helpers import cli_env, fly, free_port, mavlink_pair, run_cli  # noqa: E402


def _backend(name: str):
    if name == "mavsdk":
        mavsdk = pytest.importorskip("mavsdk")
        if not hasattr(mavsdk, "Configuration"):
            pytest.skip("the MAVSDK backend needs mavsdk >= 4")
        from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle

        return MavsdkVehicle
    return MavlinkVehicle


# --- start from the RC switch ----------------------------------------------------------------------------------

@pytest.mark.parametrize("backend,flavour", [("mavlink", "ardupilot"), ("mavlink", "px4")])
def test_the_pilot_starts_tnr_air_with_the_mode_switch_and_takes_it_back(backend, flavour):
    Backend = _backend(backend)
    peer, cfg = mavlink_pair(flavour, url="mavsdk" if backend == "mavsdk" else "pymavlink")
    command_mode = "GUIDED" if flavour == "ardupilot" else "OFFBOARD"
    try:
        with Backend(cfg) as v:
            started = []
            waiter = threading.Thread(target=lambda: started.append(v.await_pilot_start()), daemon=True)
            waiter.start()
            time.sleep(1.0)
            assert not started and not peer.armed  # it waits, and commands nothing, on the ground
            peer.pilot_takeoff(1.5)  # the pilot takes off by hand and flies to the start
            assert wait_until(lambda: peer.uav.altitude_m > 1.0, 5.0)
            peer.pilot_sticks(forward_m_s=0.5)
            time.sleep(1.0)
            peer.pilot_sticks()
            assert not started
            peer.pilot_set_mode(command_mode)  # PX4 takes it: the zero setpoints were already streaming
            waiter.join(timeout=5.0)
            assert started == [f"the pilot selected {command_mode}"]
            fly(v, VelocityCommand(yaw_rate_rad_s=math.radians(30)), 1.0)
            assert peer.uav.yaw_rate() > math.radians(10)  # tnr-air commands now
            peer.pilot_set_mode("LOITER" if flavour == "ardupilot" else "POSCTL")  # flipped back
            assert wait_until(lambda: v.telemetry().pilot_override, 2.0)
            n = peer.received_setpoints
            time.sleep(0.3)
            assert peer.received_setpoints == n  # control is back with the pilot, at once
            with pytest.raises(VehicleError, match="pilot override"):
                v.send_velocity(VelocityCommand(forward_m_s=0.3))
        assert peer.uav.is_airborne()  # nothing landed over the pilot
    finally:
        peer.stop()


def test_a_raised_rc_channel_starts_tnr_air_which_then_switches_to_guided():
    peer, cfg = mavlink_pair("ardupilot")
    try:
        with MavlinkVehicle(cfg) as v:
            peer.pilot_takeoff(1.5)
            assert wait_until(lambda: peer.uav.altitude_m > 1.0, 5.0)
            peer.pilot_set_channel(7, 1100)
            started = []
            waiter = threading.Thread(target=lambda: started.append(v.await_pilot_start(channel=7)), daemon=True)
            waiter.start()
            assert wait_until(lambda: v.rc_channel_us(7) == 1100, 3.0)
            time.sleep(0.3)  # the wait has seen the switch down
            peer.pilot_set_channel(7, 1900)
            waiter.join(timeout=5.0)
            assert started == ["RC channel 7 raised"]
            assert peer.mode == "GUIDED" and v.telemetry().mode == "GUIDED" and v.commanding
    finally:
        peer.stop()


@pytest.mark.parametrize("left_up", ["channel", "mode"])
def test_a_restarted_tnr_air_takes_no_command_from_a_switch_left_up(left_up):
    """A service restarted mid-flight finds the switch where the last flight left it (channel 7 up, or the
    vehicle still in GUIDED, hovering): that is no handover. Only a new one starts it."""
    peer, cfg = mavlink_pair("ardupilot")
    try:
        peer.pilot_takeoff(1.5)
        assert wait_until(lambda: peer.uav.altitude_m > 1.0, 10.0)
        if left_up == "channel":
            peer.pilot_set_channel(7, 1900)
        else:
            peer.pilot_set_mode("GUIDED")
        with MavlinkVehicle(cfg) as v:
            started = []
            waiter = threading.Thread(target=lambda: started.append(v.await_pilot_start(channel=7)), daemon=True)
            waiter.start()
            time.sleep(2.0)
            assert not started and peer.received_setpoints == 0  # nothing commanded from the old switch
            if left_up == "channel":
                peer.pilot_set_channel(7, 1100)
                time.sleep(0.5)
                peer.pilot_set_channel(7, 1900)
            else:
                peer.pilot_set_mode("LOITER")
                time.sleep(1.5)  # a heartbeat or two in LOITER
                peer.pilot_set_mode("GUIDED")
            waiter.join(timeout=5.0)
            assert started == ["RC channel 7 raised" if left_up == "channel" else "the pilot selected GUIDED"]
            assert v.commanding
    finally:
        peer.stop()


def test_start_on_switch_is_refused_on_a_tello_and_through_mavsdk(tmp_path):
    proc = run_cli("repeat", "--vehicle", "tello", "--start-on-switch", "--route", tmp_path / "r.db", timeout=60)
    assert proc.returncode == 3 and "a Tello has no mode switch" in proc.stderr, proc.stderr
    _backend("mavsdk")
    from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle

    peer, cfg = mavlink_pair("px4", url="mavsdk")
    try:
        with MavsdkVehicle(cfg) as v:
            with pytest.raises(VehicleError, match="--vehicle mavlink for --start-on-switch"):
                v.await_pilot_start()
    finally:
        peer.stop()


# --- ground robots from the command line --------------------------------------------------------------------------

def test_rover_check_drives_turns_and_stops_after_waiting_for_guided(tmp_path):
    """Started together with the Rover: GUIDED is refused until its position estimate is ready; the check waits
    as long as arming would, then drives forward, turns both ways and stops, with no takeoff and no altitude."""
    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", rover=True, position_estimate_after_s=5.0).start()
    config = tmp_path / "ground.yaml"
    config.write_text((__import__("pathlib").Path(__file__).parents[1] / "configs" / "ground.yaml").read_text()
                      .replace("camera: \"0\"", "camera: \"\""))
    out = tmp_path / "check.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "rover", "--config", config, "--connect",
                       f"udpin:127.0.0.1:{port}", "--fly", "--step-s", "2.0", "--json", out, timeout=120)
        report = json.loads(out.read_text())
        assert proc.returncode == 0, proc.stdout + proc.stderr
        names = [s["name"] for s in report["steps"]]
        assert names[-5:] == ["take command", "drive forward", "turn left", "turn right", "stop"]
        assert "takeoff" not in names and "climb" not in names
        drive = report["steps"][names.index("drive forward")]
        assert drive["measured"] == pytest.approx(0.5, rel=0.3)
        assert (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED) in peer.acks
        assert (M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_UNSUPPORTED) not in peer.acks  # never asked for a takeoff
        assert "GUIDED" in peer.mode_history
    finally:
        peer.stop()


def test_the_ground_adapter_waits_for_guided_while_the_rover_boots():
    from ground.adapter import mavlink_rover
    from tnr_air.config import load_config, replace

    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", rover=True, position_estimate_after_s=4.0).start()
    cfg = load_config(__import__("pathlib").Path(__file__).parents[1] / "configs" / "ground.yaml")
    cfg = replace(cfg, mavlink=replace(cfg.mavlink, connect=f"udpin:127.0.0.1:{port}", camera="",
                                       heartbeat_timeout_s=3.0, arm_timeout_s=20.0))
    try:
        with mavlink_rover(cfg) as rover:
            rover.takeoff()  # arm and take command: GUIDED is refused until the estimate is ready
            assert "Flight mode change failed" in peer.statustexts and peer.mode == "GUIDED"
            height = peer.uav.altitude_m
            fly(rover, VelocityCommand(forward_m_s=0.5, right_m_s=0.4, down_m_s=-1.0), 1.5)
            vn, ve, _ = peer.uav.velocity_ned()
            assert vn > 0.3 and abs(ve) < 0.05 and peer.uav.altitude_m == height  # it drives, and only that
    finally:
        peer.stop()


# --- teach, then repeat, on one autopilot that is never restarted -----------------------------------------------

MISSION_CONFIG = """\
camera: {width: 480, height: 360, hfov_deg: 82.6}
odometry: {source: telemetry}
safety: {max_forward_m_s: 1.0, max_yaw_rate_deg_s: 45.0, min_altitude_m: 0.5, max_altitude_m: 10.0}
mavlink: {camera: sim, takeoff_height_m: 1.5, arm_timeout_s: 20.0, heartbeat_timeout_s: 5.0, takeoff_timeout_s: 20.0}
"""


def _keyboard(proc: subprocess.Popen, plan: list[tuple[str, float]]) -> None:
    """A pilot at the keyboard: each key held (auto-repeat) for its seconds, then 'l' to land and finish."""
    for keys, seconds in plan:
        end = time.monotonic() + seconds
        while time.monotonic() < end and proc.poll() is None:
            try:
                proc.stdin.write(keys)
                proc.stdin.flush()
            except (BrokenPipeError, ValueError):
                return
            time.sleep(0.1)
    if proc.poll() is None:
        proc.stdin.write("l")
        proc.stdin.flush()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_teach_check_return_and_repeat_on_one_autopilot(flavour, tmp_path):
    """A keyboard teach, `vehicle check --fly`, `repeat --reverse` back to the start, and a full repeat to the end of
    the route, on one stand-in autopilot that is never restarted (PX4: back in OFFBOARD after every landing)."""
    port = free_port()
    peer = MavlinkPeer(flavour, f"udpout:127.0.0.1:{port}", climb_m_s=2.0, land_m_s=2.0,
                       max_lifetime_s=600.0).start()
    connect = f"udpin:127.0.0.1:{port}"
    config = tmp_path / f"{flavour}.yaml"
    config.write_text(MISSION_CONFIG)
    route = tmp_path / "route.db"
    try:
        teach = subprocess.Popen([sys.executable, "-m", "tnr_air.cli", "teach", "--vehicle", "mavlink", "--config",
                                  str(config), "--connect", connect, "--input", "keyboard", "--route", str(route)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 env=cli_env())
        assert wait_until(lambda: peer.in_command_mode and peer.uav.altitude_m > 1.0, 60.0), "no takeoff"
        time.sleep(1.0)  # the teach loop runs
        _keyboard(teach, [("w", 9.0), ("wd", 4.0), ("w", 4.0), ("wr", 3.0)])  # climbing at the end
        out, _ = teach.communicate(timeout=60)
        assert teach.returncode == 0, out
        assert not peer.uav.is_airborne()
        taught_end = peer.uav.pose()
        assert math.hypot(taught_end.x_m, taught_end.y_m) > 6.0
        with RouteMap.open(route) as taught_route:
            end_height = -float(taught_route.poses()[-1, 2])
        assert end_height > 1.9  # the pilot climbed at the end (taken off to 1.5 m)

        check = run_cli("vehicle", "check", "--vehicle", "mavlink", "--config", config, "--connect", connect,
                        "--fly", "--step-s", "2", timeout=120)
        assert check.returncode == 0, check.stdout + check.stderr

        back = run_cli("repeat", "--vehicle", "mavlink", "--config", config, "--connect", connect, "--route", route,
                       "--reverse", "--max-seconds", "150", "--log", tmp_path / "back.mcap", timeout=300)
        assert back.returncode == 0, back.stdout + back.stderr
        assert "completed" in back.stdout
        # it took off to 1.5 m and went to the height the route's end was taught at, before flying back
        line = (back.stdout + back.stderr).split("repeat: at ")[1].split("\n")[0]
        reached, asked = float(line.split(" m,")[0]), float(line.split("starts (")[1].split(" m)")[0])
        assert asked == pytest.approx(end_height, abs=0.05) and reached == pytest.approx(end_height, abs=0.2)
        assert math.hypot(peer.uav.pose().x_m, peer.uav.pose().y_m) < 1.5 and not peer.uav.is_airborne()

        repeat = run_cli("repeat", "--vehicle", "mavlink", "--config", config, "--connect", connect, "--route", route,
                         "--max-seconds", "150", "--log", tmp_path / "repeat.mcap", timeout=300)
        assert repeat.returncode == 0, repeat.stdout + repeat.stderr
        assert "completed: end of the route" in repeat.stdout
        end = peer.uav.pose()
        assert math.hypot(end.x_m - taught_end.x_m, end.y_m - taught_end.y_m) < 1.5
    finally:
        peer.stop()


def test_rc_teaching_records_while_the_pilots_switch_is_up(tmp_path):
    """`teach --input rc --start-on-switch`: the pilot flies by hand; recording starts when channel 7 goes up
    and the route is finished when it goes down; tnr-air commands nothing, lands nothing."""
    from tnr_air.route import RouteMap

    peer, cfg = mavlink_pair("px4")
    config = tmp_path / "rc.yaml"
    config.write_text(MISSION_CONFIG.replace("mavlink: {", "mavlink: {start_channel: 7, "))
    route = tmp_path / "rc.db"
    proc = subprocess.Popen([sys.executable, "-m", "tnr_air.cli", "teach", "--vehicle", "mavlink", "--config",
                             str(config), "--connect", cfg.connect, "--input", "rc", "--start-on-switch", "--route",
                             str(route)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=cli_env())
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    try:
        peer.pilot_takeoff(1.5)
        assert wait_until(lambda: any("waiting for the pilot" in x for x in lines), 60.0), lines
        peer.pilot_sticks(forward_m_s=0.8)
        time.sleep(2.0)  # flying to the start: not recorded yet
        start = peer.uav.pose()
        peer.pilot_set_channel(7, 1900)
        time.sleep(6.0)
        peer.pilot_sticks()
        peer.pilot_set_channel(7, 1100)
        proc.wait(timeout=60)
        out = "".join(lines)
        assert proc.returncode == 0, out
        assert peer.uav.is_airborne() and peer.received_setpoints == 0  # the pilot's flight throughout
        with RouteMap.open(route) as r:
            assert len(r) >= 3 and r.complete
            assert r.poses()[0, 0] == pytest.approx(start.x_m, abs=1.0)  # recording began at the switch
            assert r.distances[-1] == pytest.approx(0.8 * 6.0, rel=0.35)
            speeds = r.commands().velocity[:, 0]
            assert speeds.max() == pytest.approx(0.8, abs=0.15)  # what the pilot flew, as the profile
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.stop()
