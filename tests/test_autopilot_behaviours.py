"""What real autopilots and Tellos did on the first real flights, reproduced by the stand-ins, through the real
pymavlink, MAVSDK and djitellopy stacks: ArduCopter booting together with tnr-air, PX4's own takeoff ending
short of its height, its height wandering under velocity-only setpoints and its refusal to arm after a landing, a
Tello without video or with a lagging one."""

from __future__ import annotations

import json
import logging
import threading
import time

import pytest

pytest.importorskip("pymavlink")

from tnr_air.standins.mavlink_peer import MavlinkPeer  # noqa: E402
from tnr_air.standins.tello_peer import TelloPeer  # noqa: E402
from tnr_air.values import VelocityCommand  # noqa: E402
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.vehicles.mavlink import M, MavlinkVehicle  # noqa: E402
from vehicle_helpers import fly, free_port, mavlink_pair, quick_uav, run_cli, tello_config_yaml  # noqa: E402


def test_ardupilot_started_together_with_tnr_air_passes_the_flight_check(tmp_path):
    """Streams asked for during the boot are forgotten, GUIDED set early is undone by the RC switch, arming is
    refused for seconds: `vehicle check --fly` still passes, with the telemetry the check needs."""
    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", boot_s=3.0, rc_start_s=5.0,
                       position_estimate_after_s=9.0, climb_m_s=3.0, land_m_s=3.0, uav=quick_uav("ardupilot")).start()
    config = tmp_path / "ardupilot.yaml"
    config.write_text("mavlink:\n  arm_timeout_s: 30.0\n  heartbeat_timeout_s: 5.0\n")
    out = tmp_path / "check.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "mavlink", "--config", config, "--connect",
                       f"udpin:127.0.0.1:{port}", "--fly", "--height", "1.2", "--step-s", "1.5", "--json", out,
                       timeout=120)
        report = json.loads(out.read_text())
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert report["ok"]
        assert report["info"]["battery_pct"] == 95.0 or next(s for s in report["steps"]
                                                             if s["name"] == "battery")["measured"] == 95.0
        # the streams were asked for again once the boot had forgotten them
        assert len([r for r in peer.stream_requests if r[0] == "interval"]) > 6
        assert any("System not initialised" in t for t in peer.statustexts)
        assert not peer.uav.is_airborne()
    finally:
        peer.stop()


def test_guided_undone_by_the_rc_switch_at_boot_is_set_again_before_the_takeoff():
    """The takeoff waits for the position estimate, then sets GUIDED; the RC mode switch's STABILIZE applies
    right then (its RC input comes up): the backend sets GUIDED again, and the takeoff goes ahead."""
    peer, cfg = mavlink_pair("ardupilot", dict(boot_s=1.0, rc_start_s=60.0, position_estimate_after_s=3.0),
                             arm_timeout_s=30.0)

    def rc_comes_up_when_guided_is_set():
        if wait_until(lambda: peer.mode == "GUIDED", 20.0, poll_s=0.002):
            peer.rc_start_s = 0.0

    helper = threading.Thread(target=rc_comes_up_when_guided_is_set, daemon=True)
    helper.start()
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            helper.join()
            assert v.telemetry().flying and v.telemetry().mode == "GUIDED"
            first = peer.mode_history.index("GUIDED")
            assert peer.mode_history[first:first + 3] == ["GUIDED", "STABILIZE", "GUIDED"]
    finally:
        peer.stop()


def test_a_refused_takeoff_quotes_only_what_the_autopilot_said_about_it():
    peer, cfg = mavlink_pair("ardupilot", dict(boot_s=1.0, rc_start_s=60.0, position_estimate_after_s=3.0),
                             arm_timeout_s=20.0)
    try:
        with MavlinkVehicle(cfg) as v:
            with pytest.raises(VehicleError) as err:
                v.takeoff(height_m=-1.0)  # ArduCopter refuses a takeoff to a negative height, without a word
            text = str(err.value)
            assert "refused the takeoff: MAV_RESULT_FAILED" in text
            assert "PreArm" not in text and "not initialised" not in text  # the pre-arm texts were about arming
            assert any(t.startswith("PreArm") for t in peer.statustexts)
    finally:
        peer.stop()


