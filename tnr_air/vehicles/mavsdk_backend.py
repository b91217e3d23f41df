"""MAVSDK backend for PX4 multicopters: the MAVLink backend's behaviour on MAVSDK's native binding.

It uses the `mavsdk` package from version 4 on (`pip install "mavsdk>=4.1,<5"`): a ctypes binding of MAVSDK's C
library, shipped in the wheel (libcmavsdk.so), that runs inside the tnr-air process. There is no mavsdk_server
helper process and no gRPC port (that is the older API, now the `mavsdk-grpc` package), so nothing outlives
tnr-air: when the process dies, MAVSDK's setpoint thread dies with it and PX4's offboard failsafe acts
(COM_OF_LOSS_T, then COM_OBL_RC_ACT).

Connection: MAVSDK URLs, `udpin://0.0.0.0:14540` (PX4 SITL's offboard link), `udpout://192.168.1.10:14540`,
`tcpout://127.0.0.1:5760`, `serial:///dev/ttyACM0:57600`. The `mavlink:` config section is reused, so its
pymavlink forms are translated (`udpin:0.0.0.0:14550` -> `udpin://0.0.0.0:14550`, `tcp:HOST:PORT` ->
`tcpout://HOST:PORT`, `/dev/ttyACM0,57600` -> `serial:///dev/ttyACM0:57600`).

Commanding: Offboard with VelocityBodyYawspeed (forward, right, down in m/s, yaw speed in deg/s clockwise:
our body FRD, the yaw rate converted from rad/s). The height held (tnr_air.vehicles.autopilot, moved by the
commanded climb rate) is kept by a climb correction on the down velocity, from PX4's reported height, at the
keep-alive's 20 Hz: velocity-only setpoints let PX4's height wander with the horizontal speed, and MAVSDK's
Offboard has no setpoint with a position z and a yaw rate (set_position_velocity_ned holds x/y and takes an
absolute yaw; the repeat steers by yaw rate). MAVSDK re-sends the current setpoint at 20 Hz by itself;
PX4 enters OFFBOARD only while setpoints already stream, so engage() sets a zero setpoint first, lets it
stream, then starts offboard. Modes are named as pymavlink names PX4's (MAVSDK's HOLD is LOITER, RETURN_TO_LAUNCH
is RTL), so that both backends read the same.

Safety, as the MAVLink backend (the shared half is tnr_air/vehicles/autopilot.py, the keep-alive with its
dead-man tnr_air/vehicles/keepalive.py):
- zero velocity when the caller has not sent a command for `command_timeout_s` (MAVSDK would otherwise repeat
  the last setpoint for ever); after `hang_timeout_s` the dead-man hands the vehicle back: MAVSDK's setpoint
  stream ends and PX4's own offboard-loss failsafe acts;
- a flight mode leaving OFFBOARD (the pilot's switch, or a failsafe) stops commanding at once and sets
  `telemetry().pilot_override`; the backend never takes control back by itself, land() and hover() do nothing;
- no telemetry for `link_timeout_s` (or MAVSDK's own heartbeat timeout): it stops commanding.
Stopping means dropping MAVSDK's Offboard plugin, which ends its setpoint stream without a mode change
(Offboard.stop() would switch PX4 to Hold, over the pilot's choice).
- PX4 in a mode it refuses to arm in (OFFBOARD after a landing, RTL) is first put in Hold; the takeoff is done when
  PX4 says so (its takeoff mode ended in Hold with the vehicle in the air, NAV_MC_ALT_RAD short of
  set_takeoff_altitude's MIS_TAKEOFF_ALT), and the rest is climbed in OFFBOARD.

MAVSDK's own log (one per process) goes to the `tnr_air.vehicles.mavsdk_backend.mavsdk` logger, not stderr.

Signing is not offered by MAVSDK's connection URLs: use the MAVLink backend for a signed link. ArduPilot is
refused: this backend's override detection is PX4's OFFBOARD; the MAVLink backend flies ArduPilot.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Callable, NamedTuple, Optional

from tnr_air.config import MavlinkConfig
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.autopilot import PX4_ARMING_MODE, PX4_NOT_ARMABLE, AutopilotState, AutopilotVehicle, \
    wait_for_takeoff
from tnr_air.vehicles.base import VehicleError, wait_until
from tnr_air.vehicles.keepalive import HandedBack, KeepAlive

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger(__name__ + ".mavsdk")

PRE_STREAM_S = 0.5  # zero setpoints streamed before the switch to OFFBOARD
WATCHDOG_PERIOD_S = 0.05
# MAVSDK's STATUSTEXT types as MAV_SEVERITY numbers (0 emergency .. 7 debug)
SEVERITY = {"EMERGENCY": 0, "ALERT": 1, "CRITICAL": 2, "ERROR": 3, "WARNING": 4, "NOTICE": 5, "INFO": 6,
            "DEBUG": 7}
# MAVSDK's flight modes under pymavlink's names for PX4's
MODE_NAMES = {"HOLD": "LOITER", "RETURN_TO_LAUNCH": "RTL", "FOLLOW_ME": "FOLLOWME", "UNKNOWN": ""}
LANDED_STATES = {"TAKING_OFF": "TAKEOFF", "UNKNOWN": ""}


def mavsdk_url(connect: str, default_baud: int) -> str:
    """A MAVSDK connection URL; pymavlink's forms (the `mavlink:` section's) are translated."""
    scheme, sep, rest = connect.partition("://")
    if sep:
        if scheme in ("udp", "udpin") and rest.startswith(":"):  # MAVSDK 1.x's `udp://:14540`: listen on all
            return f"udpin://0.0.0.0{rest}"
        return "udpin://" + rest if scheme == "udp" else connect  # `udp://` is deprecated for `udpin://`
    scheme, sep, rest = connect.partition(":")
    if sep and scheme in ("udpin", "udp"):  # pymavlink's `udp:` listens, as udpin
        return f"udpin://{rest}"
    if sep and scheme in ("udpout", "tcpin"):
        return f"{scheme}://{rest}"
    if sep and scheme == "tcp":  # pymavlink's `tcp:` connects out
        return f"tcpout://{rest}"
    if connect.startswith("/") or connect.upper().startswith("COM"):
        device, comma, baud = connect.partition(",")
        if comma and not baud.isdigit():
            raise VehicleError(f"mavsdk connection {connect!r}: the baud rate after ',' must be a number")
        return f"serial://{device}:{baud if comma else default_baud}"
    raise VehicleError(f"mavsdk connection {connect!r}: expected a MAVSDK URL (udpin://0.0.0.0:14540, "
                       f"udpout://HOST:PORT, tcpout://HOST:PORT, serial:///dev/ttyACM0:57600)")


class _Api(NamedTuple):
    """The MAVSDK modules, imported on connect() so that the other backends do without the package."""

    mavsdk: object
    action: object
    info: object
    offboard: object
    param: object
    telemetry: object


def _import_mavsdk() -> _Api:
    try:
        import mavsdk
        from mavsdk.plugins.action import action
        from mavsdk.plugins.info import info
        from mavsdk.plugins.offboard import offboard
        from mavsdk.plugins.param import param
        from mavsdk.plugins.telemetry import telemetry
    except ImportError as exc:
        raise VehicleError(f"mavsdk backend: the MAVSDK binding is not installed ({exc}); "
                           f"pip install 'mavsdk>=4.1,<5'") from exc
    if not hasattr(mavsdk, "Configuration"):  # the gRPC MAVSDK-Python (mavsdk < 4) has another API
        raise VehicleError(f"mavsdk backend: needs mavsdk >= 4 (the native binding), found "
                           f"{getattr(mavsdk, '__version__', 'an older version')}")
    return _Api(mavsdk, action, info, offboard, param, telemetry)


def _route_mavsdk_log(mavsdk) -> None:
    """Send MAVSDK's log to Python logging (its default prints to stderr); the same handler each time."""
    levels = {"DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARN": logging.WARNING, "ERROR": logging.ERROR}

    def handler(level, message: str, _file, _line) -> bool:
        mavsdk_log.log(levels.get(level.name, logging.INFO), "%s", message)
        return True  # handled: MAVSDK does not print it

    mavsdk.log_subscribe(handler)


