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
our body FRD, the yaw rate converted from rad/s). MAVSDK re-sends the current setpoint at 20 Hz by itself;
PX4 enters OFFBOARD only while setpoints already stream, so engage() sets a zero setpoint first, lets it
stream, then starts offboard.

Safety, as the MAVLink backend:
- a watchdog thread sets zero velocity when the caller has not sent a command for `command_timeout_s`
  (tnr-air hung; MAVSDK would otherwise repeat the last setpoint for ever);
- a flight mode leaving OFFBOARD (the pilot's switch, or a failsafe) stops commanding at once and sets
  `telemetry().pilot_override`; the backend never takes control back by itself, land() and hover() do nothing;
- no telemetry for `link_timeout_s` (or MAVSDK's own heartbeat timeout): it stops commanding.
Stopping means dropping MAVSDK's Offboard plugin, which ends its setpoint stream without a mode change
(Offboard.stop() would switch PX4 to Hold, over the pilot's choice).

MAVSDK's own log (one per process) goes to the `tnr_air.vehicles.mavsdk_backend.mavsdk` logger, not stderr.

Signing is not offered by MAVSDK's connection URLs: use the MAVLink backend for a signed link. ArduPilot is
refused: this backend's override detection is PX4's OFFBOARD; the MAVLink backend flies ArduPilot.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

from tnr_air.config import MavlinkConfig
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError, wait_for_climb, wait_until

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger(__name__ + ".mavsdk")

# after offboard starts, a flight mode report still showing the old mode within this time was sent before the
# switch, not a pilot override; PX4's next heartbeat (1 Hz) decides
STALE_MODE_S = 1.2
PRE_STREAM_S = 0.5  # zero setpoints streamed before the switch to OFFBOARD
WATCHDOG_PERIOD_S = 0.05
STATUSTEXT_WARNING_TYPES = ("WARNING", "ERROR", "CRITICAL", "ALERT", "EMERGENCY")
IN_AIR_STATES = ("IN_AIR", "TAKING_OFF", "LANDING")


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
    telemetry: object


def _import_mavsdk() -> _Api:
    try:
        import mavsdk
        from mavsdk.plugins.action import action
        from mavsdk.plugins.info import info
        from mavsdk.plugins.offboard import offboard
        from mavsdk.plugins.telemetry import telemetry
    except ImportError as exc:
        raise VehicleError(f"mavsdk backend: the MAVSDK binding is not installed ({exc}); "
                           f"pip install 'mavsdk>=4.1,<5'") from exc
    if not hasattr(mavsdk, "Configuration"):  # the gRPC MAVSDK-Python (mavsdk < 4) has another API
        raise VehicleError(f"mavsdk backend: needs mavsdk >= 4 (the native binding), found "
                           f"{getattr(mavsdk, '__version__', 'an older version')}")
    return _Api(mavsdk, action, info, offboard, telemetry)


def _route_mavsdk_log(mavsdk) -> None:
    """Send MAVSDK's log to Python logging (its default prints to stderr); the same handler each time."""
    levels = {"DEBUG": logging.DEBUG, "INFO": logging.INFO, "WARN": logging.WARNING, "ERROR": logging.ERROR}

    def handler(level, message: str, _file, _line) -> bool:
        mavsdk_log.log(levels.get(level.name, logging.INFO), "%s", message)
        return True  # handled: MAVSDK does not print it

    mavsdk.log_subscribe(handler)


@dataclass
class _State:
    """What MAVSDK's callbacks report; guarded by MavsdkVehicle._lock."""

    mode: str = ""
    armed: bool = False
    in_air: bool = False
    landed_state: str = ""
    battery_pct: Optional[float] = None
    position_ned: Optional[tuple[float, float, float]] = None
    velocity_ned: Optional[tuple[float, float, float]] = None
    position_t: float = 0.0
    attitude: Optional[tuple[float, float, float]] = None  # roll, pitch, yaw (rad)
    attitude_t: float = 0.0
    rx_t: float = 0.0  # the last report of any kind: the link is alive
    connected: bool = True  # MAVSDK's own heartbeat watch
    statustexts: deque = field(default_factory=lambda: deque(maxlen=50))  # (monotonic time, type name, text)


class MavsdkVehicle(Vehicle):
    name = "mavsdk"

    def __init__(self, config: MavlinkConfig | None = None,
                 frame_source: Optional[Callable[[object], object]] = None):
        """`frame_source(pose) -> RGB` renders the camera for `camera: sim` (default: the simulator's world)."""
        self.cfg = config or MavlinkConfig()
        self._frame_source = frame_source
        self._api: Optional[_Api] = None
        self._mavsdk = None
        self._system = None
        self._action = None
        self._telemetry = None
        self._info = None
        self._offboard = None  # exists only while we command: dropping it ends MAVSDK's setpoint stream
        self._camera = None
        self._lock = threading.Lock()
        self._offboard_lock = threading.RLock()  # the Offboard plugin and the setpoint's age change together
        self._stop = threading.Event()
        self._watchdog: Optional[threading.Thread] = None
        self._state = _State()
        self._firmware = ""
        self._setpoint_t = 0.0
        self._setpoint_zeroed = False
        self._engaged = False
        self._engaged_t = 0.0
        self._mode_before_engage = ""
        self._override = False
        self._override_reason = ""
        self._link_ok = False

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
            self._action = api.action.Action(self._system)
            self._telemetry = api.telemetry.Telemetry(self._system)
            self._info = api.info.Info(self._system)
            self._subscribe()
            self._seed_state()
            self._request_rates()
            self._read_version()
            self._link_ok = True
            self._stop.clear()
            self._watchdog = threading.Thread(target=self._watchdog_loop, name="mavsdk-watchdog", daemon=True)
            self._watchdog.start()
            self._start_camera()
        except Exception:
            self.close()
            raise
        log.info("mavsdk: PX4 %s on %s (system %d), mode %s", self._firmware, url, self._system.get_system_id(),
                 self._state.mode)

    def _subscribe(self) -> None:
        tel = self._telemetry
        tel.subscribe_flight_mode(lambda mode, _: self._on_mode(mode.name))
        tel.subscribe_armed(lambda armed, _: self._update(armed=bool(armed)))
        tel.subscribe_in_air(lambda in_air, _: self._update(in_air=bool(in_air)))
        tel.subscribe_landed_state(lambda state, _: self._update(landed_state=state.name))
        tel.subscribe_battery(lambda b, _: self._on_battery(b.remaining_percent))
        tel.subscribe_position_velocity_ned(lambda pv, _: self._on_position(pv))
        tel.subscribe_attitude_euler(lambda a, _: self._on_attitude(a))
        tel.subscribe_status_text(lambda s, _: self._on_statustext(s.type.name, s.text))
        self._system.subscribe_is_connected(lambda connected, _: self._update(connected=bool(connected)))

    def _seed_state(self) -> None:
        """What MAVSDK knows already (the subscriptions report only what comes next); the mode at the latest
        with PX4's next heartbeat."""
        tel = self._telemetry
        with self._lock:
            if not self._state.mode or self._state.mode == "UNKNOWN":
                self._state.mode = tel.flight_mode().name
            self._state.armed = bool(tel.armed())
        if not wait_until(lambda: self._state.mode not in ("", "UNKNOWN"), 1.5):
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
            self._firmware = f"{v.flight_sw_major}.{v.flight_sw_minor}.{v.flight_sw_patch}"
        except self._api.info.InfoError as exc:
            log.warning("mavsdk: firmware version unknown: %s", exc)

    def _start_camera(self) -> None:
        from tnr_air.vehicles.camera import start_camera

        self._camera = start_camera(self.cfg.camera, self._frame_source, self._pose_for_camera)

    def close(self) -> None:
        self._engaged = False
        self._stop.set()
        if self._watchdog is not None and self._watchdog is not threading.current_thread():
            self._watchdog.join(timeout=2.0)
        self._watchdog = None
        self._drop_offboard()
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()  # its systems, plugins and subscriptions go with it
            self._mavsdk = None
        self._system = self._action = self._telemetry = self._info = None
        self._link_ok = False

    # --- callbacks (MAVSDK's thread: record only, never call back into MAVSDK) -------------------------------

    def _update(self, **values) -> None:
        with self._lock:
            for name, value in values.items():
                setattr(self._state, name, value)
            self._state.rx_t = time.monotonic()

    def _on_mode(self, mode: str) -> None:
        self._update(mode=mode)

    def _on_battery(self, remaining_pct: float) -> None:
        if math.isfinite(remaining_pct) and remaining_pct >= 0:
            self._update(battery_pct=float(remaining_pct))

    def _on_position(self, pv) -> None:
        p, v = pv.position, pv.velocity
        self._update(position_ned=(p.north_m, p.east_m, p.down_m), velocity_ned=(v.north_m_s, v.east_m_s, v.down_m_s),
                     position_t=time.monotonic())

    def _on_attitude(self, a) -> None:
        self._update(attitude=(math.radians(a.roll_deg), math.radians(a.pitch_deg), math.radians(a.yaw_deg)),
                     attitude_t=time.monotonic())

    def _on_statustext(self, kind: str, text: str) -> None:
        with self._lock:
            self._state.statustexts.append((time.monotonic(), kind, text))
        log.log(logging.WARNING if kind in STATUSTEXT_WARNING_TYPES else logging.INFO, "autopilot: %s", text)

    # --- watchdog -------------------------------------------------------------------------------------------

    def _watchdog_loop(self) -> None:
        while not self._stop.wait(WATCHDOG_PERIOD_S):
            try:
                self._check_link()
                self._check_mode()
                self._check_command_age()
            except Exception:  # the watchdog must keep watching
                log.exception("mavsdk: watchdog step failed")

    def _check_link(self) -> None:
        with self._lock:
            rx_t, connected = self._state.rx_t, self._state.connected
        silent_s = time.monotonic() - rx_t
        if self._link_ok and (not connected or silent_s > self.cfg.link_timeout_s):
            self._link_ok = False
            was_commanding = self._engaged
            self._stop_commanding()
            log.error("mavsdk: link lost (%s); %s",
                      "MAVSDK: heartbeats timed out" if not connected else f"nothing for {silent_s:.1f} s",
                      "stopped commanding, the autopilot's failsafe is in charge" if was_commanding else "")
        elif not self._link_ok and connected and silent_s < 1.0 and self._system is not None:
            log.warning("mavsdk: link back; not commanding until engage()")
            self._link_ok = True

    def _check_mode(self) -> None:
        if not self._engaged:
            return
        mode = self._state.mode
        stale = mode == self._mode_before_engage and time.monotonic() - self._engaged_t < STALE_MODE_S
        if mode != "OFFBOARD" and not stale:
            self._override = True
            self._override_reason = f"mode changed OFFBOARD -> {mode}"
            self._stop_commanding()
            log.warning("mavsdk: pilot override: %s; stopped commanding", self._override_reason)

    def _check_command_age(self) -> None:
        with self._offboard_lock:  # a command arriving meanwhile must not be overwritten with zero
            if self._engaged and not self._setpoint_zeroed and \
                    time.monotonic() - self._setpoint_t > self.cfg.command_timeout_s:
                self._set_setpoint(VelocityCommand.zero())
                self._setpoint_zeroed = True

    # --- commanding -----------------------------------------------------------------------------------------

    def _set_setpoint(self, cmd: VelocityCommand) -> None:
        """Hand the setpoint to MAVSDK, which repeats it at 20 Hz."""
        offboard_mod = self._api.offboard
        # body FRD in, body FRD out; MAVSDK takes the yaw speed in deg/s, clockwise-positive like ours
        setpoint = offboard_mod.VelocityBodyYawspeed(cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s,
                                                     math.degrees(cmd.yaw_rate_rad_s))
        with self._offboard_lock:
            if self._offboard is None:
                return
            try:
                self._offboard.set_velocity_body(setpoint)
            except offboard_mod.OffboardError as exc:
                raise VehicleError(f"px4: setpoint not taken: {exc.result.name}") from exc

    def _stop_commanding(self) -> None:
        self._engaged = False
        self._drop_offboard()

    def _drop_offboard(self) -> None:
        with self._offboard_lock:
            offboard, self._offboard = self._offboard, None
        if offboard is not None:
            offboard.destroy()  # ends the setpoint stream; no mode change, unlike Offboard.stop()

    # --- arming, takeoff, offboard, landing -----------------------------------------------------------------

    def arm(self) -> None:
        """Arm, retrying while PX4 refuses (e.g. no position estimate yet) until arm_timeout_s; then fail with
        PX4's own words."""
        self._require_link()
        action_mod = self._api.action
        start = time.monotonic()
        deadline = start + self.cfg.arm_timeout_s
        while True:
            if self._state.armed:
                return
            attempt_t = time.monotonic()
            try:
                self._action.arm()
                self._update(armed=True)  # until telemetry says otherwise
                log.info("mavsdk: armed")
                return
            except action_mod.ActionError as exc:
                result = exc.result
            if time.monotonic() + 1.0 > deadline:
                raise self._refusal(f"to arm (for {self.cfg.arm_timeout_s:.0f} s)", result.name, start)
            log.info("mavsdk: arming refused (%s: %s); retrying", result.name,
                     "; ".join(self._texts_since(attempt_t)) or "no reason given")
            time.sleep(1.0)

    def takeoff(self, height_m: float | None = None) -> None:
        """Take off to `height_m` above home (PX4's AUTO.TAKEOFF), then engage OFFBOARD for velocity commands."""
        self._require_link()
        action_mod = self._api.action
        target_m = self.cfg.takeoff_height_m if height_m is None else height_m
        if self.telemetry().flying:
            self.engage()
            return
        start = time.monotonic()
        try:
            self._action.set_takeoff_altitude(target_m)  # MIS_TAKEOFF_ALT
        except action_mod.ActionError as exc:
            raise self._refusal(f"takeoff altitude {target_m:.1f} m", exc.result.name, start) from exc
        self.arm()
        try:
            self._action.takeoff()
        except action_mod.ActionError as exc:
            raise self._refusal("takeoff", exc.result.name, start) from exc
        wait_for_climb(self, target_m, self.cfg.takeoff_timeout_s, "px4")
        self.engage()

    def engage(self) -> None:
        """Take command: a zero setpoint first (MAVSDK streams it), then OFFBOARD. Clears a pilot override, so
        call it only when the pilot hands control back."""
        self._require_link()
        offboard_mod = self._api.offboard
        self._override = False
        self._override_reason = ""
        with self._offboard_lock:
            if self._offboard is None:
                self._offboard = offboard_mod.Offboard(self._system)
        self._setpoint_t, self._setpoint_zeroed = time.monotonic(), True
        self._set_setpoint(VelocityCommand.zero())
        time.sleep(PRE_STREAM_S)  # PX4 enters OFFBOARD only with a live setpoint stream
        start = time.monotonic()
        deadline = start + self.cfg.ack_timeout_s
        self._mode_before_engage = self._state.mode
        while True:
            try:
                self._offboard.start()
                break
            except offboard_mod.OffboardError as exc:
                result = exc.result
            if time.monotonic() + 0.5 > deadline:
                self._drop_offboard()
                raise self._refusal("OFFBOARD", result.name, start)
            time.sleep(0.5)
        with self._lock:
            self._state.mode = "OFFBOARD"  # PX4 acknowledged the switch; until its next heartbeat says otherwise
        self._engaged_t = time.monotonic()
        self._engaged = True

    def land(self) -> None:
        if self._override:
            log.warning("mavsdk: not landing: the pilot has control (%s)", self._override_reason)
            return
        if not self._link_ok:
            log.error("mavsdk: not landing: link lost; the autopilot's failsafe is in charge")
            return
        action_mod = self._api.action
        start = time.monotonic()
        was_engaged, self._engaged = self._engaged, False  # the mode change to LAND is ours, not the pilot's
        self._set_setpoint(VelocityCommand.zero())
        try:
            self._action.land()
        except action_mod.ActionError as exc:
            self._engaged = was_engaged  # still in command: keep hovering
            raise self._refusal("to land", exc.result.name, start) from exc
        self._drop_offboard()
        if not wait_until(lambda: not self.telemetry().flying, self.cfg.takeoff_timeout_s):
            raise VehicleError(f"px4: still flying {self.cfg.takeoff_timeout_s:.0f} s after LAND")

    def emergency_stop(self) -> None:
        """Motors off now, even in flight: the vehicle falls."""
        self._stop_commanding()
        try:
            self._action.kill()
        except self._api.action.ActionError as exc:
            raise self._refusal("to kill the motors", exc.result.name, time.monotonic() - 1.0) from exc

    # --- velocity -------------------------------------------------------------------------------------------

    def send_velocity(self, cmd: VelocityCommand) -> None:
        if self._override:
            raise VehicleError(f"px4: pilot override ({self._override_reason}); not commanding")
        self._require_link()
        if not self._engaged:
            raise VehicleError("px4: not in OFFBOARD under our command; take off or engage() first")
        with self._offboard_lock:
            self._setpoint_t, self._setpoint_zeroed = time.monotonic(), False
            self._set_setpoint(cmd)

    def hover(self) -> None:
        if self._engaged and self._link_ok and not self._override:
            with self._offboard_lock:
                self._setpoint_t, self._setpoint_zeroed = time.monotonic(), True
                self._set_setpoint(VelocityCommand.zero())

    # --- helpers --------------------------------------------------------------------------------------------

    def _require_link(self) -> None:
        if self._system is None:
            raise VehicleError("mavsdk: not connected")
        if not self._link_ok:
            raise VehicleError(f"px4: link lost (nothing for {self.cfg.link_timeout_s:.1f} s)")

    def _texts_since(self, t: float) -> list[str]:
        with self._lock:
            return [text for (st, kind, text) in self._state.statustexts
                    if st >= t and kind in STATUSTEXT_WARNING_TYPES]

    def _refusal(self, what: str, result: str, since_t: float) -> VehicleError:
        time.sleep(0.05)  # the STATUSTEXT explaining a refusal may trail the COMMAND_ACK
        texts = self._texts_since(since_t)
        words = "; ".join(dict.fromkeys(texts)) if texts else "no STATUSTEXT"
        return VehicleError(f"px4 refused {what}: {result}: {words}")

    # --- readings -------------------------------------------------------------------------------------------

    @property
    def commanding(self) -> bool:
        """True while MAVSDK streams our setpoints."""
        return self._offboard is not None and self._link_ok and not self._override

    def info(self) -> dict:
        with self._lock:
            s = self._state
            return {"autopilot": "px4", "firmware": self._firmware,
                    "system": self._system.get_system_id() if self._system is not None else None,
                    "mode": s.mode, "armed": s.armed, "battery_pct": s.battery_pct,
                    "position_estimate": self.position_estimate_ok()}

    def position_estimate_ok(self) -> bool:
        """PX4 publishes LOCAL_POSITION_NED only with a valid local position."""
        return self._state.position_t > 0 and time.monotonic() - self._state.position_t < 2.0

    def _pose_for_camera(self):
        return self.telemetry().pose()

    def latest_frame(self) -> Optional[Frame]:
        return self._camera.latest() if self._camera is not None else None

    def camera_fps(self) -> Optional[float]:
        return getattr(self._camera, "fps", None) if self._camera is not None else None

    def telemetry(self) -> Telemetry:
        with self._lock:
            s = self._state
            altitude = -s.position_ned[2] if s.position_ned is not None else None
            flying = s.landed_state in IN_AIR_STATES if s.landed_state not in ("", "UNKNOWN") else s.in_air
            roll, pitch, yaw = s.attitude if s.attitude is not None else (None, None, None)
            return Telemetry(stamp=max(s.position_t, s.attitude_t) or s.rx_t, battery_pct=s.battery_pct,
                             altitude_m=altitude, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
                             velocity_ned_m_s=s.velocity_ned, position_ned_m=s.position_ned, armed=s.armed,
                             flying=flying, link_ok=self._link_ok, pilot_override=self._override, mode=s.mode,
                             extra={"autopilot": "px4", "landed_state": s.landed_state or None,
                                    "override_reason": self._override_reason or None,
                                    "commanding": self.commanding})
