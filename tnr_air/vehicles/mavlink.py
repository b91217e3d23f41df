"""MAVLink backend (pymavlink) for PX4 and ArduPilot multicopters (and ArduPilot Rover, through ground/).

Connection strings are pymavlink's/MAVProxy's: `udpin:0.0.0.0:14550`, `udpout:192.168.1.10:14550`,
`tcp:127.0.0.1:5760`, `/dev/ttyACM0,57600` (serial, baud after the comma).

The companion identifies itself with its own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191) at 1 Hz,
waits for the autopilot's, and tells PX4 from ArduPilot by the heartbeat's autopilot field.

Starting together with the autopilot (a companion that powers up with the vehicle) is the normal case:
- Streams: ArduPilot sends nothing until asked, and forgets what it was asked while it initialises; PX4 streams
  by default at its own rates. The backend asks with SET_MESSAGE_INTERVAL (ArduPilot: also REQUEST_DATA_STREAM
  where that is refused), and asks again whenever ATTITUDE or SYS_STATUS stop arriving (boot, reboot, link gap).
- Modes: pymavlink's names (PX4: POSCTL, OFFBOARD, LOITER = Hold, TAKEOFF, LAND, RTL; ArduPilot: STABILIZE,
  GUIDED, LAND...). The mode is what the autopilot's HEARTBEAT says, never what an ACK implies. A mode change is
  confirmed by the next heartbeat; ArduPilot applies the RC mode switch a few seconds after boot, so GUIDED is set and
  confirmed right before the takeoff and again before engaging, and a change nobody at tnr-air asked for is
  logged in plain words.
- Arming is retried while the autopilot refuses (pre-arm checks, no position estimate yet) until arm_timeout_s;
  PX4 is first put in Hold when it sits in a mode it refuses to arm in (OFFBOARD after a landing, RTL).
- A refusal quotes what the autopilot said about that command only (its STATUSTEXTs since it was sent).
- The takeoff is done when the autopilot says so (tnr_air.vehicles.autopilot.wait_for_takeoff); PX4 ends its own
  takeoff NAV_MC_ALT_RAD (0.8 m) short of MIS_TAKEOFF_ALT, so the backend then climbs the rest in OFFBOARD.

Commanding: ArduPilot in GUIDED, PX4 in OFFBOARD, which PX4 only enters while setpoints already stream, and
leaves when they stop (< 2 Hz, COM_OF_LOSS_T). Setpoints: SET_POSITION_TARGET_LOCAL_NED.
- PX4: a position z with the velocity (MAV_FRAME_LOCAL_NED; x, y, acceleration and yaw ignored): z is the height
  held (tnr_air.vehicles.autopilot, moved by the commanded climb rate), the velocity is our body FRD command turned
  to north/east by the heading PX4 reports, its down component PX4's feed-forward, plus the yaw rate. PX4 reads each
  axis it is given (mavlink_receiver: NaN for an ignored one; its position controller adds the position loop only
  where there is a position), so it holds the height while the x/y velocity flies: velocity-only setpoints let its
  height wander with the horizontal speed (PX4 SIH: 0.6 m lost in 10 s at 1 m/s forward). Until PX4 reports a
  position and heading, velocity only in MAV_FRAME_BODY_NED.
- ArduPilot: velocity and yaw rate only, in MAV_FRAME_BODY_OFFSET_NED, its documented frame for "speed forward,
  right and down" (4.x treats BODY_NED the same, older releases read it as NED); GUIDED holds its height under
  velocity setpoints by itself (ArduCopter SITL: 2.96-2.97 m through a whole flight).
Our command is body FRD, which is MAVLink's body frame, so a body-frame setpoint passes it through unchanged.

Safety: the keep-alive (tnr_air/vehicles/keepalive.py) re-sends the setpoint at `setpoint_hz`, sends zero
velocity when the caller has not commanded for `command_timeout_s`, and when it has been silent for
`hang_timeout_s` hands the vehicle back: PX4's setpoint stream stops (PX4's offboard-loss failsafe acts),
ArduPilot is switched to `hand_back_mode` (LAND). It is a daemon thread: when tnr-air dies the setpoints stop and
the autopilot's own failsafe acts. When the mode leaves GUIDED/OFFBOARD (the pilot's switch, or a failsafe) the
backend stops commanding at once, sets `telemetry().pilot_override` and never takes control back by itself;
land() and hover() do nothing then, nor after a hand-back. No heartbeat for `link_timeout_s`: it stops commanding.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import Callable, Optional

from tnr_air.config import MavlinkConfig
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.autopilot import PX4_ARMING_MODE, PX4_NOT_ARMABLE, AutopilotState, AutopilotVehicle, \
    wait_for_takeoff
from tnr_air.vehicles.base import VehicleError, wait_until
from tnr_air.vehicles.keepalive import HandedBack, KeepAlive

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's import: MAVLink 2 (signing, extensions)

from pymavlink import mavutil  # noqa: E402

log = logging.getLogger(__name__)
M = mavutil.mavlink

# SET_POSITION_TARGET_LOCAL_NED: use vx, vy, vz and yaw_rate; ignore position, acceleration and yaw
VELOCITY_YAW_RATE_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
# PX4: position z, velocity and yaw rate (MAV_FRAME_LOCAL_NED); ignore x, y, acceleration and yaw
HEIGHT_VELOCITY_YAW_RATE_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                                 | M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                                 | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight
TELEMETRY_MESSAGES = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SYS_STATUS,
                      M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                      M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_RC_CHANNELS)
# sent by both autopilots whenever streams are on, whatever the estimator's state: their silence means "ask again"
ALWAYS_STREAMED = ("ATTITUDE", "SYS_STATUS")
STREAM_RETRY_S = 2.0
ARDUPILOT_STREAM_GROUPS = (M.MAV_DATA_STREAM_EXTENDED_STATUS, M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1,
                           M.MAV_DATA_STREAM_EXTRA3, M.MAV_DATA_STREAM_RC_CHANNELS)
FLAVOURS = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
MODE_CONFIRM_S = 2.5  # a mode change is confirmed by a heartbeat (1 Hz) within this time
LANDED_STATE_NAMES = {M.MAV_LANDED_STATE_UNDEFINED: "", M.MAV_LANDED_STATE_ON_GROUND: "ON_GROUND",
                      M.MAV_LANDED_STATE_IN_AIR: "IN_AIR", M.MAV_LANDED_STATE_TAKEOFF: "TAKEOFF",
                      M.MAV_LANDED_STATE_LANDING: "LANDING"}


def result_name(result: Optional[int]) -> str:
    if result is None:
        return "no COMMAND_ACK"
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def connection_args(url: str, default_baud: int) -> tuple[str, int]:
    """pymavlink takes 'udpin:...', 'tcp:...' as they are; a serial device may carry ',BAUD' (MAVProxy style)."""
    if ":" not in url and "," in url:
        device, _, baud = url.rpartition(",")
        if not baud.isdigit():
            raise VehicleError(f"mavlink connection {url!r}: the baud rate after ',' must be a number")
        return device, int(baud)
    return url, default_baud


def load_signing_key(path: str) -> bytes:
    """32 raw bytes or 64 hexadecimal digits."""
    p = Path(path)
    if not p.is_file():
        raise VehicleError(f"mavlink.signing_key_file: {p} not found")
    raw = p.read_bytes()
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    raise VehicleError(f"mavlink.signing_key_file: {p} must hold 32 raw bytes or 64 hex digits "
                       f"(found {len(raw)} bytes)")


class MavlinkVehicle(AutopilotVehicle):
    name = "mavlink"

    def __init__(self, config: MavlinkConfig | None = None,
                 frame_source: Optional[Callable[[object], object]] = None):
        """`frame_source(pose) -> RGB` renders the camera for `camera: sim` (default: the simulator's world)."""
        super().__init__(config or MavlinkConfig(), frame_source)
        self._conn = None
        self._send_lock = threading.Lock()  # pymavlink's sequence numbers and signing are not thread-safe
        self._stop = threading.Event()
        self._rx_thread: Optional[threading.Thread] = None
        self._target = (1, 1)
        self._autopilot: Optional[int] = None
        self._vehicle_type: Optional[int] = None
        self._heartbeat_t = 0.0
        self._acks: dict = {}  # command -> (result, monotonic time)
        self._streaming = False  # the keep-alive sends setpoints (PX4: before OFFBOARD, to be allowed into it)
        self._connected = False
        self._next_heartbeat_t = 0.0
        self._streams_asked_t = 0.0

    # --- connection -----------------------------------------------------------------------------------------

    def connect(self) -> None:
        cfg = self.cfg
        device, baud = connection_args(cfg.connect, cfg.baud)
        key = load_signing_key(cfg.signing_key_file) if cfg.signing_key_file else None
        try:
            self._conn = mavutil.mavlink_connection(device, baud=baud, source_system=cfg.source_system,
                                                    source_component=cfg.source_component, autoreconnect=True)
        except Exception as exc:  # pymavlink raises OSError, serial errors, ValueError...
            raise VehicleError(f"mavlink: cannot open {cfg.connect!r}: {exc}") from exc
        if key is not None:
            self._conn.setup_signing(key, sign_outgoing=True)
        self._state = AutopilotState()
        self._stop.clear()
        self._keepalive = KeepAlive("mavlink", period_s=1.0 / cfg.setpoint_hz, command_timeout_s=cfg.command_timeout_s,
                                    hang_timeout_s=cfg.hang_timeout_s, send=self._send_setpoint,
                                    active=lambda: self._streaming and self._link_ok and not self._override,
                                    hand_back=self._hand_back, housekeeping=self._housekeeping)
        self._rx_thread = threading.Thread(target=self._rx_loop, name="mavlink-rx", daemon=True)
        self._rx_thread.start()
        self._keepalive.start()
        try:
            self._wait_autopilot()
            self._request_version()
            self._request_streams()
            self._start_camera()
        except Exception:
            self.close()
            raise
        self._connected = True
        log.info("mavlink: %s %s on %s (system %d), mode %s", self.flavour, self._state.firmware or "",
                 cfg.connect, self._target[0], self._state.mode)

    def _wait_autopilot(self) -> None:
        deadline = time.monotonic() + self.cfg.heartbeat_timeout_s
        while time.monotonic() < deadline:
            autopilot = self._autopilot
            if autopilot is not None:
                if autopilot not in FLAVOURS:
                    name = M.enums["MAV_AUTOPILOT"].get(autopilot)
                    raise VehicleError(f"mavlink: autopilot {name.name if name else autopilot} is not supported "
                                       f"(PX4 and ArduPilot are)")
                self.flavour = FLAVOURS[autopilot]
                self._link_ok = True
                return
            time.sleep(0.02)
        hint = " (signing is on: does the autopilot have the same key?)" if self.cfg.signing_key_file else ""
        raise VehicleError(f"mavlink: no autopilot heartbeat on {self.cfg.connect!r} within "
                           f"{self.cfg.heartbeat_timeout_s:.1f} s{hint}")

    def _request_version(self) -> None:
        """AUTOPILOT_VERSION for the firmware version; older firmware only knows the capabilities request."""
        for command, params in ((M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                                (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
            self._command_long(command, *params)
            if wait_until(lambda: bool(self._state.firmware), min(1.0, self.cfg.ack_timeout_s)):
                return
        log.warning("mavlink: no AUTOPILOT_VERSION; firmware version unknown")

    def _request_streams(self) -> None:
        """Ask for the telemetry, one message at a time (the ACKs differ only by their order). What is lost here
        (an autopilot still starting) the keep-alive's stream watch asks for again."""
        interval_us = 1e6 / self.cfg.telemetry_hz
        refused = []
        self._streams_asked_t = time.monotonic()
        for msg_id in TELEMETRY_MESSAGES:
            result = self._command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            if result != M.MAV_RESULT_ACCEPTED:
                refused.append((msg_id, result))
                if result is None:  # no answer at all: it will not answer the others either
                    break
        if refused and self.flavour == "ardupilot":
            log.warning("mavlink: SET_MESSAGE_INTERVAL refused (%s); using REQUEST_DATA_STREAM",
                        ", ".join(f"{i}: {result_name(r)}" for i, r in refused))
            self._request_data_streams()
        elif refused:
            log.warning("mavlink: message intervals refused: %s",
                        ", ".join(f"{i}: {result_name(r)}" for i, r in refused))

    def _request_data_streams(self) -> None:
        for group in ARDUPILOT_STREAM_GROUPS:
            self._send("request_data_stream_send", *self._target, group, int(self.cfg.telemetry_hz), 1)

    def _watch_streams(self, now: float) -> None:
        """Ask for the streams again while the messages every autopilot streams once asked do not arrive:
        ArduPilot drops what it was asked while it initialises, after a reboot, and after a link gap."""
        if not self._link_ok or now - self._streams_asked_t < STREAM_RETRY_S:
            return
        with self._lock:
            last = [self._state.arrivals[n][-1] if self._state.arrivals.get(n) else 0.0 for n in ALWAYS_STREAMED]
        silent = [n for n, t in zip(ALWAYS_STREAMED, last) if now - t > STREAM_RETRY_S]
        if not silent:
            return
        log.info("mavlink: no %s for %.0f s: asking for the telemetry streams again (the autopilot may be "
                 "starting up)", " or ".join(silent), STREAM_RETRY_S)
        self._streams_asked_t = now
        interval_us = 1e6 / self.cfg.telemetry_hz
        for msg_id in TELEMETRY_MESSAGES:  # without waiting for the ACKs: this runs on the keep-alive thread
            self._command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        if self.flavour == "ardupilot":
            self._request_data_streams()

    def close(self) -> None:
        self._streaming = False
        self._engaged = False
        self._stop.set()
        if self._keepalive is not None:
            self._keepalive.stop()
        if self._rx_thread is not None and self._rx_thread is not threading.current_thread():
            self._rx_thread.join(timeout=2.0)
        self._rx_thread = None
        self._close_camera()
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None
        self._connected = False

    # --- threads --------------------------------------------------------------------------------------------

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.1)
            except Exception as exc:  # a broken frame must never kill the reader
                with self._lock:
                    self._state.bad_data += 1
                log.debug("mavlink: receive error: %s", exc)
                time.sleep(0.01)
                msg = None
            if msg is not None:
                try:
                    self._on_message(msg)
                except Exception:
                    log.exception("mavlink: handling %s failed", msg.get_type())

    def _housekeeping(self, now: float) -> None:
        """The keep-alive thread's other duties: our heartbeat at 1 Hz, the link watch, the stream watch."""
        if now >= self._next_heartbeat_t:
            self._next_heartbeat_t = now + 1.0
            self._send("heartbeat_send", M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                       M.MAV_STATE_ACTIVE)
        hb_t = self._heartbeat_t
        if self._link_ok and hb_t and now - hb_t > self.cfg.link_timeout_s:
            self._link_ok = False
            was_commanding = self._streaming
            self._stop_commanding()
            log.error("mavlink: link lost: no heartbeat for %.1f s; %s", self.cfg.link_timeout_s,
                      "stopped commanding, the autopilot's failsafe is in charge" if was_commanding else "")
        self._watch_streams(now)

    # --- incoming -------------------------------------------------------------------------------------------

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            with self._lock:
                self._state.bad_data += 1
            return
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        now = time.monotonic()
        if kind == "HEARTBEAT":
            if msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                return  # a ground station or another companion, not the autopilot
            if self._autopilot is None:
                self._target = (src_sys, src_comp)
            elif (src_sys, src_comp) != self._target:
                return
            self._on_heartbeat(msg, now)
            return
        if src_sys != self._target[0]:
            return
        with self._lock:
            s = self._state
            s.arrived(kind, now)
            if kind == "COMMAND_ACK":
                if src_comp == self._target[1]:  # not a camera's or gimbal's answer
                    self._acks[msg.command] = (msg.result, now)
            elif kind == "STATUSTEXT":
                text = (msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")).rstrip("\0")
                s.statustexts.append((now, msg.severity, text))
                log.log(logging.WARNING if msg.severity <= M.MAV_SEVERITY_WARNING else logging.INFO,
                        "autopilot: %s", text)
            elif kind == "LOCAL_POSITION_NED":
                s.position_arrived((msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), now)
            elif kind == "GLOBAL_POSITION_INT":
                s.relative_alt_m = msg.relative_alt / 1000.0
            elif kind == "ATTITUDE":
                s.attitude, s.attitude_t = (msg.roll, msg.pitch, msg.yaw), now
            elif kind in ("SYS_STATUS", "BATTERY_STATUS"):
                if msg.battery_remaining >= 0:
                    s.battery_pct = float(msg.battery_remaining)
            elif kind == "EXTENDED_SYS_STATE":
                s.landed_state = LANDED_STATE_NAMES.get(msg.landed_state, "")
            elif kind == "AUTOPILOT_VERSION":
                v = msg.flight_sw_version
                s.firmware = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"
            elif kind == "PARAM_VALUE":
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
                s.params[pid.rstrip("\0")] = msg.param_value
            elif kind == "RC_CHANNELS":
                s.rc_channels = tuple(getattr(msg, f"chan{i}_raw") for i in range(1, 19))

    def _on_heartbeat(self, msg, now: float) -> None:
        with self._lock:
            self._autopilot, self._vehicle_type = msg.autopilot, msg.type
            self._state.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self._state.arrived("HEARTBEAT", now)
        self._heartbeat_t = now
        if not self._link_ok and self._connected:
            log.warning("mavlink: heartbeat back; not commanding until engage()")
            self._link_ok = True
            self._streams_asked_t = 0.0  # after a gap, make sure the streams still come
        self._mode_reported(mavutil.mode_string_v10(msg), now)

    # --- outgoing -------------------------------------------------------------------------------------------

    def _send(self, fn_name: str, *args) -> None:
        conn = self._conn
        if conn is None:
            return
        with self._send_lock:
            try:
                getattr(conn.mav, fn_name)(*args)
            except OSError as exc:  # udpin before the first packet has no address yet; a dropped tcp link
                log.debug("mavlink: %s not sent: %s", fn_name, exc)

    def _command_long(self, command: int, *params: float) -> float:
        """Send; returns the send time for matching the ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        with self._lock:
            self._acks.pop(command, None)
        t = time.monotonic()
        self._send("command_long_send", *self._target, command, 0, *p)
        return t

    def _command_ack(self, command: int, *params: float, timeout_s: Optional[float] = None) -> Optional[int]:
        sent_t = self._command_long(command, *params)
        deadline = sent_t + (timeout_s if timeout_s is not None else self.cfg.ack_timeout_s)
        while time.monotonic() < deadline:
            with self._lock:
                ack = self._acks.get(command)
            if ack is not None and ack[1] >= sent_t and ack[0] != M.MAV_RESULT_IN_PROGRESS:
                return ack[0]
            time.sleep(0.01)
        return None

    def _send_setpoint(self, cmd: VelocityCommand) -> None:
        boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        height = self._height_setpoint(cmd, time.monotonic()) if self.flavour == "px4" else None
        with self._lock:
            yaw = self._state.attitude[2] if self._state.attitude is not None else None
            ground_z = self._ground_z()
        if height is not None and yaw is not None:
            # body FRD -> north/east by the heading; z: the height held, in PX4's local frame
            c, s = math.cos(yaw), math.sin(yaw)
            north, east = c * cmd.forward_m_s - s * cmd.right_m_s, s * cmd.forward_m_s + c * cmd.right_m_s
            self._send("set_position_target_local_ned_send", boot_ms, *self._target, M.MAV_FRAME_LOCAL_NED,
                       HEIGHT_VELOCITY_YAW_RATE_MASK, 0.0, 0.0, ground_z - height, north, east, cmd.down_m_s,
                       0.0, 0.0, 0.0, 0.0, cmd.yaw_rate_rad_s)
            return
        frame = {"body_ned": M.MAV_FRAME_BODY_NED, "body_offset_ned": M.MAV_FRAME_BODY_OFFSET_NED}.get(
            self.cfg.velocity_frame,
            M.MAV_FRAME_BODY_OFFSET_NED if self.flavour == "ardupilot" else M.MAV_FRAME_BODY_NED)
        # body FRD in, body FRD out: forward = x, right = y, down = z, yaw rate clockwise-positive about z
        self._send("set_position_target_local_ned_send", boot_ms, *self._target, frame, VELOCITY_YAW_RATE_MASK,
                   0.0, 0.0, 0.0, cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, 0.0, 0.0, 0.0, 0.0,
                   cmd.yaw_rate_rad_s)

    def _stop_commanding(self) -> None:
        self._streaming = False
        self._engaged = False

    # --- modes, arming, takeoff, landing --------------------------------------------------------------------

    def _mode_params(self, name: str) -> tuple[float, ...]:
        if self.flavour == "px4":
            if name not in mavutil.px4_map:
                raise VehicleError(f"px4: unknown mode {name!r} (known: {', '.join(sorted(mavutil.px4_map))})")
            _base, main, sub = mavutil.px4_map[name]
            return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
        modes = mavutil.mode_mapping_byname(self._vehicle_type) or mavutil.mode_mapping_acm
        if name not in modes:
            raise VehicleError(f"ardupilot: unknown mode {name!r} (known: {', '.join(sorted(modes))})")
        return float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(modes[name])

    def set_mode(self, name: str, timeout_s: Optional[float] = None) -> None:
        """Switch mode (pymavlink's names: GUIDED, LOITER, LAND...; PX4: OFFBOARD, POSCTL, LOITER...) and
        wait until the autopilot's heartbeat shows it; retry while the autopilot refuses, until `timeout_s`
        (default: ack_timeout_s), then fail with its words."""
        self._require_link()
        params = self._mode_params(name)
        start = time.monotonic()
        deadline = start + (timeout_s if timeout_s is not None else self.cfg.ack_timeout_s)
        self._asked_mode = name
        while True:
            if self._state.mode == name:
                return
            attempt_t = time.monotonic()
            result = self._command_ack(M.MAV_CMD_DO_SET_MODE, *params)
            if result == M.MAV_RESULT_ACCEPTED:
                if self.wait_for_mode(name, attempt_t, MODE_CONFIRM_S):
                    return
                words = f"accepted, but the heartbeat still shows {self._state.mode}"
            else:
                words = f"{result_name(result)}: {'; '.join(self.statustexts_since(attempt_t)) or 'no reason given'}"
            if time.monotonic() + 0.5 > deadline:
                if result == M.MAV_RESULT_ACCEPTED:
                    raise VehicleError(f"{self.flavour}: mode {name} {words}")
                raise self._refusal(f"mode {name}", result_name(result), attempt_t)
            log.info("mavlink: mode %s refused (%s); retrying", name, words)
            time.sleep(0.5)

    def arm(self) -> None:
        """Arm, retrying while the autopilot refuses (pre-arm checks, no position estimate yet) until
        arm_timeout_s; then fail with what it said about the last attempt. PX4 is first put in Hold when it is in
        a mode it refuses to arm in."""
        self._require_link()
        if self.flavour == "px4" and self._state.mode in PX4_NOT_ARMABLE and not self.telemetry().flying:
            log.warning("px4: in %s, where PX4 refuses to arm; switching to Hold (%s) first", self._state.mode,
                        PX4_ARMING_MODE)
            self.set_mode(PX4_ARMING_MODE)
        deadline = time.monotonic() + self.cfg.arm_timeout_s
        while True:  # asked even when the last heartbeat said armed: it may be a second old (1 Hz)
            attempt_t = time.monotonic()
            result = self._command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if result == M.MAV_RESULT_ACCEPTED:  # both autopilots acknowledge once armed
                with self._lock:
                    self._state.armed = True  # until the next heartbeat says otherwise
                log.info("mavlink: armed in %s", self._state.mode)
                return
            if time.monotonic() + 1.0 > deadline:
                raise self._refusal(f"to arm (for {self.cfg.arm_timeout_s:.0f} s, in {self._state.mode})",
                                    result_name(result), attempt_t)
            log.info("mavlink: arming refused (%s: %s); retrying", result_name(result),
                     "; ".join(self.statustexts_since(attempt_t)) or "no reason given")
            time.sleep(1.0)

    def takeoff(self, height_m: float | None = None) -> None:
        """Take off to `height_m` above home, wait until the autopilot says the takeoff is done, and engage
        (GUIDED / OFFBOARD) for velocity commands."""
        self._require_link()
        target = self.cfg.takeoff_height_m if height_m is None else height_m
        if self.telemetry().flying:
            self.engage()
            return
        self.wait_ready()  # an autopilot booting with tnr-air: no GUIDED, no arming before its position estimate
        if self.flavour == "ardupilot":  # GUIDED waits for a position estimate: heights start there
            self._ardupilot_takeoff(target)
        else:
            self._set_param("MIS_TAKEOFF_ALT", target)
            self._note_ground()
            self.arm()
            attempt_t = time.monotonic()
            # PX4 reads param7 as AMSL; NaN takes MIS_TAKEOFF_ALT above where the vehicle stands (takeoff.cpp)
            self._expect_modes("tnr-air's takeoff", "TAKEOFF", PX4_ARMING_MODE)
            result = self._command_ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            if result != M.MAV_RESULT_ACCEPTED:
                raise self._refusal("the takeoff", result_name(result), attempt_t)
        self._took_off = True
        wait_for_takeoff(self, target, self.cfg.takeoff_timeout_s)
        self._takeoff_height_m = target
        self.engage()
        if self.flavour == "px4" and self.cfg.hold_height:  # PX4 ended its takeoff short: the rest in OFFBOARD
            self._climb_to_takeoff_height(target)

    def _ardupilot_takeoff(self, target_m: float) -> None:
        """GUIDED (set and confirmed right before the takeoff: ArduPilot applies the RC mode switch a few
        seconds after boot), armed, then NAV_TAKEOFF; repeated while the mode or the arming was undone."""
        deadline = time.monotonic() + self.cfg.arm_timeout_s
        for _ in range(5):
            if self._state.mode != "GUIDED":
                # GUIDED needs a position estimate: ArduPilot refuses it before, so this waits for one as well
                self.set_mode("GUIDED", timeout_s=max(self.cfg.ack_timeout_s, deadline - time.monotonic()))
            self.arm()
            mode = self._state.mode
            if mode != "GUIDED":
                log.warning("ardupilot: the mode went from GUIDED to %s after arming (the RC mode switch?); "
                            "setting GUIDED again", mode)
                continue
            attempt_t = time.monotonic()
            result = self._command_ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, target_m)
            if result == M.MAV_RESULT_ACCEPTED:
                return
            mode, armed = self._state.mode, self._state.armed
            if (mode != "GUIDED" or not armed) and time.monotonic() < deadline:
                log.warning("ardupilot: takeoff refused (%s) %s; trying again", result_name(result),
                            f"in {mode}, not GUIDED" if mode != "GUIDED" else "because it disarmed")
                continue
            raise self._refusal("the takeoff", result_name(result), attempt_t,
                                hint=f"mode {mode}, {'armed' if armed else 'disarmed'}; ArduCopter takes off only "
                                     f"armed in GUIDED")
        raise VehicleError(f"ardupilot: could not keep GUIDED and armed for the takeoff (mode {self._state.mode})")

    def engage(self) -> None:
        """Take command: stream zero setpoints, then switch to GUIDED/OFFBOARD, confirmed by the heartbeat.
        Clears a pilot override and a hand-back, so call it only when the pilot hands control back."""
        self._require_link()
        self._override = False
        self._override_reason = ""
        self._start_height_hold()
        self._keepalive.restart()
        self._streaming = True
        if self.flavour == "px4":
            time.sleep(max(0.5, 10 / self.cfg.setpoint_hz))  # PX4 enters OFFBOARD only with a live stream
        try:  # a rover refuses GUIDED until its position estimate is ready: as patient as arming
            with self._keepalive.holding():
                self.set_mode(self.command_mode, timeout_s=self.cfg.arm_timeout_s)
        except VehicleError:
            self._streaming = False
            raise
        self._engaged = True

    def _offer_command(self) -> None:
        if self.flavour == "px4":  # PX4 lets the pilot select OFFBOARD only while setpoints stream
            self._keepalive.restart()
            self._streaming = True

    def _take_command(self) -> None:
        self._override = False
        self._override_reason = ""
        self._start_height_hold()
        self._keepalive.restart()
        self._streaming = True
        self._engaged = True

    def hand_back(self, reason: str) -> None:
        """Stop commanding for good and give the vehicle to the autopilot: PX4's setpoints stop (its offboard-loss
        failsafe acts, COM_OF_LOSS_T then COM_OBL_RC_ACT); ArduPilot is switched to `hand_back_mode`."""
        self._keepalive.mark_handed_back(reason)
        self._hand_back(reason)

    def _hand_back(self, reason: str) -> None:
        was_engaged = self._engaged
        self._stop_commanding()
        if not was_engaged or not self._link_ok:
            return
        if self.flavour == "px4":
            log.error("px4: handed back (%s): setpoints stopped; PX4's offboard-loss failsafe acts", reason)
            return
        mode = self.cfg.hand_back_mode
        log.error("ardupilot: handed back (%s): switching to %s", reason, mode)
        try:
            self.set_mode(mode)
        except VehicleError as exc:
            log.error("ardupilot: %s not taken (%s); in GUIDED without setpoints it stops and holds", mode, exc)

    def land(self) -> None:
        if self._leave_to_others("landing"):
            return
        self._keepalive.command(VelocityCommand.zero())
        was_engaged, self._engaged = self._engaged, False  # the mode change to LAND is ours, not the pilot's
        self._asked_mode = "LAND"
        # landed, PX4 goes to Hold when it disarms, or back to the mode it was in (SITL)
        self._expect_modes("tnr-air's landing", "LAND", PX4_ARMING_MODE, self._state.mode)
        attempt_t = time.monotonic()
        result = self._command_ack(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, 0)
        if result != M.MAV_RESULT_ACCEPTED:
            self._engaged = was_engaged  # still in command: keep hovering
            raise self._refusal("to land", result_name(result), attempt_t)
        self._streaming = False
        self._took_off = False
        if not wait_until(lambda: not self.telemetry().flying, self.cfg.takeoff_timeout_s):
            raise VehicleError(f"{self.flavour}: still flying {self.cfg.takeoff_timeout_s:.0f} s after LAND")

    def disarm(self, force: bool = False) -> None:
        attempt_t = time.monotonic()
        result = self._command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)
        if result != M.MAV_RESULT_ACCEPTED:
            raise self._refusal("to disarm", result_name(result), attempt_t)

    def emergency_stop(self) -> None:
        """Motors off now, even in flight: the vehicle falls."""
        self._stop_commanding()
        self.disarm(force=True)

    def _set_param(self, name: str, value: float) -> None:
        with self._lock:
            self._state.params.pop(name, None)
        self._send("param_set_send", *self._target, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
        if not wait_until(lambda: name in self._state.params, self.cfg.ack_timeout_s):
            raise VehicleError(f"{self.flavour}: no PARAM_VALUE after setting {name}")
        if abs(self._state.params[name] - value) > 1e-3:
            raise VehicleError(f"{self.flavour}: {name} stays {self._state.params[name]} after setting {value}")

    def read_params(self, names, timeout_s: float = 2.0) -> dict[str, Optional[float]]:
        names = list(names)
        with self._lock:
            for n in names:
                self._state.params.pop(n, None)
        for n in names:
            self._send("param_request_read_send", *self._target, n.encode(), -1)
        wait_until(lambda: all(n in self._state.params for n in names), timeout_s)
        with self._lock:
            return {n: self._state.params.get(n) for n in names}

    # --- velocity -------------------------------------------------------------------------------------------

    def send_velocity(self, cmd: VelocityCommand) -> None:
        self._check_can_command()
        try:
            self._keepalive.command(cmd, send_now=True)
        except HandedBack as exc:
            raise VehicleError(f"{self.flavour}: the vehicle was handed back ({exc}); not commanding") from None

    def hover(self) -> None:
        if self.commanding:
            self._keepalive.command(VelocityCommand.zero(), send_now=True)

    # --- readings -------------------------------------------------------------------------------------------

    def info(self) -> dict:
        return {**super().info(), "system": self._target[0], "component": self._target[1]}
