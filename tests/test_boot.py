"""A companion started together with its autopilot, through the real pymavlink and MAVSDK stacks and the real CLI.

Measured on ArduCopter SITL started at the same moment as tnr-air: ATTITUDE and GLOBAL_POSITION_INT within 1.4 s,
"EKF3 IMU0 origin set" at 19 s, "EKF3 IMU0 is using GPS" at 40.5 s and the first LOCAL_POSITION_NED at 40.6 s;
armed before that, GUIDED is refused ("Mode change to GUIDED failed: requires position"). The stand-in boots with
those timings (tnr_air.standins.mavlink_peer.ARDUCOPTER_SITL_BOOT), shortened tenfold here, and so are the limits
(arm_timeout_s 30 -> 3 s, boot_timeout_s 90 -> 9 s): tnr-air waits for the position estimate, saying so, and then
flies; after the limit nothing flies."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("pymavlink")

from tnr_air.standins.mavlink_peer import ARDUCOPTER_SITL_BOOT, MavlinkPeer  # noqa: E402
from tnr_air.vehicles.base import VehicleError, wait_until  # noqa: E402
from tnr_air.vehicles.mavlink import M, MavlinkVehicle  # noqa: E402
from vehicle_helpers import REPO, free_port, hold_key, mavlink_pair, quick_uav, start_cli  # noqa: E402

SCALE = 0.1  # the real boot, ten times faster
BOOT = {k: v * SCALE for k, v in ARDUCOPTER_SITL_BOOT.items()}
LIMITS = dict(arm_timeout_s=30.0 * SCALE, boot_timeout_s=90.0 * SCALE)
# a CLI process spends seconds connecting (the simulator's world for its camera, the stream requests), more on a
# busy machine: twice as fast only, so that the boot still outlasts them
CLI_SCALE = 0.5
CLI_BOOT = {k: v * CLI_SCALE for k, v in ARDUCOPTER_SITL_BOOT.items()}
CLI_LIMITS = dict(arm_timeout_s=30.0 * CLI_SCALE, boot_timeout_s=90.0 * CLI_SCALE)
WAITING = "waiting for the autopilot's position estimate (EKF)"


class Arrivals:
    """When each message (and each STATUSTEXT) first came, seen by a plain pymavlink client that asks for the
    streams as tnr-air does."""

    def __init__(self, port: int):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)
        self.first: dict[str, float] = {}
        self.stop = threading.Event()
        self.t0 = time.monotonic()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        asked = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now - asked > 0.5 and "ATTITUDE" not in self.first:  # ask until it streams (boot forgets it)
                asked = now
                for msg_id in (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                               M.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
                    try:
                        self.conn.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e5,
                                                        0, 0, 0, 0, 0)
                    except OSError:
                        pass  # no packet from the peer yet
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            name = msg.get_type()
            if name == "STATUSTEXT":
                name = f"STATUSTEXT {msg.text}"
            self.first.setdefault(name, time.monotonic() - self.t0)


def test_the_stand_in_arducopter_boots_as_the_real_one_did():
    port = free_port()
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", uav=quick_uav("ardupilot"), **BOOT).start()
    seen = Arrivals(port)
    try:
        assert wait_until(lambda: "LOCAL_POSITION_NED" in seen.first, 10.0), seen.first
        first = seen.first
        assert first["ATTITUDE"] < 1.4 and first["GLOBAL_POSITION_INT"] < 1.4
        assert first["STATUSTEXT EKF3 IMU0 origin set"] == pytest.approx(1.9, abs=0.3)
        assert first["STATUSTEXT EKF3 IMU0 is using GPS"] == pytest.approx(4.05, abs=0.3)
        assert first["STATUSTEXT EKF3 IMU0 is using GPS"] < first["LOCAL_POSITION_NED"]
        assert first["LOCAL_POSITION_NED"] == pytest.approx(4.06, abs=0.3)
    finally:
        seen.stop.set()
        peer.stop()


def test_armed_before_its_estimate_the_stand_in_refuses_guided_in_arducopters_words():
    """What the backend met at boot: arming in STABILIZE succeeds once the attitude is good (ArduCopter checks
    the position only in the modes that need it); GUIDED is then refused until the estimate."""
    peer, cfg = mavlink_pair("ardupilot", dict(BOOT, rc_start_s=60.0), **LIMITS)
    try:
        with MavlinkVehicle(cfg) as v:
            assert wait_until(lambda: "EKF3 IMU0 origin set" in peer.statustexts, 5.0)
            v.arm()  # in STABILIZE
            with pytest.raises(VehicleError) as err:
                v.set_mode("GUIDED", timeout_s=0.5)
            assert "refused mode GUIDED: MAV_RESULT_FAILED: Mode change to GUIDED failed: requires position" in \
                str(err.value)
            assert not v.position_estimate_ok()
            v.disarm()
    finally:
        peer.stop()


def test_the_backends_takeoff_at_boot_waits_for_the_estimate_then_flies(caplog):
    """Before: "ardupilot refused mode GUIDED: MAV_RESULT_FAILED: Mode change to GUIDED failed: requires
    position" (armed in STABILIZE after the RC switch undid GUIDED). Now: no mode change and no arming before the
    estimate, then GUIDED, armed, up."""
    caplog.set_level("INFO", logger="tnr_air")
    peer, cfg = mavlink_pair("ardupilot", BOOT, **LIMITS)
    try:
        with MavlinkVehicle(cfg) as v:
            v.takeoff()
            t = v.telemetry()
            assert t.flying and t.mode == "GUIDED" and t.altitude_m == pytest.approx(1.2, abs=0.3)
            arms = [r for c, r in peer.acks if c == M.MAV_CMD_COMPONENT_ARM_DISARM]
            assert arms == [M.MAV_RESULT_ACCEPTED]  # never armed (nor refused) before the estimate
            assert not any("requires position" in s for s in peer.statustexts)
            assert (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_FAILED) not in peer.acks
        assert WAITING in caplog.text and "ardupilot: position estimate after" in caplog.text
    finally:
        peer.stop()


@pytest.mark.parametrize("backend", ["mavlink", "mavsdk"])
def test_a_px4_takeoff_at_boot_waits_for_the_estimate(backend):
    """PX4 refuses to arm until its estimate ("Arming denied: no valid position estimate"): the takeoff waits
    for it rather than retrying the arming until arm_timeout_s."""
    if backend == "mavsdk":
        mavsdk = pytest.importorskip("mavsdk")
        if not hasattr(mavsdk, "Configuration"):
            pytest.skip("the MAVSDK backend needs mavsdk >= 4")
        from tnr_air.vehicles.mavsdk_backend import MavsdkVehicle as Backend
    else:
        Backend = MavlinkVehicle
    peer, cfg = mavlink_pair("px4", dict(position_estimate_after_s=3.0),
                             url="mavsdk" if backend == "mavsdk" else "pymavlink", arm_timeout_s=1.0,
                             boot_timeout_s=9.0)
    try:
        with Backend(cfg) as v:
            v.takeoff()
            assert v.telemetry().flying and v.telemetry().mode == "OFFBOARD"
            assert "Arming denied: no valid position estimate" not in peer.statustexts
    finally:
        peer.stop()


def test_after_the_limit_nothing_flies():
    peer, cfg = mavlink_pair("ardupilot", dict(BOOT, position_estimate_after_s=600.0), arm_timeout_s=3.0,
                             boot_timeout_s=2.0)
    try:
        with MavlinkVehicle(cfg) as v:
            t0 = time.monotonic()
            with pytest.raises(VehicleError) as err:
                v.takeoff()
            assert time.monotonic() - t0 == pytest.approx(2.0, abs=1.0)
            text = str(err.value)
            assert "no position estimate from the autopilot within 2 s (mavlink.boot_timeout_s); not flying" in text
            assert "EKF3 IMU0 origin set" in text  # what the autopilot said meanwhile
        assert not peer.armed and "GUIDED" not in peer.mode_history and not peer.uav.is_airborne()
        assert not any(c == M.MAV_CMD_COMPONENT_ARM_DISARM for c, _ in peer.acks)
    finally:
        peer.stop()


# --- the CLI, started together with the autopilot --------------------------------------------------------------

def _config(tmp_path: Path, **mavlink) -> Path:
    """configs/ardupilot.yaml with the shortened limits."""
    text = (REPO / "configs" / "ardupilot.yaml").read_text()
    extra = "".join(f"  {k}: {v}\n" for k, v in {**CLI_LIMITS, "heartbeat_timeout_s": 5.0, **mavlink}.items())
    path = tmp_path / "ardupilot.yaml"
    path.write_text(text.rstrip("\n") + "\n" + extra)
    return path


def _booting_peer(port: int, **kw) -> MavlinkPeer:
    return MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", climb_m_s=3.0, land_m_s=3.0,
                       uav=quick_uav("ardupilot"), **{**CLI_BOOT, **kw}).start()


def _listening(port: int) -> bool:
    """Whether a process has bound UDP port `port` (tnr-air's udpin: it is connecting), from the kernel's table:
    binding the port to find out would race with tnr-air's own bind."""
    with open("/proc/net/udp") as table:
        return any(line.split()[1].endswith(f":{port:04X}") for line in list(table)[1:])


class BootedTogether:
    """A real `tnr-air` process and a stand-in ArduCopter that powers up as tnr-air connects (tnr-air's own
    start, its imports, is not part of the autopilot's boot)."""

    def __init__(self, *args, stdin=None, **peer_kw):
        self.port = free_port()
        self.proc = start_cli(*args, "--connect", f"udpin:127.0.0.1:{self.port}", stdin=stdin)
        self.lines: list[str] = []
        threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True).start()
        self.peer = None
        try:
            assert wait_until(lambda: _listening(self.port) or self.proc.poll() is not None, 60.0, poll_s=0.01)
            self.peer = _booting_peer(self.port, **peer_kw)
        except BaseException:
            self.close()
            raise

    @property
    def out(self) -> str:
        return "".join(self.lines)

    def said(self, text: str, timeout_s: float) -> bool:
        return wait_until(lambda: text in self.out, timeout_s)

    def finish(self, timeout_s: float = 120.0) -> int:
        self.proc.wait(timeout=timeout_s)
        time.sleep(0.2)  # the reader thread takes the last lines
        return self.proc.returncode

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        if self.peer is not None:
            self.peer.stop()