class MavsdkVehicle(AutopilotVehicle):
    name = "mavsdk"
    flavour = ""

    def __init__(self, config: MavlinkConfig | None = None,
                 frame_source: Optional[Callable[[object], object]] = None):
        """`frame_source(pose) -> RGB` renders the camera for `camera: sim` (default: the simulator's world)."""
        super().__init__(config or MavlinkConfig(), frame_source)
        self._api: Optional[_Api] = None
        self._mavsdk = None
        self._system = None
        self._action = None
        self._telemetry = None
        self._info = None
        self._param = None
        self._offboard = None  # exists only while we command: dropping it ends MAVSDK's setpoint stream
        self._last_set: Optional[VelocityCommand] = None  # what MAVSDK repeats now
        self._connected = True  # MAVSDK's own heartbeat watch
        self._reported_mode: Optional[tuple[str, float]] = None  # from MAVSDK's thread, for the keep-alive's

    # --- connection -----------------------------------------------------------------------------------------

    def connect(self) -> None:
        cfg = self.cfg
        if cfg.signing_key_file:
            raise VehicleError("mavsdk backend: MAVLink signing is not available through MAVSDK's connection "
                               "URLs; use --vehicle mavlink for a signed link")
        url = mavsdk_url(cfg.connect, cfg.baud)
        self._api = api = _import_mavsdk()
        mavsdk = api.mavsdk
        _route_mavsdk_log(mavsdk)
        # a companion computer (heartbeat MAV_TYPE_ONBOARD_CONTROLLER, always sent), with our ids
        configuration = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.COMPANION_COMPUTER)
        configuration.system_id, configuration.component_id = cfg.source_system, cfg.source_component
        self._mavsdk = mavsdk.Mavsdk(configuration)
        configuration.destroy()  # MAVSDK copied it
        self._state = AutopilotState()
        try:
            result = self._mavsdk.add_any_connection(url)
            if result != mavsdk.ConnectionResult.SUCCESS:
                raise VehicleError(f"mavsdk: cannot open {url!r}: {result.name}")
            self._system = self._mavsdk.first_autopilot(cfg.heartbeat_timeout_s)
            if self._system is None:
                raise VehicleError(f"mavsdk: no autopilot on {url!r} within {cfg.heartbeat_timeout_s:.1f} s")
            autopilot = self._system.autopilot_type()
            if autopilot.name != "PX4":
                raise VehicleError(f"mavsdk backend: autopilot {autopilot.name} is not supported (PX4 is; "
                                   f"--vehicle mavlink flies ArduPilot)")
            self.flavour = "px4"
            self._action = api.action.Action(self._system)
            self._telemetry = api.telemetry.Telemetry(self._system)
            self._info = api.info.Info(self._system)
            self._param = api.param.Param(self._system)
            self._subscribe()
            self._seed_state()
            self._request_rates()
            self._read_version()
            self._link_ok = True
            self._keepalive = KeepAlive("mavsdk", period_s=WATCHDOG_PERIOD_S, command_timeout_s=cfg.command_timeout_s,
                                        hang_timeout_s=cfg.hang_timeout_s, send=self._set_setpoint,
                                        active=lambda: self._offboard is not None and self._link_ok
                                        and not self._override,
                                        hand_back=self._hand_back, housekeeping=self._housekeeping)
            self._keepalive.start()
            self._start_camera()
        except Exception:
            self.close()
            raise
        log.info("mavsdk: PX4 %s on %s (system %d), mode %s", self._state.firmware, url,
                 self._system.get_system_id(), self._state.mode)

    def _subscribe(self) -> None:
        tel = self._telemetry
        tel.subscribe_flight_mode(lambda mode, _: self._on_mode(mode.name))
        tel.subscribe_armed(lambda armed, _: self._update("ARMED", armed=bool(armed)))
        tel.subscribe_in_air(lambda in_air, _: self._update("IN_AIR", in_air=bool(in_air)))
        tel.subscribe_landed_state(lambda state, _: self._update(
            "EXTENDED_SYS_STATE", landed_state=LANDED_STATES.get(state.name, state.name)))
        tel.subscribe_battery(lambda b, _: self._on_battery(b.remaining_percent))
        tel.subscribe_position_velocity_ned(lambda pv, _: self._on_position(pv))
        tel.subscribe_attitude_euler(lambda a, _: self._on_attitude(a))
        tel.subscribe_status_text(lambda s, _: self._on_statustext(s.type.name, s.text))
        self._system.subscribe_is_connected(lambda connected, _: setattr(self, "_connected", bool(connected)))

    def _seed_state(self) -> None:
        """What MAVSDK knows already (the subscriptions report only what comes next); the mode at the latest
        with PX4's next heartbeat."""
        tel = self._telemetry
        if self._reported_mode is None:
            self._on_mode(tel.flight_mode().name)
        with self._lock:
            self._state.armed = bool(tel.armed())
        self._take_reported_mode()
        if not wait_until(lambda: self._take_reported_mode() not in ("", "UNKNOWN"), 1.5):
            log.warning("mavsdk: flight mode unknown")

    def _request_rates(self) -> None:
        """PX4 streams by default, but at its own rates."""
        tel = self._telemetry
        for what, set_rate in (("position", tel.set_rate_position_velocity_ned),
                               ("attitude", tel.set_rate_attitude_euler)):
            try:
                set_rate(self.cfg.telemetry_hz)
            except self._api.telemetry.TelemetryError as exc:
                log.warning("mavsdk: %s rate %.0f Hz refused: %s", what, self.cfg.telemetry_hz, exc)

    def _read_version(self) -> None:
        try:
            v = self._info.get_version()
            self._state.firmware = f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
        except self._api.info.InfoError as exc:
            log.warning("mavsdk: firmware version unknown: %s", exc)

    def close(self) -> None:
        self._engaged = False
        if self._keepalive is not None:
            self._keepalive.stop()
        self._drop_offboard()
        self._close_camera()
        for plugin in (self._param,):
            if plugin is not None:
                plugin.destroy()
        if self._mavsdk is not None:
            self._mavsdk.destroy()  # its systems, plugins and subscriptions go with it
            self._mavsdk = None
        self._system = self._action = self._telemetry = self._info = self._param = None
        self._link_ok = False

    # --- callbacks (MAVSDK's thread: record only, never call back into MAVSDK) -------------------------------

    def _update(self, message: str, **values) -> None:
        with self._lock:
            for name, value in values.items():
                if hasattr(self._state, name):
                    setattr(self._state, name, value)
            self._state.arrived(message, time.monotonic())

    def _on_mode(self, mode: str) -> None:
        self._reported_mode = (MODE_NAMES.get(mode, mode), time.monotonic())
        with self._lock:
            self._state.arrived("HEARTBEAT", time.monotonic())

    def _on_battery(self, remaining_pct: float) -> None:
        if math.isfinite(remaining_pct) and remaining_pct >= 0:
            self._update("BATTERY_STATUS", battery_pct=float(remaining_pct))

    def _on_position(self, pv) -> None:
        p, v = pv.position, pv.velocity
        now = time.monotonic()
        with self._lock:
            self._state.position_arrived((p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s), now)
            self._state.arrived("LOCAL_POSITION_NED", now)

    def _on_attitude(self, a) -> None:
        self._update("ATTITUDE", attitude=(math.radians(a.roll_deg), math.radians(a.pitch_deg),
                                           math.radians(a.yaw_deg)), attitude_t=time.monotonic())

    def _on_statustext(self, kind: str, text: str) -> None:
        severity = SEVERITY.get(kind, 6)
        with self._lock:
            self._state.statustexts.append((time.monotonic(), severity, text))
            self._state.arrived("STATUSTEXT", time.monotonic())
        log.log(logging.WARNING if severity <= 4 else logging.INFO, "autopilot: %s", text)

    # --- the keep-alive's duties ----------------------------------------------------------------------------

    def _housekeeping(self, now: float) -> None:
        self._take_reported_mode()
        self._check_link(now)

    def _take_reported_mode(self) -> str:
        """Hand a mode report from MAVSDK's thread to the shared mode logic (which may stop commanding, and so
        calls into MAVSDK: not allowed on its own thread)."""
        reported = self._reported_mode
        if reported is not None and (reported[0] != self._state.mode or reported[1] > self._state.mode_t):
            self._mode_reported(*reported)
        return self._state.mode

    def _check_link(self, now: float) -> None:
        silent_s = now - self._state.rx_t
        if self._link_ok and (not self._connected or silent_s > self.cfg.link_timeout_s):
            self._link_ok = False
            was_commanding = self._engaged
            self._stop_commanding()
            log.error("mavsdk: link lost (%s); %s",
                      "MAVSDK: heartbeats timed out" if not self._connected else f"nothing for {silent_s:.1f} s",
                      "stopped commanding, the autopilot's failsafe is in charge" if was_commanding else "")
        elif not self._link_ok and self._connected and silent_s < 1.0 and self._system is not None:
            log.warning("mavsdk: link back; not commanding until engage()")
            self._link_ok = True

    # --- commanding -----------------------------------------------------------------------------------------

    def _set_setpoint(self, cmd: VelocityCommand) -> None:
        """Hand the setpoint to MAVSDK, which repeats it at 20 Hz (so only a change is handed over)."""
        offboard_mod = self._api.offboard
        with self._keepalive.lock:
            if self._offboard is None:
                return
            now = time.monotonic()
            last_t = self._height_t
            height = self._height_setpoint(cmd, now)
            down = cmd.down_m_s
            if height is not None:  # the height held: a climb correction, each tick
                down -= self._climb_correction(height, min(max(now - last_t, 0.0), 0.2))
            elif cmd == self._last_set:
                return
            # body FRD in, body FRD out; MAVSDK takes the yaw speed in deg/s, clockwise-positive like ours
            setpoint = offboard_mod.VelocityBodyYawspeed(cmd.forward_m_s, cmd.right_m_s, down,
                                                         math.degrees(cmd.yaw_rate_rad_s))
            try:
                self._offboard.set_velocity_body(setpoint)
            except offboard_mod.OffboardError as exc:
                raise VehicleError(f"px4: setpoint not taken: {exc.result.name}") from exc
            self._last_set = cmd

    def _stop_commanding(self) -> None:
        self._engaged = False
        self._drop_offboard()

    def _drop_offboard(self) -> None:
        lock = self._keepalive.lock if self._keepalive is not None else None
        if lock is not None:
            lock.acquire()
        try:
            offboard, self._offboard, self._last_set = self._offboard, None, None
        finally:
            if lock is not None:
                lock.release()
        if offboard is not None:
            offboard.destroy()  # ends the setpoint stream; no mode change, unlike Offboard.stop()

    # --- arming, takeoff, offboard, landing -----------------------------------------------------------------

    def arm(self) -> None:
        """Arm, retrying while PX4 refuses (e.g. no position estimate yet) until arm_timeout_s; then fail with
        what PX4 said about the last attempt. PX4 is first put in Hold when it is in a mode it refuses to arm in."""
        self._require_link()
        action_mod = self._api.action
        if self._state.mode in PX4_NOT_ARMABLE and not self.telemetry().flying:
            log.warning("px4: in %s, where PX4 refuses to arm; switching to Hold first", self._state.mode)
            self._asked_mode = PX4_ARMING_MODE
            attempt_t = time.monotonic()
            try:
                self._action.hold()
            except action_mod.ActionError as exc:
                raise self._refusal("Hold", exc.result.name, attempt_t) from exc
            if not self.wait_for_mode(PX4_ARMING_MODE, attempt_t, 2.5):
                raise VehicleError(f"px4: Hold accepted, but the mode stays {self._state.mode}")
        deadline = time.monotonic() + self.cfg.arm_timeout_s
        while True:  # asked even when the last heartbeat said armed: it may be a second old (1 Hz)
            attempt_t = time.monotonic()
            try:
                self._action.arm()
                with self._lock:
                    self._state.armed = True  # until telemetry says otherwise
                log.info("mavsdk: armed in %s", self._state.mode)
                return
            except action_mod.ActionError as exc:
                result = exc.result
            if time.monotonic() + 1.0 > deadline:
                raise self._refusal(f"to arm (for {self.cfg.arm_timeout_s:.0f} s, in {self._state.mode})",
                                    result.name, attempt_t)
            log.info("mavsdk: arming refused (%s: %s); retrying", result.name,
                     "; ".join(self.statustexts_since(attempt_t)) or "no reason given")
            time.sleep(1.0)

    def takeoff(self, height_m: float | None = None) -> None:
        """Take off to `height_m` above home (PX4's TAKEOFF mode), wait until PX4 says the takeoff is done, then
        engage OFFBOARD for velocity commands."""
        self._require_link()
        action_mod = self._api.action
        target_m = self.cfg.takeoff_height_m if height_m is None else height_m
        if self.telemetry().flying:
            self.engage()
            return
        self.wait_ready()  # a PX4 booting with tnr-air: no arming before its position estimate
        attempt_t = time.monotonic()
        try:
            self._action.set_takeoff_altitude(target_m)  # MIS_TAKEOFF_ALT
        except action_mod.ActionError as exc:
            raise self._refusal(f"takeoff altitude {target_m:.1f} m", exc.result.name, attempt_t) from exc
        self._note_ground()
        self.arm()
        attempt_t = time.monotonic()
        self._expect_modes("tnr-air's takeoff", "TAKEOFF", PX4_ARMING_MODE)
        try:
            self._action.takeoff()  # param7 NaN: MIS_TAKEOFF_ALT above where PX4 stands
        except action_mod.ActionError as exc:
            raise self._refusal("the takeoff", exc.result.name, attempt_t) from exc
        self._took_off = True
        wait_for_takeoff(self, target_m, self.cfg.takeoff_timeout_s)
        self._takeoff_height_m = target_m
        self.engage()
        if self.cfg.hold_height:
            self._climb_to_takeoff_height(target_m)  # PX4 ended its takeoff short of the height

    def engage(self) -> None:
        """Take command: a zero setpoint first (MAVSDK streams it), then OFFBOARD, confirmed by PX4's heartbeat.
        Clears a pilot override and a hand-back, so call it only when the pilot hands control back."""
        self._require_link()
        offboard_mod = self._api.offboard
        self._override = False
        self._override_reason = ""
        self._start_height_hold()
        self._keepalive.restart()
        with self._keepalive.lock:
            if self._offboard is None:
                self._offboard = offboard_mod.Offboard(self._system)
        self._set_setpoint(VelocityCommand.zero())
        with self._keepalive.holding():
            self._start_offboard(offboard_mod)
        self._engaged = True

    def _start_offboard(self, offboard_mod) -> None:
        time.sleep(PRE_STREAM_S)  # PX4 enters OFFBOARD only with a live setpoint stream
        start = time.monotonic()
        deadline = start + self.cfg.ack_timeout_s
        self._asked_mode = "OFFBOARD"
        while True:
            attempt_t = time.monotonic()
            try:
                self._offboard.start()
                break
            except offboard_mod.OffboardError as exc:
                result = exc.result
            if time.monotonic() + 0.5 > deadline:
                self._drop_offboard()
                raise self._refusal("OFFBOARD", result.name, attempt_t)
            time.sleep(0.5)
        if not self.wait_for_mode("OFFBOARD", attempt_t, 2.5):
            self._drop_offboard()
            raise VehicleError(f"px4: OFFBOARD accepted, but the mode stays {self._state.mode}")

    def await_pilot_start(self, channel=None, high_us: int = 1700, take_command: bool = True,
                          say_every_s: float = 5.0) -> str:
        """Refused: PX4 lets a pilot select OFFBOARD only while setpoints already stream, and MAVSDK streams them
        only once it has switched to OFFBOARD itself; nor does it pass RC channels on."""
        raise VehicleError("mavsdk: a pilot cannot hand over to MAVSDK from the transmitter (MAVSDK streams "
                           "setpoints only after switching to OFFBOARD itself, and passes no RC channels on): use "
                           "--vehicle mavlink for --start-on-switch")

    def hand_back(self, reason: str) -> None:
        """Stop commanding for good: MAVSDK's setpoint stream ends and PX4's offboard-loss failsafe acts."""
        self._keepalive.mark_handed_back(reason)
        self._hand_back(reason)

    def _hand_back(self, reason: str) -> None:
        was_engaged = self._engaged
        self._stop_commanding()
        if was_engaged:
            log.error("px4: handed back (%s): setpoints stopped; PX4's offboard-loss failsafe acts", reason)

    def land(self) -> None:
        if self._leave_to_others("landing"):
            return
        action_mod = self._api.action
        attempt_t = time.monotonic()
        was_engaged, self._engaged = self._engaged, False  # the mode change to LAND is ours, not the pilot's
        self._asked_mode = "LAND"
        # landed, PX4 goes to Hold when it disarms, or back to the mode it was in (SITL)
        self._expect_modes("tnr-air's landing", "LAND", PX4_ARMING_MODE, self._state.mode)
        self._keepalive.command(VelocityCommand.zero(), send_now=True)
        try:
            self._action.land()
        except action_mod.ActionError as exc:
            self._engaged = was_engaged  # still in command: keep hovering
            raise self._refusal("to land", exc.result.name, attempt_t) from exc
        self._drop_offboard()
        self._took_off = False
        if not wait_until(lambda: not self.telemetry().flying, self.cfg.takeoff_timeout_s):
            raise VehicleError(f"px4: still flying {self.cfg.takeoff_timeout_s:.0f} s after LAND")

    def emergency_stop(self) -> None:
        """Motors off now, even in flight: the vehicle falls."""
        self._stop_commanding()
        attempt_t = time.monotonic()
        try:
            self._action.kill()
        except self._api.action.ActionError as exc:
            raise self._refusal("to kill the motors", exc.result.name, attempt_t) from exc

    def read_params(self, names, timeout_s: float = 2.0) -> dict[str, Optional[float]]:
        out: dict[str, Optional[float]] = {}
        for name in names:
            out[name] = None
            for getter in (self._param.get_param_int, self._param.get_param_float):
                try:
                    out[name] = float(getter(name))
                    break
                except Exception:  # ParamError: no such parameter, or of the other type
                    continue
        return out

    # --- velocity -------------------------------------------------------------------------------------------

    def send_velocity(self, cmd: VelocityCommand) -> None:
        self._check_can_command()
        try:
            self._keepalive.command(cmd, send_now=True)
        except HandedBack as exc:
            raise VehicleError(f"px4: the vehicle was handed back ({exc}); not commanding") from None

    def hover(self) -> None:
        if self.commanding:
            self._keepalive.command(VelocityCommand.zero(), send_now=True)

    # --- readings -------------------------------------------------------------------------------------------

    @property
    def commanding(self) -> bool:
        """True while MAVSDK streams our setpoints."""
        return self._offboard is not None and self._link_ok and not self._override and not self.handed_back

    def info(self) -> dict:
        return {**super().info(), "system": self._system.get_system_id() if self._system is not None else None}
