"""What the two autopilot backends (MAVLink through pymavlink, PX4 through MAVSDK) share.

- `AutopilotState`: what the backend's receiver has learnt of the autopilot (mode, arming, position, attitude,
  battery, landed state, STATUSTEXTs, parameters, message arrival times), guarded by the backend's lock.
- `AutopilotVehicle`: the Vehicle built on it: telemetry, the preflight report's readings (message rates,
  failsafe parameters), the camera, refusals in the autopilot's own words, a mode change told in plain words,
  the pilot override, the hand-back, and the keep-alive with its dead-man (tnr_air/vehicles/keepalive.py).
- Heights are measured from where the vehicle last stood on the ground (where it took off), not from the
  estimator's origin: PX4's local altitude read -0.24 m on the ground. A vehicle met in the air measures from home
  (GLOBAL_POSITION_INT's relative altitude) where the backend has it.
- The height held while commanding: `_height_setpoint` is the height tnr-air asks for, moved only by the commanded
  climb rate (so the safety layer's altitude band, which clamps that rate, stays in charge); each backend makes the
  autopilot hold it (PX4 through pymavlink: a position z in the setpoint; through MAVSDK: a climb correction on
  the velocity setpoint; ArduCopter's GUIDED holds its height under velocity setpoints by itself).
- `wait_for_takeoff`: a takeoff is done when the autopilot says so (PX4: its takeoff mode ended in Hold with the
  vehicle in the air, at whatever height: PX4 ends it NAV_MC_ALT_RAD short, and the backend climbs the rest in
  OFFBOARD; ArduPilot: near the target and no longer climbing).

Both backends name modes as pymavlink does, for PX4 (POSCTL, OFFBOARD, LOITER = Hold, TAKEOFF, LAND, RTL,
MISSION...) and for ArduPilot (STABILIZE, GUIDED, LAND...), and landed states as MAVLink does without its prefix
(ON_GROUND, TAKEOFF, IN_AIR, LANDING).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterator, Optional

from tnr_air.progress import WaitLine
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError, wait_until
from tnr_air.vehicles.keepalive import KeepAlive

log = logging.getLogger(__name__)

IN_AIR_STATES = ("IN_AIR", "TAKEOFF", "LANDING")
SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING: this and the more severe (lower) levels explain refusals
COMMAND_MODE = {"ardupilot": "GUIDED", "px4": "OFFBOARD"}
# PX4 refuses to arm in these modes (OFFBOARD without a setpoint stream, and the automatic modes that end a
# flight); it arms in Hold
PX4_NOT_ARMABLE = ("OFFBOARD", "RTL", "LAND", "UNKNOWN")
PX4_ARMING_MODE = "LOITER"  # Hold
HEIGHT_LEAD_M = 1.0  # the height setpoint stays within this of the vehicle's height (no wind-up when it lags)
HEIGHT_REACHED_M = 0.15  # a climb to the height asked for is done within this, still for HEIGHT_SETTLED_S
HEIGHT_SETTLED_S = 0.5
# MAVSDK's velocity setpoints: the climb correction towards the height held (PI; PX4's own MPC_Z_P is 1/s)
HEIGHT_P_PER_S, HEIGHT_I_PER_S2, HEIGHT_I_MAX_M_S, HEIGHT_I_BAND_M = 1.5, 0.6, 0.3, 0.2
# the autopilots' own answer to a lost companion, read by `tnr-air vehicle check`
FAILSAFE_PARAMS = {"px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT"),
                   "ardupilot": ("GUID_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "SYSID_MYGCS", "MAV_GCS_SYSID")}


@dataclass
class AutopilotState:
    """What the receiver has learnt of the autopilot; guarded by AutopilotVehicle._lock."""

    mode: str = ""
    mode_t: float = 0.0  # when the autopilot last reported `mode` (its heartbeat)
    armed: bool = False
    landed_state: str = ""  # ON_GROUND, TAKEOFF, IN_AIR, LANDING; "" while unknown
    battery_pct: Optional[float] = None
    position_ned: Optional[tuple[float, float, float]] = None
    velocity_ned: Optional[tuple[float, float, float]] = None
    position_t: float = 0.0
    attitude: Optional[tuple[float, float, float]] = None  # roll, pitch, yaw (rad)
    attitude_t: float = 0.0
    relative_alt_m: Optional[float] = None
    rx_t: float = 0.0  # anything from the autopilot: the link is alive
    firmware: str = ""
    params: dict = field(default_factory=dict)
    statustexts: deque = field(default_factory=lambda: deque(maxlen=100))  # (monotonic time, severity, text)
    arrivals: dict = field(default_factory=dict)  # message name -> deque of monotonic arrival times
    rc_channels: Optional[tuple[int, ...]] = None  # RC_CHANNELS: PWM (us) of channels 1..18
    ground_z: Optional[float] = None  # local z where the vehicle last stood on the ground: heights start there
    bad_data: int = 0
    messages: int = 0

    def position_arrived(self, position_ned: tuple[float, float, float], velocity_ned: tuple[float, float, float],
                         now: float) -> None:
        """A local position: disarmed, the vehicle stands on the ground, where heights start."""
        self.position_ned, self.velocity_ned, self.position_t = position_ned, velocity_ned, now
        if not self.armed:
            self.ground_z = position_ned[2]

    def arrived(self, name: str, now: float) -> None:
        self.arrivals.setdefault(name, deque(maxlen=64)).append(now)
        self.messages += 1
        self.rx_t = now


class AutopilotVehicle(Vehicle):
    """The shared half of the MAVLink and MAVSDK backends. A subclass receives (filling `_state` under `_lock`,
    and calling `_mode_reported` for each mode report), sends, and implements the abstract actions."""

    flavour: str = ""  # "px4" or "ardupilot" once connected

    def __init__(self, cfg, frame_source: Optional[Callable[[object], object]] = None):
        self.cfg = cfg
        self._frame_source = frame_source
        self._camera = None
        self.video_error = ""  # why there is no camera ('' while there is one, or none was asked for)
        self._lock = threading.Lock()
        self._state = AutopilotState()
        self._link_ok = False
        self._engaged = False  # in GUIDED/OFFBOARD under our command
        self._override = False
        self._override_reason = ""
        self._asked_mode = ""  # the mode tnr-air asked for last, to tell its own changes from others'
        self._keepalive: Optional[KeepAlive] = None
        self._took_off = False  # tnr-air took off (and has not landed since)
        self._follow_modes: tuple[str, ...] = ()  # modes that follow from what tnr-air sent (takeoff, landing)
        self._follow_why = ""
        self._height_target_m: Optional[float] = None  # the height held while commanding (above the ground)
        self._height_t = 0.0
        self._height_i = 0.0  # the integral of the climb correction (MAVSDK)
        self._takeoff_height_m: Optional[float] = None  # the height engage() climbs to after a takeoff
        self._height_suspended = False  # inside velocity_only()

    # --- modes ----------------------------------------------------------------------------------------------

    @property
    def command_mode(self) -> str:
        return COMMAND_MODE.get(self.flavour, "")

    def _mode_reported(self, mode: str, now: float) -> None:
        """A mode report from the autopilot (HEARTBEAT or MAVSDK's flight mode): the only source of the mode.
        A change nobody at tnr-air asked for is told in plain words; one away from GUIDED/OFFBOARD while
        commanding is the pilot's (or a failsafe's) and stops commanding at once."""
        with self._lock:
            old, self._state.mode, self._state.mode_t = self._state.mode, mode, now
        if not old or old == mode:
            return
        if self._engaged and mode != self.command_mode:
            self._take_override(f"mode changed {old} -> {mode}")
        elif mode == self._asked_mode or mode in self._follow_modes:
            why = "asked by tnr-air" if mode == self._asked_mode else self._follow_why
            log.info("%s: mode %s -> %s (%s)", self.flavour, old, mode, why)
        elif old in (self._asked_mode, *self._follow_modes):  # it left the mode tnr-air asked for
            log.warning("%s: the mode changed %s -> %s, not by tnr-air (the pilot's mode switch, or the "
                        "autopilot itself)", self.flavour, old, mode)
        else:
            log.info("%s: mode %s -> %s", self.flavour, old, mode)

    def _expect_modes(self, why: str, *modes: str) -> None:
        """The modes a command tnr-air sends leads to (PX4's takeoff: TAKEOFF, then Hold at its end): no pilot's."""
        self._follow_modes, self._follow_why = modes, why

    def _take_override(self, reason: str) -> None:
        self._override = True
        self._override_reason = reason
        self._stop_commanding()
        log.warning("%s: pilot override: %s; tnr-air stopped commanding and leaves the vehicle to the pilot or "
                    "the autopilot", self.flavour, reason)

    def wait_for_mode(self, mode: str, since_t: float, timeout_s: float) -> bool:
        """Whether the autopilot reported `mode` after `since_t` within `timeout_s` (heartbeats come at 1 Hz)."""
        return wait_until(lambda: self._state.mode == mode and self._state.mode_t >= since_t, timeout_s)

    # --- the pilot starts tnr-air from the transmitter ------------------------------------------------------

    def rc_channel_us(self, channel: int) -> Optional[int]:
        """The PWM (us) of RC channel `channel` (1..18) as the autopilot last reported it; None if never."""
        rc = self._state.rc_channels
        return rc[channel - 1] if rc is not None and 1 <= channel <= len(rc) and rc[channel - 1] not in (0, 65535) \
            else None

    def await_pilot_start(self, channel: Optional[int] = None, high_us: int = 1700, take_command: bool = True,
                          say_every_s: float = 5.0) -> str:
        """Wait, commanding nothing, until the pilot hands over in the air: the vehicle armed and flying, and
        the pilot selects GUIDED/OFFBOARD (with `take_command`) or raises RC `channel` above `high_us`. With
        `take_command` tnr-air then takes command (a raised channel: tnr-air switches the mode itself).
        Returns how it started. PX4 enters OFFBOARD only while setpoints stream, so zero setpoints stream
        meanwhile (PX4 ignores them in the pilot's modes); they stop with the process, as any others.

        Only a handover seen while waiting counts: the mode must be selected after another mode was seen, the
        channel raised after it was seen low. A tnr-air restarted mid-flight (a service after a crash, or after
        a flight that ended hovering) never takes command from a switch left where the last flight put it."""
        self._require_link()
        if channel is not None and self._state.rc_channels is None and \
                not wait_until(lambda: self._state.rc_channels is not None, 3.0):
            raise VehicleError(f"{self.flavour}: no RC_CHANNELS from the autopilot: start channel {channel} cannot "
                               f"be read")
        if take_command:
            self._offer_command()
        offered_t = time.monotonic()
        said_t = 0.0
        how = ""
        seen_low = seen_other_mode = False  # a handover is a change seen while waiting, not a switch left up
        while not how:
            if not self._link_ok:  # a gap in the link is no reason to give up waiting; the pilot has the vehicle
                time.sleep(0.1)
                continue
            if self._keepalive is not None:
                self._keepalive.command(VelocityCommand.zero())  # waiting is not hanging: the dead-man is fed
            t = self.telemetry()
            channel_us = self.rc_channel_us(channel) if channel is not None else None
            seen_low |= channel_us is not None and channel_us < high_us
            seen_other_mode |= bool(t.mode) and t.mode != self.command_mode and self._state.mode_t >= offered_t
            raised = seen_low and channel_us is not None and channel_us >= high_us
            selected = take_command and seen_other_mode and t.mode == self.command_mode
            if t.armed and t.flying and (raised or selected):
                how = f"RC channel {channel} raised" if raised else f"the pilot selected {self.command_mode}"
                break
            if time.monotonic() - said_t >= say_every_s:
                said_t = time.monotonic()
                switch = (f"raise RC channel {channel}" if channel is not None else "") + \
                    (f"{' or ' if channel is not None else ''}select {self.command_mode}" if take_command else "")
                left = []  # what was already where a handover puts it when the wait began
                if channel_us is not None and not seen_low:
                    left.append(f"RC channel {channel} is up")
                if take_command and not seen_other_mode and t.mode == self.command_mode:
                    left.append(f"the mode is {self.command_mode}")
                again = f" ({' and '.join(left)} already: switch away and back to hand over)" if left else ""
                log.info("%s: waiting for the pilot (%s, %s, mode %s): fly to the route's start, then %s%s",
                         self.flavour, "armed" if t.armed else "disarmed", "flying" if t.flying else "on the ground",
                         t.mode or "unknown", switch, again)
            time.sleep(0.1)
        log.warning("%s: %s: tnr-air %s", self.flavour, how, "takes command" if take_command else "starts")
        if take_command:
            if raised and self._state.mode != self.command_mode:
                self.engage()
            else:
                self._take_command()
        return how

    def _offer_command(self) -> None:
        """Before the pilot's handover: whatever lets the pilot select the command mode (PX4: a live stream)."""

    def _take_command(self) -> None:
        """The pilot selected the command mode: command from now on."""
        raise NotImplementedError

    def lands_on_exit(self) -> bool:
        """Only a vehicle that tnr-air flies: one the pilot flies (RC teaching, waiting for the switch, after an
        override) is never landed under the pilot."""
        return self.telemetry().flying and (self._engaged or self._took_off)

    # --- commanding -----------------------------------------------------------------------------------------

    def _stop_commanding(self) -> None:
        """Stop every setpoint at once (subclass: also its own stream)."""
        self._engaged = False

    @property
    def handed_back(self) -> str:
        return self._keepalive.handed_back if self._keepalive is not None else ""

    def _check_can_command(self) -> None:
        if self._override:
            raise VehicleError(f"{self.flavour}: pilot override ({self._override_reason}); not commanding")
        if self.handed_back:
            raise VehicleError(f"{self.flavour}: the vehicle was handed back ({self.handed_back}); not commanding")
        self._require_link()
        if not self._engaged:
            raise VehicleError(f"{self.flavour}: not in {self.command_mode} under our command; "
                               f"take off or engage() first")

    def _leave_to_others(self, action: str) -> bool:
        """True (and says why) when the pilot or the autopilot has the vehicle: land() and hover() then do
        nothing."""
        if self._override:
            log.warning("%s: not %s: the pilot has control (%s)", self.flavour, action, self._override_reason)
            return True
        if self.handed_back:
            log.warning("%s: not %s: the vehicle was handed back (%s)", self.flavour, action, self.handed_back)
            return True
        if not self._link_ok:
            log.error("%s: not %s: link lost; the autopilot's failsafe is in charge", self.flavour, action)
            return True
        return False

    def _require_link(self) -> None:
        if not self.flavour:
            raise VehicleError(f"{self.name}: not connected")
        if not self._link_ok:
            raise VehicleError(f"{self.flavour}: link lost (nothing from the autopilot for "
                               f"{self.cfg.link_timeout_s:.1f} s)")

    # --- refusals in the autopilot's words --------------------------------------------------------------------

    def statustexts_since(self, t: float, any_severity: bool = False) -> list[str]:
        """The autopilot's warnings and errors (with `any_severity`, all its texts) since monotonic time `t`,
        oldest first, each once."""
        with self._lock:
            texts = [text for (st, sev, text) in self._state.statustexts
                     if st >= t and (any_severity or sev <= SEVERITY_WARNING)]
        return list(dict.fromkeys(texts))

    def _refusal(self, what: str, result: str, attempt_t: float, hint: str = "") -> VehicleError:
        """A refusal quoting only what the autopilot said since this attempt was sent."""
        time.sleep(0.05)  # the STATUSTEXT explaining a refusal may trail the COMMAND_ACK
        texts = self.statustexts_since(attempt_t)
        words = "; ".join(texts) if texts else "it gave no reason"
        return VehicleError(f"{self.flavour or 'autopilot'} refused {what}: {result}: {words}"
                            + (f" ({hint})" if hint and not texts else ""))

    # --- readings -------------------------------------------------------------------------------------------

    def position_estimate_ok(self) -> bool:
        """Both autopilots publish a local position only while their estimator has one."""
        return self._state.position_t > 0 and time.monotonic() - self._state.position_t < 2.0

    def wait_ready(self) -> None:
        """A companion started with its vehicle: wait, commanding nothing (no mode change, no arming), until the
        autopilot has a position estimate, for at most `boot_timeout_s` from the call; say meanwhile what it waits
        for. Both autopilots refuse GUIDED/OFFBOARD (ArduCopter: armed, "requires position") and arming in them
        without one, and the rendered camera has no pose. After the limit: VehicleError, nothing flown."""
        if self.position_estimate_ok():
            return
        self._require_link()
        limit = self.cfg.boot_timeout_s
        start = time.monotonic()
        line = WaitLine(log)
        try:
            while not self.position_estimate_ok():
                waited = time.monotonic() - start
                if waited >= limit:
                    said = self.statustexts_since(start, any_severity=True)[-3:]
                    line.end(f"{self.flavour}: no position estimate within {limit:.0f} s", logging.ERROR)
                    raise VehicleError(f"{self.flavour}: no position estimate from the autopilot within {limit:.0f} "
                                       f"s (mavlink.boot_timeout_s); not flying"
                                       + (f" (it said: {'; '.join(said)})" if said else " (it said nothing)"))
                self._require_link()
                line.update(f"waiting for the autopilot's position estimate (EKF): {waited:.0f} s "
                            f"(at most {limit:.0f} s)")
                time.sleep(0.1)
        except KeyboardInterrupt:
            line.end(f"{self.flavour}: stopped while waiting for the position estimate; nothing was flown",
                     logging.WARNING)
            raise
        line.end(f"{self.flavour}: position estimate after {time.monotonic() - start:.1f} s")

    def message_rates(self, window_s: float = 5.0) -> dict[str, float]:
        """Measured arrival rate (Hz) of each message over the last `window_s`."""
        now = time.monotonic()
        with self._lock:
            rates = {}
            for name, times in self._state.arrivals.items():
                recent = [t for t in times if now - t <= window_s]
                rates[name] = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 and \
                    recent[-1] > recent[0] else 0.0
            return rates

    def read_params(self, names, timeout_s: float = 2.0) -> dict[str, Optional[float]]:
        """The autopilot's values of `names` (None for a parameter it does not have)."""
        raise NotImplementedError

    def info(self) -> dict:
        with self._lock:
            s = self._state
            return {"autopilot": self.flavour, "firmware": s.firmware, "mode": s.mode, "armed": s.armed,
                    "battery_pct": s.battery_pct, "position_estimate": self.position_estimate_ok(),
                    "messages": s.messages, "bad_data": s.bad_data}

    @property
    def commanding(self) -> bool:
        """True while setpoints flow from this backend."""
        return self._engaged and self._link_ok and not self._override and not self.handed_back

    def _ground_z(self) -> float:
        """The local z heights are measured from (under `_lock`): where the vehicle last stood disarmed; met armed,
        home (z + the relative altitude) where the backend has it; else the estimator's origin."""
        s = self._state
        if s.ground_z is None and s.position_ned is not None and s.relative_alt_m is not None:
            s.ground_z = s.position_ned[2] + s.relative_alt_m  # met armed: home
        return s.ground_z if s.ground_z is not None else 0.0

    def _altitude(self) -> Optional[float]:
        """The height above where the vehicle took off (under `_lock`)."""
        s = self._state
        return -(s.position_ned[2] - self._ground_z()) if s.position_ned is not None else s.relative_alt_m

    def telemetry(self) -> Telemetry:
        with self._lock:
            s = self._state
            altitude = self._altitude()
            if s.landed_state:
                flying = s.landed_state in IN_AIR_STATES
            else:
                flying = s.armed and (altitude or 0.0) > 0.3
            position = None if s.position_ned is None else \
                (s.position_ned[0], s.position_ned[1], s.position_ned[2] - self._ground_z())
            roll, pitch, yaw = s.attitude if s.attitude is not None else (None, None, None)
            return Telemetry(stamp=max(s.position_t, s.attitude_t) or s.rx_t, battery_pct=s.battery_pct,
                             altitude_m=altitude, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
                             velocity_ned_m_s=s.velocity_ned, position_ned_m=position, armed=s.armed,
                             flying=flying, link_ok=self._link_ok, pilot_override=self._override, mode=s.mode,
                             extra={"autopilot": self.flavour, "landed_state": s.landed_state or None,
                                    "override_reason": self._override_reason or None,
                                    "handed_back": self.handed_back or None, "commanding": self.commanding})

    # --- the height held ------------------------------------------------------------------------------------

    @contextlib.contextmanager
    def velocity_only(self) -> Iterator[None]:
        """Velocity setpoints without the height held (the flight check measures the vehicle's own response to a
        climb rate, which dead reckoning models); the height held afterwards is where the vehicle is then."""
        self._height_suspended = True
        try:
            yield
        finally:
            self._height_suspended = False
            with self._lock:
                self._height_target_m = self._altitude() if self._height_target_m is not None else None
                self._height_t, self._height_i = time.monotonic(), 0.0

    def _note_ground(self) -> None:
        """Before arming for a takeoff: a position on the ground to measure heights from (the first one may still be
        on its way right after connecting; without one within 2 s, heights start at the estimator's origin)."""
        wait_until(lambda: self._state.ground_z is not None, 2.0)

    def _start_height_hold(self) -> None:
        """Commanding begins: hold the height a takeoff asked for, else the height the vehicle is at."""
        with self._lock:
            pending, self._takeoff_height_m = self._takeoff_height_m, None
            self._height_target_m = pending if pending is not None else self._altitude()
            self._height_t, self._height_i = time.monotonic(), 0.0

    def _height_setpoint(self, cmd: VelocityCommand, now: float) -> Optional[float]:
        """The height to hold with `cmd` (m above the ground), moved by its climb rate since the last setpoint and
        kept within HEIGHT_LEAD_M of the vehicle; None while there is none (not commanding, no height yet)."""
        with self._lock:
            target, last_t, self._height_t = self._height_target_m, self._height_t, now
            altitude = self._altitude()
            if target is None or altitude is None or not self.cfg.hold_height or self._height_suspended:
                return None
            target -= cmd.down_m_s * min(max(now - last_t, 0.0), 0.2)
            self._height_target_m = min(max(target, altitude - HEIGHT_LEAD_M), altitude + HEIGHT_LEAD_M)
            return self._height_target_m

    def _climb_correction(self, target_m: float, dt: float) -> float:
        """Climb rate (m/s, up) that brings the vehicle to `target_m`: PI on the reported height, for a backend
        whose setpoints carry velocities only. Zero without a fresh position."""
        with self._lock:
            altitude = self._altitude()
            if altitude is None or time.monotonic() - self._state.position_t > 0.5:
                return 0.0
            err = target_m - altitude
            if abs(err) < HEIGHT_I_BAND_M:  # near the height only: a climb winds nothing up
                self._height_i = min(max(self._height_i + err * dt, -HEIGHT_I_MAX_M_S / HEIGHT_I_PER_S2),
                                     HEIGHT_I_MAX_M_S / HEIGHT_I_PER_S2)
            return HEIGHT_P_PER_S * err + HEIGHT_I_PER_S2 * self._height_i

    def _climb_to_takeoff_height(self, target_m: float) -> None:
        """After engage(): wait, commanding a hover at the height asked for, until the vehicle is there (PX4
        ends its own takeoff short of it)."""
        deadline = time.monotonic() + self.cfg.takeoff_timeout_s
        settled_since = None
        while True:
            t = self.telemetry()
            altitude, climb = t.altitude_m, -t.velocity_ned_m_s[2] if t.velocity_ned_m_s is not None else 0.0
            there = altitude is not None and abs(altitude - target_m) <= HEIGHT_REACHED_M and abs(climb) < 0.15
            settled_since = (settled_since or time.monotonic()) if there else None
            if settled_since is not None and time.monotonic() - settled_since >= HEIGHT_SETTLED_S:
                log.info("%s: at %.2f m (asked %.2f m)", self.flavour, altitude, target_m)
                return
            if time.monotonic() > deadline:
                raise VehicleError(f"{self.flavour}: climbing to {target_m:.1f} m after the takeoff: at {altitude} m "
                                   f"after {self.cfg.takeoff_timeout_s:.0f} s")
            self.send_velocity(VelocityCommand.zero())  # the height held is the one asked for
            time.sleep(0.05)

    # --- camera ---------------------------------------------------------------------------------------------

    def _start_camera(self) -> None:
        """Open the camera; one that fails leaves the rest of the vehicle working and says why in `video_error`
        (the preflight check's camera step; teach and repeat refuse to start without frames)."""
        from tnr_air.vehicles.camera import start_camera

        self.video_error = ""
        try:
            self._camera = start_camera(self.cfg.camera, self._frame_source, lambda: self.telemetry().pose())
        except VehicleError as exc:
            self._camera, self.video_error = None, str(exc)
            log.error("%s", exc)

    def _close_camera(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None

    def latest_frame(self) -> Optional[Frame]:
        return self._camera.latest() if self._camera is not None else None

    def camera_fps(self) -> Optional[float]:
        return getattr(self._camera, "fps", None) if self._camera is not None else None


def wait_for_takeoff(vehicle: AutopilotVehicle, target_m: float, timeout_s: float) -> None:
    """After an accepted takeoff: wait until the autopilot says the takeoff is done, else raise VehicleError.

    PX4: its takeoff mode (TAKEOFF) has ended in Hold with the vehicle in the air, at whatever height: PX4 ends its
    takeoff once within NAV_MC_ALT_RAD (0.8 m) of MIS_TAKEOFF_ALT (0.72 m of 1.5 m), which is done, not a failure;
    the backend climbs the rest. A takeoff that PX4 ended in another mode (LAND: a failsafe; the pilot's switch) is
    a failure, in PX4's words. ArduPilot: near the target and no longer climbing for a second."""
    start = time.monotonic()
    deadline = start + timeout_s
    seen_takeoff_mode = False
    still_since = None
    while time.monotonic() < deadline:
        t = vehicle.telemetry()
        alt = t.altitude_m if t.altitude_m is not None and math.isfinite(t.altitude_m) else None
        climb = -t.velocity_ned_m_s[2] if t.velocity_ned_m_s is not None else None
        if vehicle.flavour == "px4":
            seen_takeoff_mode |= t.mode == "TAKEOFF"
            # a takeoff mode that ended (or never showed within 2 s) with the vehicle in the air
            ended = t.mode != "TAKEOFF" and (seen_takeoff_mode or time.monotonic() - start > 2.0)
            if ended and t.mode != PX4_ARMING_MODE and t.mode:
                words = "; ".join(vehicle.statustexts_since(start)) or "PX4 gave no reason"
                at = "an unknown height" if alt is None else f"{alt:.2f} m"
                raise VehicleError(f"px4: its takeoff ended in {t.mode}, not Hold, at {at} of {target_m:.1f} m ({words})")
            if ended and t.flying and alt is not None:
                log.info("px4: PX4 ended its takeoff at %.2f m (it stops within NAV_MC_ALT_RAD of MIS_TAKEOFF_ALT); "
                         "climbing to %.2f m in OFFBOARD", alt, target_m)
                return
        else:
            near = alt is not None and alt >= target_m - max(0.3, 0.2 * target_m)
            still = climb is not None and abs(climb) < 0.15
            still_since = (still_since or time.monotonic()) if near and still else None
            if still_since is not None and time.monotonic() - still_since >= 1.0:
                return
        time.sleep(0.05)
    t = vehicle.telemetry()
    raise VehicleError(f"{vehicle.flavour}: takeoff to {target_m:.1f} m not done within {timeout_s:.0f} s "
                       f"(altitude {t.altitude_m}, mode {t.mode or 'unknown'})")