def test_a_keyboard_teach_started_with_arducopter_waits_then_records_a_route(tmp_path):
    """Before: "no camera frame within 5 s (no frame arrived): not taking off" and a route with 0 nodes."""
    from tnr_air.route import RouteMap

    route = tmp_path / "route.db"
    run = BootedTogether("teach", "--vehicle", "mavlink", "--config", _config(tmp_path), "--camera", "sim",
                         "--input", "keyboard", "--max-seconds", "5", "--route", route, stdin=subprocess.PIPE)
    stop = threading.Event()
    try:
        assert run.said(WAITING, 20.0), run.out
        assert wait_until(run.peer.uav.is_airborne, 60.0), run.out
        threading.Thread(target=hold_key, args=(run.proc, "w", stop), daemon=True).start()  # forward, in the air
        code = run.finish()
    finally:
        stop.set()
        run.close()
    assert code == 0, run.out
    assert "position estimate after" in run.out and "no camera frame" not in run.out
    with RouteMap.open(route) as r:
        assert len(r) >= 2 and r.distances[-1] > 1.0, run.out
    assert not run.peer.uav.is_airborne()


def _booted_check(tmp_path, config, *args, **peer_kw):
    """`tnr-air vehicle check --fly` started together with a booting ArduCopter: (run, exit code, steps by name)."""
    out = tmp_path / "check.json"
    run = BootedTogether("vehicle", "check", "--vehicle", "mavlink", "--config", config, "--camera", "", "--fly",
                         *args, "--json", out, **peer_kw)
    try:
        code = run.finish()
    finally:
        run.close()
    return run, code, {s["name"]: s for s in json.loads(out.read_text())["steps"]}