def _px4_backend(backend: str):
    if backend == "mavsdk":
        mavsdk = pytest.importorskip("mavsdk")
        if not hasattr(mavsdk, "Configuration"):
            pytest.skip("the MAVSDK backend needs mavsdk >= 4")
        from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle

        return MavsdkVehicle
    return MavlinkVehicle


def _hold(vehicle, seconds: float) -> None:
    """Hover under command for `seconds`, as a loop would."""
    fly(vehicle, VelocityCommand.zero(), seconds)


@pytest.mark.parametrize("backend,height", [("mavlink", 1.5), ("mavsdk", 3.0)])
def test_px4_takeoff_reaches_the_height_asked_for_from_where_it_took_off(backend, height):
    """PX4 takes off to MIS_TAKEOFF_ALT above where it stands (param7 NaN) and ends its takeoff 0.8 m short of it
    (NAV_MC_ALT_RAD: 0.7 m of 1.5 m, 2.2 m of 3.0 m); its local altitude reads -0.24 m on the ground. tnr-air
    reads the height from the ground it took off from, climbs the rest in OFFBOARD and holds it. After the landing
    PX4 is back in OFFBOARD, where it refuses to arm: the backend puts it in Hold first."""
    Backend = _px4_backend(backend)
    peer, cfg = mavlink_pair("px4", dict(uav=quick_uav("px4", vertical_time_constant_s=0.9)), url=backend,
                             takeoff_height_m=height)
    try:
        with Backend(cfg) as v:
            assert wait_until(lambda: v.telemetry().altitude_m is not None, 3.0)
            assert v.telemetry().altitude_m == pytest.approx(0.0, abs=0.05)  # on the ground, whatever PX4's origin
            v.takeoff()
            assert any(t.startswith("Using default takeoff altitude") for t in peer.statustexts)
            assert peer.mode_history[-3:] == ["AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD"]
            for _ in range(2):  # reached, and held
                assert peer.uav.altitude_m == pytest.approx(height, abs=0.15)
                assert v.telemetry().altitude_m == pytest.approx(peer.uav.altitude_m, abs=0.05)
                _hold(v, 1.5)
            v.land()
            assert wait_until(lambda: not peer.armed, 3.0)  # it disarms by itself on the ground
            assert peer.mode == "OFFBOARD"  # where PX4 SITL is after a landing
            v.takeoff(1.2)
            assert peer.armed and v.telemetry().mode == "OFFBOARD"
            assert peer.uav.altitude_m == pytest.approx(1.2, abs=0.15)
            assert "AUTO.LOITER" in peer.mode_history[peer.mode_history.index("AUTO.LAND"):]  # Hold, to arm
            assert (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_TEMPORARILY_REJECTED) not in peer.acks
    finally:
        peer.stop()


@pytest.mark.parametrize("backend", ["mavlink", "mavsdk"])
def test_px4_holds_its_height_flying_forward_and_back(backend):
    """Velocity-only setpoints let PX4's height wander with the horizontal speed (PX4 SIH: 0.6 m lost in 10 s at
    1 m/s forward, 0.9 m gained backward; here with a quicker drift, 1 s instead of 3 s, to keep the test short):
    the height tnr-air asked for is held, and climbing moves it."""
    Backend = _px4_backend(backend)
    peer, cfg = mavlink_pair("px4", dict(height_drift_time_constant_s=1.0), url=backend, takeoff_height_m=2.0)
    try:
        with Backend(cfg) as v:
            v.takeoff()
            for forward in (1.0, -1.0):
                before = peer.uav.altitude_m
                fly(v, VelocityCommand(forward_m_s=forward), 4.0)
                assert abs(peer.uav.pose().x_m) > 2.0 or forward < 0  # it flew
                assert peer.uav.altitude_m == pytest.approx(before, abs=0.15), f"forward {forward} m/s"
            before = peer.uav.altitude_m
            fly(v, VelocityCommand(forward_m_s=0.5, down_m_s=-0.5), 2.0)  # climbing moves the height held
            _hold(v, 2.0)
            assert peer.uav.altitude_m - before == pytest.approx(1.0, abs=0.2)
            assert v.telemetry().altitude_m == pytest.approx(peer.uav.altitude_m, abs=0.05)
    finally:
        peer.stop()


