"""MAVLink backend (pymavlink) for PX4 and ArduPilot multicopters.

Connection strings are pymavlink's/MAVProxy's: `udpin:0.0.0.0:14550`, `udpout:192.168.1.10:14550`,
`tcp:127.0.0.1:5760`, `/dev/ttyACM0,57600` (serial, baud after the comma).

The companion identifies itself with its own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, component 191) at 1 Hz,
waits for the autopilot's, and tells PX4 from ArduPilot by the heartbeat's autopilot field.

- ArduPilot: velocity commands in GUIDED. It streams nothing until asked: the backend sets
  SET_MESSAGE_INTERVAL for every message it reads, and falls back to REQUEST_DATA_STREAM when refused.
- PX4: velocity commands in OFFBOARD, which PX4 only enters while setpoints already stream, and leaves
  when they stop (< 2 Hz, COM_OF_LOSS_T). A keep-alive thread re-sends the current setpoint at `setpoint_hz`.

Setpoints: SET_POSITION_TARGET_LOCAL_NED with velocity and yaw rate only (type mask ignores position,
acceleration and yaw). Our command is body FRD, which is MAVLink's body frame, so it passes through
unchanged. The frame: ArduPilot documents MAV_FRAME_BODY_OFFSET_NED for "speed forward, right and down"
(it treats BODY_NED velocities the same in 4.x, but older releases read BODY_NED as NED); PX4 rotates
velocities by heading for MAV_FRAME_BODY_NED, its documented body frame for offboard velocity.

Safety: the keep-alive sends zero velocity when the caller has not sent a command for `command_timeout_s`
(tnr-air hung), and it is a daemon thread with a stop event, so when tnr-air dies the setpoints stop and the
autopilot's own failsafe acts. When the mode leaves GUIDED/OFFBOARD (the pilot's switch, or a failsafe) the
backend stops commanding at once, sets `telemetry().pilot_override` and never takes control back by itself;
land() and hover() do nothing then. No heartbeat for `link_timeout_s`: it stops commanding as well.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from tnr_air.config import MavlinkConfig
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError, wait_for_climb, wait_until

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's import: MAVLink 2 (signing, extensions)

from pymavlink import mavutil  # noqa: E402

log = logging.getLogger(__name__)
M = mavutil.mavlink

# SET_POSITION_TARGET_LOCAL_NED: use vx, vy, vz and yaw_rate; ignore position, acceleration and yaw
VELOCITY_YAW_RATE_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                          | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight
TELEMETRY_MESSAGES = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_SYS_STATUS,
                      M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                      M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
ARDUPILOT_STREAM_GROUPS = (M.MAV_DATA_STREAM_EXTENDED_STATUS, M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1,
                           M.MAV_DATA_STREAM_EXTRA3)
FLAVOURS = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
COMMAND_MODE = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
# after an accepted mode change, a heartbeat still showing the old mode within this time was sent before the
# switch (UDP may reorder), not a pilot override; the next heartbeat (1 Hz) decides
STALE_HEARTBEAT_S = 1.2
IN_AIR_STATES = (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF, M.MAV_LANDED_STATE_LANDING)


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


@dataclass
class _Link:
    """What the reader thread has learnt; guarded by MavlinkVehicle._lock."""

    autopilot: Optional[int] = None
    vehicle_type: Optional[int] = None
    base_mode: int = 0
    custom_mode: int = 0
    mode: str = ""
    armed: bool = False
    heartbeat_t: float = 0.0
    landed_state: Optional[int] = None
    firmware: str = ""
    battery_pct: Optional[float] = None
    position_ned: Optional[tuple[float, float, float]] = None
    velocity_ned: Optional[tuple[float, float, float]] = None
    position_t: float = 0.0
    attitude: Optional[tuple[float, float, float]] = None  # roll, pitch, yaw (rad)
    attitude_t: float = 0.0
    relative_alt_m: Optional[float] = None
    acks: dict = field(default_factory=dict)  # command -> (result, monotonic time)
    params: dict = field(default_factory=dict)
    statustexts: deque = field(default_factory=lambda: deque(maxlen=50))  # (monotonic time, severity, text)
    bad_data: int = 0
    messages: int = 0


class MavlinkVehicle(Vehicle):
    name = "mavlink"

    def __init__(self, config: MavlinkConfig | None = None,
                 frame_source: Optional[Callable[[object], object]] = None):
        """`frame_source(pose) -> RGB` renders the camera for `camera: sim` (default: the simulator's world)."""
        self.cfg = config or MavlinkConfig()
        self._frame_source = frame_source
        self._conn = None
        self._camera = None
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()  # pymavlink's sequence numbers and signing are not thread-safe
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._link = _Link()
        self._flavour = ""
        self._target = (1, 1)
        self._setpoint = VelocityCommand.zero()
        self._setpoint_t = 0.0
        self._streaming = False  # the keep-alive sends setpoints
        self._engaged = False  # in GUIDED/OFFBOARD under our command
        self._override = False
        self._override_reason = ""
        self._link_ok = False
        self._connected = False
        self._previous_mode = ""  # the mode before our last accepted mode change, and when it was accepted:
        self._mode_set_t = 0.0  # a heartbeat sent before the switch may still arrive (see STALE_HEARTBEAT_S)

    # --- connection -----------------------------------------------------------------------------------------

    @property
    def flavour(self) -> str:
        """'ardupilot' or 'px4' once connected."""
        return self._flavour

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
        self._stop.clear()
        self._threads = [threading.Thread(target=self._rx_loop, name="mavlink-rx", daemon=True),
                         threading.Thread(target=self._tx_loop, name="mavlink-keepalive", daemon=True)]
        for t in self._threads:
            t.start()
        try:
            self._wait_autopilot()
            self._request_version()
            self._request_streams()
            self._start_camera()
        except Exception:
            self.close()
            raise
        self._connected = True
        log.info("mavlink: %s %s on %s (system %d), mode %s", self._flavour, self._link.firmware or "",
                 cfg.connect, self._target[0], self._link.mode)

    def _wait_autopilot(self) -> None:
        deadline = time.monotonic() + self.cfg.heartbeat_timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                autopilot = self._link.autopilot
            if autopilot is not None:
                if autopilot not in FLAVOURS:
                    name = M.enums["MAV_AUTOPILOT"].get(autopilot)
                    raise VehicleError(f"mavlink: autopilot {name.name if name else autopilot} is not supported "
                                       f"(PX4 and ArduPilot are)")
                self._flavour = FLAVOURS[autopilot]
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
            if wait_until(lambda: bool(self._link.firmware), min(1.0, self.cfg.ack_timeout_s)):
                return
        log.warning("mavlink: no AUTOPILOT_VERSION; firmware version unknown")

    def _request_streams(self) -> None:
        """ArduPilot sends nothing until asked; PX4 streams by default, but at its own rates."""
        interval_us = 1e6 / self.cfg.telemetry_hz
        refused = []
        for msg_id in TELEMETRY_MESSAGES:  # one at a time: the ACKs differ only by their order
            result = self._command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
            if result != M.MAV_RESULT_ACCEPTED:
                refused.append((msg_id, result))
                if result is None:  # no answer at all: it will not answer the others either
                    break
        if refused and self._flavour == "ardupilot":
            log.warning("mavlink: SET_MESSAGE_INTERVAL refused (%s); using REQUEST_DATA_STREAM",
                        ", ".join(f"{i}: {result_name(r)}" for i, r in refused))
            for group in ARDUPILOT_STREAM_GROUPS:
                self._send("request_data_stream_send", *self._target, group, int(self.cfg.telemetry_hz), 1)
        elif refused:
            log.warning("mavlink: message intervals refused: %s",
                        ", ".join(f"{i}: {result_name(r)}" for i, r in refused))

    def _start_camera(self) -> None:
        from tnr_air.vehicles.camera import start_camera

        self._camera = start_camera(self.cfg.camera, self._frame_source, self._pose_for_camera)

    def close(self) -> None:
        self._streaming = False
        self._engaged = False
        self._stop.set()
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        if self._camera is not None:
            self._camera.close()
            self._camera = None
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
                    self._link.bad_data += 1
                log.debug("mavlink: receive error: %s", exc)
                time.sleep(0.01)
                msg = None
            if msg is not None:
                try:
                    self._on_message(msg)
                except Exception:
                    log.exception("mavlink: handling %s failed", msg.get_type())
            self._check_link()

    def _tx_loop(self) -> None:
        period = 1.0 / self.cfg.setpoint_hz
        next_hb = 0.0
        while not self._stop.wait(period):
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send("heartbeat_send", M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                           M.MAV_STATE_ACTIVE)
            if self._streaming and self._link_ok and not self._override:
                fresh = now - self._setpoint_t <= self.cfg.command_timeout_s
                self._send_setpoint(self._setpoint if fresh else VelocityCommand.zero())

    def _check_link(self) -> None:
        with self._lock:
            hb_t = self._link.heartbeat_t
        if self._link_ok and hb_t and time.monotonic() - hb_t > self.cfg.link_timeout_s:
            self._link_ok = False
            was_commanding = self._streaming
            self._streaming = False
            self._engaged = False
            log.error("mavlink: link lost: no heartbeat for %.1f s; %s", self.cfg.link_timeout_s,
                      "stopped commanding, the autopilot's failsafe is in charge" if was_commanding else "")

    # --- incoming -------------------------------------------------------------------------------------------

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            with self._lock:
                self._link.bad_data += 1
            return
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        now = time.monotonic()
        with self._lock:
            link = self._link
            link.messages += 1
            if kind == "HEARTBEAT":
                if msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER) or \
                        msg.autopilot == M.MAV_AUTOPILOT_INVALID:
                    return  # a ground station or another companion, not the autopilot
                if link.autopilot is None:
                    self._target = (src_sys, src_comp)
                elif (src_sys, src_comp) != self._target:
                    return
                link.autopilot, link.vehicle_type = msg.autopilot, msg.type
                link.base_mode, link.custom_mode = msg.base_mode, msg.custom_mode
                link.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                new_mode = mavutil.mode_string_v10(msg)
                old_mode, link.mode = link.mode, new_mode
                link.heartbeat_t = now
            elif src_sys != self._target[0]:
                return
            elif kind == "COMMAND_ACK":
                if src_comp == self._target[1]:  # not a camera's or gimbal's answer
                    link.acks[msg.command] = (msg.result, now)
                return
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                link.statustexts.append((now, msg.severity, text.rstrip("\0")))
                level = logging.WARNING if msg.severity <= M.MAV_SEVERITY_WARNING else logging.INFO
                log.log(level, "autopilot: %s", text)
                return
            elif kind == "LOCAL_POSITION_NED":
                link.position_ned = (msg.x, msg.y, msg.z)
                link.velocity_ned = (msg.vx, msg.vy, msg.vz)
                link.position_t = now
                return
            elif kind == "GLOBAL_POSITION_INT":
                link.relative_alt_m = msg.relative_alt / 1000.0
                return
            elif kind == "ATTITUDE":
                link.attitude = (msg.roll, msg.pitch, msg.yaw)
                link.attitude_t = now
                return
            elif kind == "SYS_STATUS":
                if msg.battery_remaining >= 0:
                    link.battery_pct = float(msg.battery_remaining)
                return
            elif kind == "BATTERY_STATUS":
                if msg.battery_remaining >= 0:
                    link.battery_pct = float(msg.battery_remaining)
                return
            elif kind == "EXTENDED_SYS_STATE":
                link.landed_state = msg.landed_state
                return
            elif kind == "AUTOPILOT_VERSION":
                v = msg.flight_sw_version
                link.firmware = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"
                return
            elif kind == "PARAM_VALUE":
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
                link.params[pid.rstrip("\0")] = msg.param_value
                return
            else:
                return
        # a heartbeat: was it a mode change away from ours?
        if kind == "HEARTBEAT":
            if not self._link_ok and self._connected:
                log.warning("mavlink: heartbeat back; not commanding until engage()")
                self._link_ok = True
            command_mode = COMMAND_MODE.get(FLAVOURS.get(msg.autopilot, ""), "")
            stale = new_mode == self._previous_mode and time.monotonic() - self._mode_set_t < STALE_HEARTBEAT_S
            if self._engaged and new_mode != command_mode and not stale:
                self._engaged = False
                self._streaming = False
                self._override = True
                self._override_reason = f"mode changed {old_mode or command_mode} -> {new_mode}"
                log.warning("mavlink: pilot override: %s; stopped commanding", self._override_reason)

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
            self._link.acks.pop(command, None)
        t = time.monotonic()
        self._send("command_long_send", *self._target, command, 0, *p)
        return t

    def _command_ack(self, command: int, *params: float, timeout_s: Optional[float] = None) -> Optional[int]:
        sent_t = self._command_long(command, *params)
        deadline = sent_t + (timeout_s if timeout_s is not None else self.cfg.ack_timeout_s)
        while time.monotonic() < deadline:
            with self._lock:
                ack = self._link.acks.get(command)
            if ack is not None and ack[1] >= sent_t and ack[0] != M.MAV_RESULT_IN_PROGRESS:
                return ack[0]
            time.sleep(0.01)
        return None

    def _texts_since(self, t: float) -> list[str]:
        with self._lock:
            return [text for (st, sev, text) in self._link.statustexts if st >= t and sev <= M.MAV_SEVERITY_WARNING]

    def _refusal(self, what: str, result: Optional[int], since_t: float) -> VehicleError:
        texts = self._texts_since(since_t)
        words = "; ".join(dict.fromkeys(texts)) if texts else "no STATUSTEXT"
        return VehicleError(f"{self._flavour or 'autopilot'} refused {what}: {result_name(result)}: {words}")

    def _send_setpoint(self, cmd: VelocityCommand) -> None:
        frame = {"body_ned": M.MAV_FRAME_BODY_NED, "body_offset_ned": M.MAV_FRAME_BODY_OFFSET_NED}.get(
            self.cfg.velocity_frame,
            M.MAV_FRAME_BODY_OFFSET_NED if self._flavour == "ardupilot" else M.MAV_FRAME_BODY_NED)
        boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        # body FRD in, body FRD out: forward = x, right = y, down = z, yaw rate clockwise-positive about z
        self._send("set_position_target_local_ned_send", boot_ms, *self._target, frame, VELOCITY_YAW_RATE_MASK,
                   0.0, 0.0, 0.0, cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, 0.0, 0.0, 0.0, 0.0,
                   cmd.yaw_rate_rad_s)

    # --- modes, arming, takeoff, landing --------------------------------------------------------------------

    def set_mode(self, name: str, timeout_s: Optional[float] = None) -> None:
        """Switch mode (pymavlink's names: GUIDED, LOITER, LAND...; PX4: OFFBOARD, POSCTL, LOITER, LAND...),
        retrying while the autopilot refuses, until `timeout_s` (default: ack_timeout_s)."""
        self._require_link()
        if self._flavour == "px4":
            if name not in mavutil.px4_map:
                raise VehicleError(f"px4: unknown mode {name!r} (known: {', '.join(sorted(mavutil.px4_map))})")
            base, main, sub = mavutil.px4_map[name]
            params = (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))
        else:
            modes = mavutil.mode_mapping_byname(self._link.vehicle_type) or mavutil.mode_mapping_acm
            if name not in modes:
                raise VehicleError(f"ardupilot: unknown mode {name!r} (known: {', '.join(sorted(modes))})")
            params = (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(modes[name]))
        start = time.monotonic()
        deadline = start + (timeout_s if timeout_s is not None else self.cfg.ack_timeout_s)
        result = None
        while True:
            if self._link.mode == name:
                return
            attempt_t = time.monotonic()
            result = self._command_ack(M.MAV_CMD_DO_SET_MODE, *params)
            if result == M.MAV_RESULT_ACCEPTED:  # both autopilots acknowledge after the switch
                with self._lock:
                    self._previous_mode, self._link.mode = self._link.mode, name
                    self._mode_set_t = time.monotonic()
                return
            if time.monotonic() + 0.5 > deadline:
                raise self._refusal(f"mode {name}", result, start)
            log.info("mavlink: mode %s refused (%s: %s); retrying", name, result_name(result),
                     "; ".join(self._texts_since(attempt_t)) or "no reason given")
            time.sleep(0.5)

    def arm(self) -> None:
        """Arm, retrying while the autopilot refuses (e.g. no position estimate yet) until arm_timeout_s; then
        fail with the autopilot's own words."""
        self._require_link()
        start = time.monotonic()
        deadline = start + self.cfg.arm_timeout_s
        while True:
            if self._link.armed:
                return
            attempt_t = time.monotonic()
            result = self._command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            if result == M.MAV_RESULT_ACCEPTED:  # both autopilots acknowledge once armed
                with self._lock:
                    self._link.armed = True  # until the next heartbeat says otherwise
                log.info("mavlink: armed")
                return
            if time.monotonic() + 1.0 > deadline:
                raise self._refusal(f"to arm (for {self.cfg.arm_timeout_s:.0f} s)", result, start)
            log.info("mavlink: arming refused (%s: %s); retrying", result_name(result),
                     "; ".join(self._texts_since(attempt_t)) or "no reason given")
            time.sleep(1.0)

    def takeoff(self, height_m: float | None = None) -> None:
        """Take off to `height_m` above home and engage (GUIDED / OFFBOARD) for velocity commands."""
        self._require_link()
        target = self.cfg.takeoff_height_m if height_m is None else height_m
        if self.telemetry().flying:
            self.engage()
            return
        start = time.monotonic()
        if self._flavour == "ardupilot":
            self.set_mode("GUIDED", timeout_s=self.cfg.arm_timeout_s)
            self.arm()
            result = self._command_ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, target)
        else:
            self._set_param("MIS_TAKEOFF_ALT", target)
            self.arm()
            # PX4 reads param7 as AMSL; NaN means "MIS_TAKEOFF_ALT above home"
            result = self._command_ack(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        if result != M.MAV_RESULT_ACCEPTED:
            raise self._refusal("takeoff", result, start)
        wait_for_climb(self, target, self.cfg.takeoff_timeout_s, self._flavour)
        self.engage()

    def engage(self) -> None:
        """Take command: stream zero setpoints, then switch to GUIDED/OFFBOARD. Clears a pilot override, so
        call it only when the pilot hands control back."""
        self._require_link()
        mode = COMMAND_MODE[self._flavour]
        self._override = False
        self._override_reason = ""
        self._set_cmd(VelocityCommand.zero())
        self._streaming = True
        if self._flavour == "px4":
            time.sleep(max(0.5, 10 / self.cfg.setpoint_hz))  # PX4 enters OFFBOARD only with a live stream
        try:
            self.set_mode(mode)
        except VehicleError:
            self._streaming = False
            raise
        self._engaged = True

    def land(self) -> None:
        if self._override:
            log.warning("mavlink: not landing: the pilot has control (%s)", self._override_reason)
            return
        if not self._link_ok:
            log.error("mavlink: not landing: link lost; the autopilot's failsafe is in charge")
            return
        start = time.monotonic()
        self._set_cmd(VelocityCommand.zero())
        was_engaged, self._engaged = self._engaged, False  # the mode change to LAND is ours, not the pilot's
        result = self._command_ack(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, 0)
        if result != M.MAV_RESULT_ACCEPTED:
            self._engaged = was_engaged  # still in command: keep hovering
            raise self._refusal("to land", result, start)
        self._streaming = False
        if not wait_until(lambda: not self.telemetry().flying, self.cfg.takeoff_timeout_s):
            raise VehicleError(f"{self._flavour}: still flying {self.cfg.takeoff_timeout_s:.0f} s after LAND")

    def disarm(self, force: bool = False) -> None:
        start = time.monotonic()
        result = self._command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM_MAGIC if force else 0.0)
        if result != M.MAV_RESULT_ACCEPTED:
            raise self._refusal("to disarm", result, start)

    def emergency_stop(self) -> None:
        """Motors off now, even in flight: the vehicle falls."""
        self._streaming = False
        self._engaged = False
        self.disarm(force=True)

    def _set_param(self, name: str, value: float) -> None:
        with self._lock:
            self._link.params.pop(name, None)
        self._send("param_set_send", *self._target, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
        if not wait_until(lambda: name in self._link.params, self.cfg.ack_timeout_s):
            raise VehicleError(f"{self._flavour}: no PARAM_VALUE after setting {name}")
        if abs(self._link.params[name] - value) > 1e-3:
            raise VehicleError(f"{self._flavour}: {name} stays {self._link.params[name]} after setting {value}")

    # --- velocity -------------------------------------------------------------------------------------------

    def send_velocity(self, cmd: VelocityCommand) -> None:
        if self._override:
            raise VehicleError(f"{self._flavour}: pilot override ({self._override_reason}); not commanding")
        self._require_link()
        if not self._engaged:
            raise VehicleError(f"{self._flavour}: not in {COMMAND_MODE[self._flavour]} under our command; "
                               f"take off or engage() first")
        self._set_cmd(cmd)
        self._send_setpoint(cmd)

    def hover(self) -> None:
        if self._engaged and self._link_ok and not self._override:
            self._set_cmd(VelocityCommand.zero())
            self._send_setpoint(VelocityCommand.zero())

    def _set_cmd(self, cmd: VelocityCommand) -> None:
        self._setpoint = cmd
        self._setpoint_t = time.monotonic()

    def _require_link(self) -> None:
        if self._conn is None or not self._flavour:
            raise VehicleError("mavlink: not connected")
        if not self._link_ok:
            raise VehicleError(f"{self._flavour}: link lost (no heartbeat for {self.cfg.link_timeout_s:.1f} s)")

    # --- readings -------------------------------------------------------------------------------------------

    @property
    def commanding(self) -> bool:
        """True while setpoints flow from this backend."""
        return self._streaming and self._link_ok and not self._override

    def info(self) -> dict:
        with self._lock:
            link = self._link
            return {"autopilot": self._flavour, "firmware": link.firmware, "system": self._target[0],
                    "component": self._target[1], "mode": link.mode, "armed": link.armed,
                    "battery_pct": link.battery_pct, "position_estimate": self.position_estimate_ok(),
                    "messages": link.messages, "bad_data": link.bad_data}

    def position_estimate_ok(self) -> bool:
        """Both autopilots publish LOCAL_POSITION_NED only with a valid local position."""
        return self._link.position_t > 0 and time.monotonic() - self._link.position_t < 2.0

    def _pose_for_camera(self):
        return self.telemetry().pose()

    def latest_frame(self) -> Optional[Frame]:
        return self._camera.latest() if self._camera is not None else None

    def camera_fps(self) -> Optional[float]:
        return getattr(self._camera, "fps", None) if self._camera is not None else None

    def telemetry(self) -> Telemetry:
        with self._lock:
            link = self._link
            altitude = -link.position_ned[2] if link.position_ned is not None else link.relative_alt_m
            if link.landed_state is not None:
                flying = link.landed_state in IN_AIR_STATES
            else:
                flying = link.armed and (altitude or 0.0) > 0.3
            roll, pitch, yaw = link.attitude if link.attitude is not None else (None, None, None)
            return Telemetry(stamp=max(link.position_t, link.attitude_t) or link.heartbeat_t,
                             battery_pct=link.battery_pct,
                             altitude_m=altitude, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
                             velocity_ned_m_s=link.velocity_ned, position_ned_m=link.position_ned,
                             armed=link.armed, flying=flying, link_ok=self._link_ok,
                             pilot_override=self._override, mode=link.mode,
                             extra={"autopilot": self._flavour, "landed_state": link.landed_state,
                                    "override_reason": self._override_reason or None,
                                    "commanding": self.commanding})