def test_vehicle_check_passes_an_estimate_that_came_late_within_the_limit(tmp_path):
    """Before: "position estimate: none (waited 30 s)" FAIL and exit 1, though the flight then passed: the check
    waited arm_timeout_s, 30 s of a 40.6 s boot (here 10 s of 20.3 s)."""
    run, code, steps = _booted_check(tmp_path, _config(tmp_path, arm_timeout_s=10), "--height", "1.2",
                                     "--step-s", "1.5")
    assert code == 0, run.out
    assert steps["position estimate"]["ok"] and steps["position estimate"]["note"].startswith("after "), run.out
    assert steps["land"]["ok"]


def test_vehicle_check_flies_nothing_without_an_estimate(tmp_path):
    run, code, steps = _booted_check(tmp_path, _config(tmp_path, boot_timeout_s=2), position_estimate_after_s=600.0)
    assert code == 1, run.out
    assert not steps["position estimate"]["ok"] and "within 2 s" in steps["position estimate"]["note"]
    assert steps["flight"] == {**steps["flight"], "ok": False, "note": "not flown: no position estimate"}
    assert "takeoff" not in steps and not run.peer.armed and "GUIDED" not in run.peer.mode_history


def test_a_teach_gives_up_after_the_limit_with_a_clear_error_and_exit_3(tmp_path):
    run = BootedTogether("teach", "--vehicle", "mavlink", "--config", _config(tmp_path, boot_timeout_s=2),
                         "--camera", "sim", "--input", "rc", "--route", tmp_path / "r.db",
                         position_estimate_after_s=600.0)
    try:
        code = run.finish()
    finally:
        run.close()
    assert code == 3, run.out
    assert "vehicle error: ardupilot: no position estimate from the autopilot within 2 s" in run.out
    assert "Traceback" not in run.out
    assert not run.peer.armed and "GUIDED" not in run.peer.mode_history


def test_ctrl_c_while_waiting_exits_cleanly_with_nothing_flown(tmp_path):
    run = BootedTogether("teach", "--vehicle", "mavlink", "--config", _config(tmp_path), "--camera", "sim",
                         "--input", "rc", "--route", tmp_path / "r.db", position_estimate_after_s=600.0)
    try:
        assert run.said(WAITING, 30.0), run.out
        run.proc.send_signal(signal.SIGINT)
        code = run.finish(30.0)
    finally:
        run.close()
    assert code == 130, run.out
    assert "nothing was flown" in run.out and "Traceback" not in run.out
    assert not run.peer.armed and "GUIDED" not in run.peer.mode_history