def test_a_mode_change_that_follows_from_tnr_airs_takeoff_or_landing_is_not_the_pilots(caplog):
    """Hold -> TAKEOFF -> Hold follows from the takeoff tnr-air sent, LAND -> OFFBOARD from its landing: no warning
    about the pilot's mode switch; the pilot's own switch still gets one."""
    peer, cfg = mavlink_pair("px4", dict(climb_m_s=1.0), takeoff_height_m=2.5)  # TAKEOFF lasts a few heartbeats
    try:
        with MavlinkVehicle(cfg) as v:
            with caplog.at_level(logging.INFO, logger="tnr_air"):
                for _ in range(2):  # the second from OFFBOARD after the landing: tnr-air asks for Hold to arm
                    v.takeoff()
                    v.land()
                    assert wait_until(lambda: peer.mode == "OFFBOARD" and v.telemetry().mode == "OFFBOARD", 3.0)
            assert not [r.message for r in caplog.records if "not by tnr-air" in r.message]
            assert any("TAKEOFF" in r.message for r in caplog.records)  # still told, in plain words
            caplog.clear()
            with caplog.at_level(logging.INFO, logger="tnr_air"):
                v.set_mode("LOITER")
                peer.pilot_set_mode("POSCTL")
                assert wait_until(lambda: v.telemetry().mode == "POSCTL", 2.5)
            assert [r for r in caplog.records if "LOITER -> POSCTL, not by tnr-air" in r.message]
    finally:
        peer.stop()


def test_a_tello_without_video_fails_only_the_camera_step(tmp_path):
    state, video = free_port(), free_port()
    peer = TelloPeer(client_state_port=state, client_video_port=video, video=False).start()
    config = tmp_path / "tello.yaml"
    config.write_text(tello_config_yaml(peer, state, video))
    out = tmp_path / "check.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "tello", "--config", config, "--json", out, timeout=60)
    finally:
        peer.stop()
    report = json.loads(out.read_text())
    assert proc.returncode == 1, proc.stdout + proc.stderr
    steps = {s["name"]: s for s in report["steps"]}
    assert list(steps) == ["link", "sdk", "battery", "state telemetry", "camera"]
    assert all(steps[n]["ok"] for n in ("link", "sdk", "battery", "state telemetry"))
    assert steps["sdk"]["note"] == "SDK 20" and steps["battery"]["measured"] == pytest.approx(90, abs=1)
    assert steps["state telemetry"]["measured"] == pytest.approx(10.0, abs=2.5)
    assert not steps["camera"]["ok"] and "no video" in steps["camera"]["note"]
    assert "FAIL" in proc.stdout


def test_the_flight_check_measures_a_lagging_tello_video(tmp_path):
    state, video = free_port(), free_port()
    peer = TelloPeer(client_state_port=state, client_video_port=video, climb_m_s=2.0, uav=quick_uav("tello"),
                     video_delay_s=0.6, garbled_datagrams=20).start()
    config = tmp_path / "tello.yaml"
    config.write_text(tello_config_yaml(peer, state, video))
    out = tmp_path / "check.json"
    try:
        proc = run_cli("vehicle", "check", "--vehicle", "tello", "--config", config, "--fly", "--height", "1.0",
                       "--step-s", "2.0", "--json", out, timeout=90)
    finally:
        peer.stop()
    report = json.loads(out.read_text())
    latency = next(s for s in report["steps"] if s["name"] == "camera latency")
    assert latency["measured"] == pytest.approx(0.6, abs=0.2), latency
    assert latency["ok"] and "tello.video_latency_s" in latency["note"]
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_response_fit_reads_a_slow_vehicle_that_was_still_moving_when_the_step_began():
    """PX4 SIH's slow vertical response: the descent begins while the climb before it has not died away. The
    fit must read the commanded -0.30 m/s, not a false alarm (the check once measured -0.13 m/s)."""
    import numpy as np

    from tnr_air.vehicles.preflight import fit_first_order

    tau, rate, v0 = 0.9, -0.3, 0.2  # still climbing at 0.2 m/s when the descent is commanded
    t = np.arange(0.0, 3.0, 0.1)
    lag = tau * (1 - np.exp(-t / tau))
    x = 2.0 + rate * (t - lag) + v0 * lag + np.random.default_rng(0).normal(0, 0.003, t.size)
    measured, fitted_tau, dead, _ = fit_first_order(list(zip(t + 100.0, x)), 100.0)
    assert measured == pytest.approx(rate, abs=0.03) and fitted_tau == pytest.approx(tau, abs=0.25)
    assert dead < 0.1


@pytest.mark.parametrize("dead_s", [0.0, 0.3, 0.5])
def test_the_response_fit_reads_the_rate_through_the_links_latency(dead_s):
    """The check's yaw step over MAVSDK once read -33 and -39 deg/s for a commanded -20 (time constant 3.00 s):
    the yaw began to turn half a second after the command. A first-order fit without a dead time reads such a
    delay as a slow vehicle and extrapolates its steady rate far beyond the samples."""
    import numpy as np

    from tnr_air.vehicles.preflight import fit_first_order

    rng = np.random.default_rng(1)
    tau, rate = 0.1, np.radians(-20.0)
    t = np.arange(0.0, 1.2, 0.1) + rng.uniform(0, 0.1)  # 10 Hz telemetry over the test's 1.2 s step
    late = np.maximum(t - dead_s, 0.0)
    x = 1.0 + rate * (late - tau * (1 - np.exp(-late / tau))) + rng.normal(0, np.radians(0.1), t.size)
    measured, fitted_tau, dead, _ = fit_first_order(list(zip(t + 50.0, x)), 50.0)
    assert np.degrees(measured) == pytest.approx(-20.0, abs=2.0)
    assert dead == pytest.approx(dead_s, abs=0.1) and fitted_tau < 0.3


class _StallingRecorder:
    """A flight recorder whose yaw readings come as a Tello's state stream gives them: the first step's stream
    stalls for a second (the yaw held, then a jump), the second one flows."""

    def __init__(self):
        self.holds = 0

    def hold(self, cmd, seconds, sample=None):
        import numpy as np

        self.holds += 1
        t = np.arange(0.0, seconds, 0.1)
        yaw = cmd.yaw_rate_rad_s * t
        if self.holds == 1:
            yaw = np.where((t > 0.3) & (t < 1.3), yaw[3], yaw)  # no new state packets for 1 s
            yaw[t >= 1.3] += 0.5
        return 100.0, list(zip(t + 100.0, yaw))


def test_a_flight_check_step_that_reads_wrong_is_flown_again():
    """A stalled telemetry stream during one yaw step failed the whole check (31 deg/s read for 20, time
    constant at the fit's 3 s bound); the step is measured once more, and the note says so."""
    import math

    from tnr_air.values import VelocityCommand
    from tnr_air.vehicles.preflight import measured_step

    rec = _StallingRecorder()
    rate = math.radians(20.0)
    step = measured_step(rec, "yaw right", VelocityCommand(yaw_rate_rad_s=rate), rate, None, 2.0, 180 / math.pi,
                         "deg/s", unwrap=True)
    assert step.ok and step.measured == pytest.approx(20.0, abs=0.5)
    assert rec.holds == 3 and "measured twice, the first try read" in step.note  # step, settle, step again
