"""A stand-in MAVLink autopilot on loopback, as ArduPilot (ArduCopter) or as PX4 behave in what tnr-air uses.

Both flavours:
- HEARTBEAT at 1 Hz with the flavour's autopilot/type/base_mode/custom_mode encoding;
- COMMAND_LONG answered with COMMAND_ACK; refusals also explained in STATUSTEXT, in the autopilot's words;
- arming refused until a position estimate exists (`position_estimate_after_s` after start);
- MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, MAV_CMD_DO_SET_MODE and SET_MODE, SET_MESSAGE_INTERVAL,
  MAV_CMD_REQUEST_MESSAGE (AUTOPILOT_VERSION), PARAM_SET/PARAM_REQUEST_READ for a few parameters;
- HOME_POSITION on MAV_CMD_REQUEST_MESSAGE once there is a position estimate (MAVSDK asks for it);
- SET_POSITION_TARGET_LOCAL_NED velocity + yaw-rate setpoints (LOCAL_NED, BODY_NED, BODY_OFFSET_NED) fly a
  first-order simulated UAV;
- auto-disarm on the ground 10 s after arming without a takeoff, and after landing.

ArduPilot: custom_mode is the ArduCopter mode number (STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6,
LAND 9, POSHOLD 16, BRAKE 17); it sends nothing but HEARTBEAT (and replies) until streams are requested with
REQUEST_DATA_STREAM or SET_MESSAGE_INTERVAL; mode changes are unchecked while disarmed (the arming checks
catch it, as in ArduCopter); setpoints act only in GUIDED; a velocity setpoint older than GUID_TIMEOUT (3 s)
stops the vehicle; NAV_TAKEOFF is refused (MAV_RESULT_FAILED, no text) unless armed in GUIDED. Started with
`boot_s` > 0 it boots as ArduCopter SITL started together with the companion (`ARDUCOPTER_SITL_BOOT`: the
timings measured on ArduCopter SITL started at the same moment as tnr-air, which `tnr-air vehicle peer ardupilot
--boot` uses; tests shorten them):
- stream requests during the boot are acknowledged, then forgotten when the initialisation ends; ATTITUDE and
  GLOBAL_POSITION_INT stream from then on (the latter at latitude/longitude 0 until the EKF has an origin),
  LOCAL_POSITION_NED only once the position estimate is ready (`position_estimate_after_s`, 40.6 s);
- STATUSTEXT "EKF3 IMU0 origin set" at `ekf_origin_s` (19 s) and "EKF3 IMU0 is using GPS" 0.1 s before the
  position estimate;
- arming is refused, "Arm: System not initialised" during the boot, then with the pre-arm checks' words
  ("PreArm: Gyros inconsistent", then "PreArm: EKF attitude is bad" until the EKF origin, then, in the modes that
  need a position only, "PreArm: Need Position Estimate"; it repeats the current one every `prearm_period_s`)
  until the position estimate is ready: as ArduCopter, it arms in STABILIZE once the attitude is good;
- `rc_start_s` after boot its RC input comes up and the mode switch's position (`rc_mode`, STABILIZE) applies,
  undoing a GUIDED set before. Armed without a position estimate, GUIDED (and every mode that needs a position)
  is refused: MAV_RESULT_FAILED and "Mode change to GUIDED failed: requires position"; disarmed, any mode is
  accepted (ArduCopter leaves it to the arming checks).
Rover (`rover=True`): GUIDED is refused while armed without a position estimate ("Flight mode change failed"),
and a takeoff is answered MAV_RESULT_UNSUPPORTED. `rover_frame` is how it steers, as ArduPilot Rover SITL's two
models (libraries/SITL/SIM_Rover.cpp; the physics in tnr_air/sim/vehicle.py): "ackermann" (the default, as
Rover's: SERVO1_FUNCTION 26 Steering, SERVO3_FUNCTION 70 Throttle, Rover/Parameters.cpp) turns only while it
moves, within TURN_RADIUS (0.9 m); "skid" (SERVO1_FUNCTION 73 ThrottleLeft, SERVO3_FUNCTION 74 ThrottleRight,
which AP_MotorsUGV::have_skid_steering() reads as skid steering) turns on the spot. SERVO1..16_FUNCTION and
TURN_RADIUS answer PARAM_REQUEST_READ as Rover's do.

PX4: custom_mode = main_mode << 16 | sub_mode << 24 (MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4 with sub modes
READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6; OFFBOARD 6); it streams by default; OFFBOARD is
refused unless setpoints are already streaming, and it leaves OFFBOARD when they stop for more than
`offboard_timeout_s` (COM_OF_LOSS_T, 1 s as in PX4) for the mode COM_OBL_RC_ACT names (Hold by default here). Its
vertical response is slow (first-order, 0.9 s). After a landing it goes back to the mode it was in before
(OFFBOARD, when tnr-air landed it from there), where it refuses to arm (MAV_RESULT_TEMPORARILY_REJECTED, no text);
it refuses in RTL as well. What PX4 does that a companion meets in its first flights (PX4's navigator, takeoff.cpp
and mission_block.cpp):
- its estimator's origin is not where it stands: LOCAL_POSITION_NED's altitude reads `ground_altitude_m` (-0.24 m,
  as PX4 SIH) on the ground; GLOBAL_POSITION_INT's relative_alt and HOME_POSITION (home: the ground, with its
  local z) are right;
- NAV_TAKEOFF: param7 is the altitude AMSL; NaN takes MIS_TAKEOFF_ALT above where the vehicle is ("Using default
  takeoff altitude"); one below the vehicle is raised to it ("Already higher than takeoff altitude"). The takeoff
  ends (AUTO.TAKEOFF -> Hold) once within NAV_MC_ALT_RAD (0.8 m) of that altitude (half the takeoff height when
  that is less), and Hold keeps climbing to it (the navigator keeps the takeoff's setpoint);
- velocity-only OFFBOARD setpoints (position z ignored) let the height wander with the horizontal speed: the
  vertical velocity drifts by `height_drift_m_s_per_m_s` (sinking 0.105 m/s per m/s forward, climbing 0.175 per
  m/s backward) through a lag of `height_drift_time_constant_s` (3 s), which reproduces PX4 SIH's 0.6 m lost in
  10 s at 1 m/s forward and 0.9 m gained backward, the height then held where it drifted to; a setpoint with a
  position z (MAV_FRAME_LOCAL_NED) is held there (MPC_Z_P 1/s, the velocity as feed-forward).

RC: RC_CHANNELS (18 channels, PWM in microseconds, 1500 at rest) streams as asked (PX4 by default at 5 Hz;
ArduPilot in its RC_CHANNELS stream group).

Test hooks, the pilot with the transmitter: `pilot_set_mode(name)` (the mode switch), `pilot_takeoff(height_m,
mode)` (arms and climbs in a pilot mode, as a pilot taking off by hand), `pilot_sticks(forward, right, down,
yaw_rate)` (what the sticks fly in the pilot's modes), `pilot_set_channel(n, pwm)` (a switch on channel n);
`go_silent()` (link loss: nothing goes out), `inject_raw(bytes)` (noise on the link). Every loop is bounded by
`stop()` and `max_lifetime_s`.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections import deque
from typing import Optional

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from tnr_air.standins.base import StandIn  # noqa: E402
from tnr_air.standins.flight import PeerUav  # noqa: E402

log = logging.getLogger(__name__)
M = mavutil.mavlink

ARDUCOPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "POSHOLD": 16, "BRAKE": 17,
                    "SMART_RTL": 21}
# ArduPilot Rover's mode numbers (Rover/mode.h); GUIDED takes velocity and yaw-rate setpoints, there is no takeoff
ARDUROVER_MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
                   "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15}
# Rover's servo output functions per frame (SRV_Channel.h: 26 GroundSteering, 70 Throttle, 73 ThrottleLeft,
# 74 ThrottleRight), on outputs 1 and 3 as Rover's defaults and SITL's skid-steer parameters put them
ROVER_SERVO_FUNCTIONS = {"ackermann": ((1, 26), (3, 70)), "skid": ((1, 73), (3, 74))}
ARDUROVER_NEEDS_POSITION = {"AUTO", "GUIDED", "LOITER", "RTL", "SMART_RTL", "FOLLOW"}
ARDUCOPTER_NEEDS_POSITION = {"AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "DRIFT", "POSHOLD", "BRAKE", "SMART_RTL"}
# ArduCopter SITL started at the same moment as tnr-air, measured: its initialisation, the EKF's origin (STATUSTEXT
# "EKF3 IMU0 origin set"), its position estimate ("EKF3 IMU0 is using GPS" at 40.5 s, the first LOCAL_POSITION_NED
# at 40.6 s); a failing pre-arm check is repeated every 30 s (AP_Arming's PREARM_DISPLAY_PERIOD)
ARDUCOPTER_SITL_BOOT = {"boot_s": 0.5, "ekf_origin_s": 19.0, "position_estimate_after_s": 40.6,
                        "prearm_period_s": 30.0}
EKF_GPS_LEAD_S = 0.1  # "EKF3 IMU0 is using GPS" comes this long before the first local position
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}

# ArduPilot stream groups (REQUEST_DATA_STREAM ids) and the messages of each that this peer knows
ARDUPILOT_STREAM_GROUPS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_BATTERY_STATUS,),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_RC_CHANNELS,),
}
PX4_DEFAULT_STREAMS_HZ = {M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
                          M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
                          M.MAVLINK_MSG_ID_ATTITUDE: 20.0, M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
                          M.MAVLINK_MSG_ID_RC_CHANNELS: 5.0}

# the modes in which the pilot's sticks fly the vehicle
PILOT_MODES = ("STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD", "MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED")

VELOCITY_IGNORED = M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE | \
    M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
HOME_LAT_E7, HOME_LON_E7, HOME_AMSL_M = 501020000, 143930000, 380.0


class MavlinkPeer(StandIn):
    def __init__(self, flavour: str, connect: str, *, system_id: int = 1, position_estimate_after_s: float = 0.0,
                 offboard_timeout_s: float = 1.0, climb_m_s: float = 1.5, land_m_s: float = 1.0,
                 battery_pct: float = 95.0, signing_key: Optional[bytes] = None, max_lifetime_s: float = 120.0,
                 message_interval_supported: bool = True, uav: Optional[PeerUav] = None, rover: bool = False,
                 boot_s: float = 0.0, rc_start_s: Optional[float] = None, rc_mode: Optional[str] = None,
                 prearm_period_s: float = 2.0, ground_altitude_m: Optional[float] = None,
                 height_drift_m_s_per_m_s: tuple[float, float] = (0.105, 0.175),
                 height_drift_time_constant_s: float = 3.0, rover_frame: str = "ackermann",
                 turn_radius_m: float = 0.9, ekf_origin_s: Optional[float] = None):
        """`rover=True` (ArduPilot only): an ArduPilot Rover, a ground vehicle with Rover's mode numbers, no
        takeoff and no auto-disarm on the ground. `boot_s`, `rc_start_s`, `rc_mode` (ArduPilot): the boot of an
        autopilot started together with tnr-air (see the module's doc), `ekf_origin_s` the EKF origin's time
        (default: two thirds of the way from the boot's end to the position estimate). PX4: `ground_altitude_m`
        (default -0.24) what its local altitude reads on the ground; `height_drift_m_s_per_m_s` (sink per m/s
        forward, climb per m/s backward) and `height_drift_time_constant_s`: how velocity-only setpoints let its
        height wander. `rover_frame` ("ackermann" or "skid") and `turn_radius_m`: how a Rover steers (a given `uav`
        is set to steer so)."""
        if flavour not in ("ardupilot", "px4"):
            raise ValueError(f"flavour must be 'ardupilot' or 'px4', not {flavour!r}")
        if rover and flavour != "ardupilot":
            raise ValueError("rover=True needs the ardupilot flavour")
        if rover_frame not in ROVER_SERVO_FUNCTIONS:
            raise ValueError(f"rover_frame must be one of {', '.join(ROVER_SERVO_FUNCTIONS)}, not {rover_frame!r}")
        self.flavour = flavour
        self.rover = rover
        self.rover_frame = rover_frame
        # PX4 SIH's vertical response is slow; the stand-in's is too
        self.uav = uav or PeerUav("ground" if rover else flavour,
                                  **({"vertical_time_constant_s": 0.9} if flavour == "px4" else {}))
        if rover:
            self.uav.steer_as(rover_frame, turn_radius_m)
        self.boot_s = boot_s if flavour == "ardupilot" else 0.0
        self.rc_start_s = rc_start_s if rc_start_s is not None else (boot_s + 2.0 if boot_s > 0 else None)
        self.rc_mode = rc_mode or ("MANUAL" if rover else "STABILIZE")
        self.prearm_period_s = prearm_period_s
        px4 = flavour == "px4"
        self.ground_altitude_m = (-0.24 if ground_altitude_m is None else ground_altitude_m) if px4 else 0.0
        self.height_drift_m_s_per_m_s = height_drift_m_s_per_m_s if px4 else (0.0, 0.0)
        self.height_drift_time_constant_s = height_drift_time_constant_s
        self._drift_climb_m_s = 0.0  # the vertical velocity velocity-only setpoints let PX4's height drift at
        self._booted = self.boot_s <= 0
        self._rc_started = self.rc_start_s is None or flavour != "ardupilot"
        self._next_prearm_t = 0.0
        self.ekf_origin_s = ekf_origin_s
        self._ekf_said: set[str] = set()  # the EKF's boot texts already sent
        self._mode_before_land = ""
        self._hold_alt_m: Optional[float] = None  # the altitude a holding mode keeps
        self.rc_channels = [1500] * 18  # PWM (us); the pilot's switches are test hooks
        self._sticks = (0.0, 0.0, 0.0, 0.0)  # what the pilot flies in the pilot's modes (body FRD, rad/s)
        self.position_estimate_after_s = position_estimate_after_s
        self.offboard_timeout_s = offboard_timeout_s
        self.climb_m_s = climb_m_s
        self.land_m_s = land_m_s
        self.battery_pct = battery_pct
        self.max_lifetime_s = max_lifetime_s
        self.message_interval_supported = message_interval_supported  # False: an old ArduPilot
        self.conn = mavutil.mavlink_connection(connect, source_system=system_id, source_component=1)
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        # a few parameters, with the autopilots' defaults (the offboard-loss action: Hold, as PX4 without RC)
        self.params = ({"MIS_TAKEOFF_ALT": 2.5, "NAV_MC_ALT_RAD": 0.8, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0}
                       if flavour == "px4"
                       else {"PILOT_TKOFF_ALT": 0.0, "WPNAV_SPEED_UP": 250.0, "GUID_TIMEOUT": 3.0,
                             "FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 255.0})
        if flavour == "px4":
            self.params["COM_OF_LOSS_T"] = offboard_timeout_s
        if rover:  # how it steers, in Rover's words: the servo outputs' functions, and its turning radius
            self.params.update({f"SERVO{n}_FUNCTION": 0.0 for n in range(1, 17)})
            self.params.update({f"SERVO{n}_FUNCTION": float(f) for n, f in ROVER_SERVO_FUNCTIONS[rover_frame]})
            self.params["TURN_RADIUS"] = float(turn_radius_m)
        self.mode = ("MANUAL" if rover else "STABILIZE") if flavour == "ardupilot" else "POSCTL"
        self.armed = False
        self._send_lock = threading.Lock()
        self._silent = threading.Event()
        self._armed_t = 0.0
        self._landed_t: Optional[float] = None
        self._takeoff_acceptance_m = 0.0  # PX4: how far below its altitude its takeoff ends
        self._target_alt_m: Optional[float] = None  # takeoff/land in progress
        self._setpoint = (0.0, 0.0, 0.0, 0.0)  # body forward, right, down, yaw rate
        self._setpoint_z: Optional[float] = None  # a position z in the setpoint (local NED, as reported)
        self._late_setpoints: deque = deque()  # (arrived, (setpoint, z)) with a position z, not in effect yet
        self._held_setpoint = None  # the one in effect
        self._setpoint_t = -1e9
        self._intervals_s: dict[int, float] = {}  # message id -> period, as requested (or PX4's defaults)
        self._next_send_t: dict[int, float] = {}
        if flavour == "px4":
            self._intervals_s = {k: 1.0 / hz for k, hz in PX4_DEFAULT_STREAMS_HZ.items()}
        # what happened, for the tests
        self.received_setpoints = 0
        self.setpoint_times: list[float] = []  # time.monotonic() of each setpoint received (the latest 100,000)
        self.setpoint_frames: set[int] = set()
        self.setpoint_masks: set[int] = set()
        self.stream_requests: list[tuple[str, int, float]] = []  # ("interval"|"data_stream", id, rate_hz)
        self.statustexts: list[str] = []
        self.acks: list[tuple[int, int]] = []  # (command, result)
        self.mode_history: list[str] = [self.mode]
        self.gcs_heartbeats = 0
        self.companion_types: set[int] = set()
        super().__init__("mavlink-peer", [self._rx_loop, self._tx_loop], max_lifetime_s)

    # --- control from the test -----------------------------------------------------------------------------

    def _close(self) -> None:
        self.conn.close()

    def pilot_set_mode(self, name: str) -> None:
        """The pilot flips the mode switch (RC): no checks, as the pilot always wins."""
        self._set_mode(name, reason="RC")

    def pilot_takeoff(self, height_m: float, mode: Optional[str] = None) -> None:
        """The pilot arms and takes off by hand, in a pilot mode (ArduCopter LOITER, PX4 POSCTL)."""
        self._set_mode(mode or ("LOITER" if self.flavour == "ardupilot" else "POSCTL"), reason="RC")
        if self._arm() != M.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"{self.flavour} stand-in: the pilot could not arm")
        self._target_alt_m = float(height_m)
        self._landed_t = None

    def pilot_sticks(self, forward_m_s: float = 0.0, right_m_s: float = 0.0, down_m_s: float = 0.0,
                     yaw_rate_rad_s: float = 0.0) -> None:
        """What the pilot's sticks fly while a pilot mode is on (zero: hold)."""
        self._sticks = (forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s)

    def pilot_set_channel(self, channel: int, pwm_us: int) -> None:
        """A switch on the transmitter: channel 1..18 to `pwm_us` (1000 low, 2000 high)."""
        self.rc_channels[channel - 1] = int(pwm_us)

    def go_silent(self) -> None:
        self._silent.set()

    def resume(self) -> None:
        self._silent.clear()

    def inject_raw(self, data: bytes) -> None:
        with self._send_lock:
            self.conn.write(data)

    @property
    def position_ok(self) -> bool:
        return time.monotonic() - self._boot_t >= self.position_estimate_after_s

    @property
    def in_command_mode(self) -> bool:
        return self.mode == ("GUIDED" if self.flavour == "ardupilot" else "OFFBOARD")

    # --- encodings -----------------------------------------------------------------------------------------

    @property
    def _ardupilot_modes(self) -> dict[str, int]:
        return ARDUROVER_MODES if self.rover else ARDUCOPTER_MODES

    def custom_mode(self) -> int:
        if self.flavour == "ardupilot":
            return self._ardupilot_modes[self.mode]
        main, _, sub = self.mode.partition(".")
        return PX4_MAIN[main] << 16 | (PX4_AUTO_SUB[sub] << 24 if sub else 0)

    def mode_from_numbers(self, main: int, sub: int = 0) -> Optional[str]:
        if self.flavour == "ardupilot":
            return next((n for n, v in self._ardupilot_modes.items() if v == main), None)
        name = next((n for n, v in PX4_MAIN.items() if v == main), None)
        if name == "AUTO":
            sub_name = next((n for n, v in PX4_AUTO_SUB.items() if v == sub), None)
            return f"AUTO.{sub_name}" if sub_name else None
        return name

    def base_mode(self) -> int:
        flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in ("GUIDED", "AUTO", "RTL", "LAND", "OFFBOARD") or self.mode.startswith("AUTO."):
            flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED
        else:
            flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    # --- sending -------------------------------------------------------------------------------------------

    def _send(self, fn_name: str, *args) -> None:
        if self._silent.is_set():
            return
        with self._send_lock:
            try:
                getattr(self.conn.mav, fn_name)(*args)
            except OSError:
                pass  # nobody listening yet (udpout) or the link is gone

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        self._send("statustext_send", severity, text.encode()[:50])

    def _ack(self, command: int, result: int) -> None:
        self.acks.append((command, result))
        self._send("command_ack_send", command, result)

    def _time_boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_t) * 1000) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA if self.flavour == "ardupilot" else M.MAV_AUTOPILOT_PX4
        mav_type = M.MAV_TYPE_GROUND_ROVER if self.rover else M.MAV_TYPE_QUADROTOR
        self._send("heartbeat_send", mav_type, autopilot, self.base_mode(), self.custom_mode(), status)

    def _send_stream(self, msg_id: int) -> None:
        p = self.uav.pose()
        vn, ve, vd = self.uav.velocity_ned()
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if self.position_ok:  # no local position without an estimate, as both autopilots
                self._send("local_position_ned_send", self._time_boot_ms(), p.x_m, p.y_m, self._local_z(p.z_m), vn,
                           ve, vd)
        elif msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            # ArduPilot sends it whatever its estimator's state (latitude and longitude 0 before the EKF has an
            # origin); PX4 only with a global position
            booting_ardupilot = self.flavour == "ardupilot" and self.boot_s > 0
            if self.position_ok or booting_ardupilot:
                known = self.position_ok or self._ekf_origin_set()
                lat = HOME_LAT_E7 + int(p.x_m / 111_320 * 1e7) if known else 0
                lon = HOME_LON_E7 + int(p.y_m / (111_320 * math.cos(math.radians(HOME_LAT_E7 / 1e7))) * 1e7) \
                    if known else 0
                self._send("global_position_int_send", self._time_boot_ms(), lat, lon,
                           int((HOME_AMSL_M + p.altitude_m) * 1000), int(p.altitude_m * 1000),
                           int(vn * 100), int(ve * 100), int(vd * 100),
                           int(math.degrees(p.yaw_rad) % 360 * 100))
        elif msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            self._send("attitude_send", self._time_boot_ms(), p.roll_rad, p.pitch_rad, p.yaw_rad, 0.0, 0.0,
                       self.uav.yaw_rate())
        elif msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            self._send("sys_status_send", sensors, sensors, sensors, 300, 12400, -1, int(self.battery_pct),
                       0, 0, 0, 0, 0, 0)
        elif msg_id == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            self._send("battery_status_send", 0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500,
                       [4133, 4133, 4133] + [65535] * 7, -1, -1, -1, int(self.battery_pct))
        elif msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            self._send("extended_sys_state_send", M.MAV_VTOL_STATE_UNDEFINED, self.landed_state())
        elif msg_id == M.MAVLINK_MSG_ID_RC_CHANNELS:
            self._send("rc_channels_send", self._time_boot_ms(), 18, *self.rc_channels, 255)

    def _send_home_position(self) -> int:
        """PX4 sets home at the start point once it has a position estimate; a request before that is denied."""
        if not self.position_ok:
            return M.MAV_RESULT_DENIED
        self._send("home_position_send", HOME_LAT_E7, HOME_LON_E7, int(HOME_AMSL_M * 1000), 0.0, 0.0,
                   self._local_z(0.0),
                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int((time.monotonic() - self._boot_t) * 1e6))
        return M.MAV_RESULT_ACCEPTED

    def _local_z(self, model_z_m: float) -> float:
        """The flight model's z (0 on the ground) as the estimator's local frame reports it."""
        return model_z_m - self.ground_altitude_m

    def landed_state(self) -> int:
        if self._target_alt_m is not None:
            return M.MAV_LANDED_STATE_TAKEOFF if self._target_alt_m > 0 else M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR if self.uav.is_airborne() else M.MAV_LANDED_STATE_ON_GROUND

    # --- loops ---------------------------------------------------------------------------------------------

    def _rx_loop(self) -> None:
        while self._alive():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):
                if self._stop.is_set():
                    break
                continue
            if msg is None:
                continue
            try:
                self._handle(msg)
            except Exception:  # a peer bug must show, not hang the test silently
                log.exception("mavlink peer: handling %s failed", msg.get_type())

    def _tx_loop(self) -> None:
        tick_s = 0.02
        next_hb = last_t = time.monotonic()
        while self._alive():
            t0 = time.monotonic()
            # the flight model advances by the time that really passed (a loaded machine runs late), at most 0.1 s
            self._physics(min(0.1, t0 - last_t), t0)
            last_t = t0
            if t0 >= next_hb:
                next_hb = t0 + 1.0
                self._send_heartbeat()
            for msg_id, period in list(self._intervals_s.items()):
                if period > 0 and t0 >= self._next_send_t.get(msg_id, 0.0):
                    self._next_send_t[msg_id] = t0 + period
                    self._send_stream(msg_id)
            time.sleep(max(0.0, tick_s - (time.monotonic() - t0)))

    def _boot_events(self, now: float) -> None:
        """ArduPilot's boot: the end of its initialisation (streams asked for before are forgotten), its RC
        input coming up (the mode switch applies), and the pre-arm failures it keeps reporting."""
        since = now - self._boot_t
        if not self._booted and since >= self.boot_s:
            self._booted = True
            self._intervals_s.clear()  # the stream rates asked for during the initialisation are gone
            self._statustext(M.MAV_SEVERITY_INFO, "ArduCopter V4.7.0 initialised" if not self.rover
                             else "ArduRover V4.7.0 initialised")
        if self.flavour == "ardupilot" and self.boot_s > 0:
            for text, at_s in (("EKF3 IMU0 origin set", self._ekf_origin_at_s()),
                               ("EKF3 IMU0 is using GPS", self.position_estimate_after_s - EKF_GPS_LEAD_S)):
                if text not in self._ekf_said and since >= at_s:
                    self._ekf_said.add(text)
                    self._statustext(M.MAV_SEVERITY_INFO, text)
        if not self._rc_started and since >= self.rc_start_s:
            self._rc_started = True
            if self.mode != self.rc_mode:
                self._set_mode(self.rc_mode, reason="RC mode switch at RC start")
        if self.flavour == "ardupilot" and not self.armed and now >= self._next_prearm_t and \
                self._prearm_failure() is not None:
            self._next_prearm_t = now + self.prearm_period_s
            self._statustext(M.MAV_SEVERITY_CRITICAL, self._prearm_failure())

    def _ekf_origin_at_s(self) -> float:
        if self.ekf_origin_s is not None:
            return self.ekf_origin_s
        return self.boot_s + 2 / 3 * max(self.position_estimate_after_s - self.boot_s, 0.0)

    def _ekf_origin_set(self) -> bool:
        return time.monotonic() - self._boot_t >= self._ekf_origin_at_s()

    def _prearm_failure(self) -> Optional[str]:
        """What ArduPilot's pre-arm checks say now (None once they pass). As ArduCopter's, the position estimate
        is checked only in a mode that needs one: it arms in STABILIZE without it."""
        if not self._booted:
            return "Arm: System not initialised"
        if self.position_ok or self.rover:
            return None
        if self.boot_s > 0 and not self._ekf_origin_set():  # the EKF is still aligning
            since_boot = time.monotonic() - self._boot_t - self.boot_s
            half = (self._ekf_origin_at_s() - self.boot_s) / 2
            return "PreArm: Gyros inconsistent" if since_boot < half else "PreArm: EKF attitude is bad"
        if self.mode in ARDUCOPTER_NEEDS_POSITION:
            return "PreArm: Need Position Estimate"
        return None

    def _physics(self, dt: float, now: float) -> None:
        self._boot_events(now)
        alt = self.uav.altitude_m
        if self._target_alt_m is not None:
            # a proportional climb (the autopilot's altitude controller), so that a slow response does not overshoot
            err = self._target_alt_m - alt
            rate = self.climb_m_s if err > 0 else self.land_m_s
            self.uav.command(0.0, 0.0, -math.copysign(min(rate, 0.8 * abs(err) + 0.15), err), 0.0)
            still = abs(self.uav.velocity_ned()[2]) < 0.15
            if self.mode == "AUTO.TAKEOFF" and self._target_alt_m > 0 and err < self._takeoff_acceptance_m:
                # PX4 (mission_block.cpp): the takeoff is reached once within NAV_MC_ALT_RAD of its altitude, and
                # Hold keeps climbing to it (the navigator keeps the takeoff's setpoint into Loiter)
                self._hold_alt_m, self._target_alt_m = self._target_alt_m, None
                self._set_mode("AUTO.LOITER", reason="takeoff done")
            elif self._target_alt_m > 0 and abs(err) < 0.1 and still:
                self._target_alt_m = None
                self._hold_alt_m = alt
                self.uav.command(0.0, 0.0, 0.0, 0.0)
            elif self._target_alt_m <= 0 and alt <= 0.0:
                self._target_alt_m = None
                self._landed_t = now
                if self.flavour == "px4" and self._mode_before_land:  # PX4 returns to where it was
                    back, self._mode_before_land = self._mode_before_land, ""
                    self._set_mode(back, reason="landed")
        elif self.in_command_mode and self.armed and self.uav.is_airborne():
            age = now - self._setpoint_t
            if self.flavour == "px4" and age > self.offboard_timeout_s:
                action = {0: "POSCTL", 1: "ALTCTL", 2: "MANUAL", 3: "AUTO.RTL", 4: "AUTO.LAND"}.get(
                    int(self.params["COM_OBL_RC_ACT"]), "AUTO.LOITER")
                self._statustext(M.MAV_SEVERITY_WARNING, f"Failsafe: offboard control signal lost, "
                                                         f"{'holding' if action == 'AUTO.LOITER' else action}")
                self.uav.command(0.0, 0.0, 0.0, 0.0)
                self._set_mode(action, reason="offboard loss")
            elif self.flavour == "ardupilot" and age > self.params["GUID_TIMEOUT"]:
                self.uav.command(0.0, 0.0, 0.0, 0.0)  # ArduCopter's guided velocity timeout
            else:
                *cmd, held = self._offboard_command(dt)
                self.uav.command(*cmd, delayed=not held)
        elif self.uav.is_airborne():  # any other mode (Hold, the pilot's): the sticks, else hold the altitude
            self._drift_climb_m_s = 0.0
            if self._hold_alt_m is None or self._sticks[2] != 0.0:
                self._hold_alt_m = alt
            fwd, right, down, yaw = self._sticks if self.mode in PILOT_MODES else (0.0, 0.0, 0.0, 0.0)
            hold = max(-1.0, min(1.0, 0.8 * (alt - self._hold_alt_m)))
            self.uav.command(fwd, right, down or hold, yaw)
        else:
            self.uav.command(0.0, 0.0, 0.0, 0.0)
        if self.in_command_mode or self._target_alt_m is not None:
            self._hold_alt_m = None  # a new hold altitude when the vehicle is handed back
        self.uav.step(dt)
        # auto-disarm (copters): after landing, or 10 s armed on the ground without a takeoff
        if self.armed and not self.rover and not self.uav.is_airborne() and self._target_alt_m is None:
            if (self._landed_t is not None and now - self._landed_t > 0.5) or now - self._armed_t > 10.0:
                self._disarm("auto disarm")

    def _offboard_command(self, dt: float) -> tuple[float, float, float, float, bool]:
        """What the setpoint flies, and whether it holds a position z: that is held (MPC_Z_P, the velocity as
        feed-forward; a late setpoint is late, the loop on the current state is not); without one, PX4's height
        drifts with the horizontal speed (the lagged drift, see the module's doc)."""
        now = time.monotonic()
        while self._late_setpoints and self._late_setpoints[0][0] <= now - self.uav.command_delay_s:
            _, self._held_setpoint = self._late_setpoints.popleft()
        if self._held_setpoint is not None:
            (fwd, right, down, yaw_rate), z = self._held_setpoint
            down += 1.0 * (z - self._local_z(self.uav.pose().z_m))
            limit = self.uav.dynamics.max_vertical_m_s
            self._drift_climb_m_s = 0.0
            return fwd, right, max(-limit, min(limit, down)), yaw_rate, True
        fwd, right, down, yaw_rate = self._setpoint
        vn, ve, _ = self.uav.velocity_ned()
        yaw = self.uav.pose().yaw_rad
        speed = math.cos(yaw) * vn + math.sin(yaw) * ve  # forward, body
        sink, climb = self.height_drift_m_s_per_m_s
        goal = -sink * speed if speed > 0 else -climb * speed  # climbing positive
        self._drift_climb_m_s += (goal - self._drift_climb_m_s) * min(1.0, dt / self.height_drift_time_constant_s)
        return fwd, right, down - self._drift_climb_m_s, yaw_rate, False

    # --- handling ------------------------------------------------------------------------------------------

    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.gcs_heartbeats += 1
            self.companion_types.add(msg.type)
        elif kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "SET_MODE":
            main, sub = (msg.custom_mode, 0) if self.flavour == "ardupilot" else \
                ((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            self._request_mode(self.mode_from_numbers(main, sub))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint_msg(msg)
        elif kind == "REQUEST_DATA_STREAM":
            for msg_id in ARDUPILOT_STREAM_GROUPS.get(msg.req_stream_id, ()) if msg.req_stream_id else \
                    [m for group in ARDUPILOT_STREAM_GROUPS.values() for m in group]:
                self._intervals_s[msg_id] = 1.0 / msg.req_message_rate if msg.start_stop and msg.req_message_rate else 0
            self.stream_requests.append(("data_stream", msg.req_stream_id, float(msg.req_message_rate)))
        elif kind == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params:
                self.params[name] = float(msg.param_value)
            self._param_value(name)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self._param_value(name)

    def _param_value(self, name: str) -> None:
        if name in self.params:
            names = sorted(self.params)
            self._send("param_value_send", name.encode(), self.params[name], M.MAV_PARAM_TYPE_REAL32, len(names),
                       names.index(name))

    def _command(self, msg) -> None:
        c = msg.command
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1:
                self._ack(c, self._arm())
            else:
                forced = int(msg.param2) == 21196
                if self.uav.is_airborne() and not forced:
                    self._ack(c, M.MAV_RESULT_FAILED)
                else:
                    self._disarm("commanded")
                    self.uav.motors_on = False
                    self._ack(c, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(c, M.MAV_RESULT_UNSUPPORTED)
                return
            self._ack(c, self._request_mode(self.mode_from_numbers(int(msg.param2), int(msg.param3))))
        elif c == M.MAV_CMD_NAV_TAKEOFF:
            self._ack(c, self._takeoff(msg.param7))
        elif c == M.MAV_CMD_NAV_LAND:
            if not self.armed:
                self._ack(c, M.MAV_RESULT_FAILED)
                return
            self._set_mode("LAND" if self.flavour == "ardupilot" else "AUTO.LAND", reason="command")
            self._target_alt_m = 0.0
            self._ack(c, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_SET_MESSAGE_INTERVAL and self.message_interval_supported:
            msg_id, interval_us = int(msg.param1), msg.param2
            if interval_us < 0:
                self._intervals_s[msg_id] = 0.0
            elif interval_us == 0:
                self._intervals_s[msg_id] = 1.0 / PX4_DEFAULT_STREAMS_HZ.get(msg_id, 1.0)
            else:
                self._intervals_s[msg_id] = interval_us / 1e6
            self.stream_requests.append(("interval", msg_id, 1e6 / interval_us if interval_us > 0 else 0.0))
            self._ack(c, M.MAV_RESULT_ACCEPTED)
        elif c in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if c == M.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) != M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                if int(msg.param1) == M.MAVLINK_MSG_ID_HOME_POSITION:  # MAVSDK asks for it until it has it
                    self._ack(c, self._send_home_position())
                    return
                if int(msg.param1) in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE,
                                       M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
                    self._ack(c, M.MAV_RESULT_ACCEPTED)
                    self._send_stream(int(msg.param1))
                else:
                    self._ack(c, M.MAV_RESULT_UNSUPPORTED)
                return
            self._ack(c, M.MAV_RESULT_ACCEPTED)
            version = (4 << 24 | 5 << 16 | 7 << 8 | 255) if self.flavour == "ardupilot" else \
                (1 << 24 | 15 << 16 | 2 << 8 | 255)
            caps = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | \
                M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            self._send("autopilot_version_send", caps, version, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8,
                       0x1209, 0x5740, 0, b"\0" * 18)
        else:
            self._ack(c, M.MAV_RESULT_UNSUPPORTED)

    def _arm(self) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        if self.flavour == "ardupilot":
            failure = self._prearm_failure()
            if failure is not None:
                self._statustext(M.MAV_SEVERITY_CRITICAL, failure)
                return M.MAV_RESULT_FAILED
        elif not self.position_ok:
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Arming denied: no valid position estimate")
            return M.MAV_RESULT_DENIED
        elif self.mode == "AUTO.RTL" or (self.mode == "OFFBOARD" and time.monotonic() - self._setpoint_t > 0.5):
            return M.MAV_RESULT_TEMPORARILY_REJECTED  # as PX4 SITL after a landing: no text at all
        self.armed = True
        self.uav.motors_on = True
        self._armed_t = time.monotonic()
        self._landed_t = None
        self._statustext(M.MAV_SEVERITY_INFO,
                         "Arming motors" if self.flavour == "ardupilot" else "Armed by external command")
        return M.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        if self.armed:
            self.armed = False
            self.uav.motors_on = False
            self._landed_t = None
            self._statustext(M.MAV_SEVERITY_INFO,
                             "Disarming motors" if self.flavour == "ardupilot" else f"Disarmed ({why})")

    def _takeoff(self, param7: float) -> int:
        if self.rover:
            return M.MAV_RESULT_UNSUPPORTED  # a rover has no takeoff
        if not self.armed:
            if self.flavour == "px4":
                self._statustext(M.MAV_SEVERITY_CRITICAL, "Takeoff denied! Please arm first")
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_FAILED
        if self.flavour == "ardupilot":
            if self.mode != "GUIDED" or not math.isfinite(param7) or param7 <= 0:
                return M.MAV_RESULT_FAILED  # ArduCopter's do_user_takeoff refuses
            self._target_alt_m = float(param7)  # relative to home
        else:
            # PX4 (takeoff.cpp): param7 is AMSL; NaN takes MIS_TAKEOFF_ALT above where the vehicle is; one below the
            # vehicle is raised to it. The ground is at HOME_AMSL_M.
            alt = self.uav.altitude_m
            if math.isfinite(param7):
                target = param7 - HOME_AMSL_M
            else:
                target = alt + self.params["MIS_TAKEOFF_ALT"]
                self._statustext(M.MAV_SEVERITY_INFO,
                                 f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.1f} m")
            if target < alt:
                target = alt
                self._statustext(M.MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
            self._target_alt_m = target
            # reached within NAV_MC_ALT_RAD, or half the takeoff height when that is less (mission_block.cpp)
            radius = self.params["NAV_MC_ALT_RAD"]
            self._takeoff_acceptance_m = target / 2 if 0 < target < radius else radius
            self._set_mode("AUTO.TAKEOFF", reason="command")
        self._landed_t = None
        return M.MAV_RESULT_ACCEPTED

    def _request_mode(self, name: Optional[str]) -> int:
        """A mode change asked over MAVLink, with the autopilot's checks."""
        if name is None:
            return M.MAV_RESULT_DENIED if self.flavour == "px4" else M.MAV_RESULT_FAILED
        if self.flavour == "ardupilot":
            needs_position = ARDUROVER_NEEDS_POSITION if self.rover else ARDUCOPTER_NEEDS_POSITION
            if self.armed and name in needs_position and not self.position_ok:
                self._statustext(M.MAV_SEVERITY_WARNING, "Flight mode change failed" if self.rover
                                 else f"Mode change to {name} failed: requires position")
                return M.MAV_RESULT_FAILED
        elif name == "OFFBOARD" and time.monotonic() - self._setpoint_t > self.offboard_timeout_s:
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_mode(name, reason="MAVLink")
        return M.MAV_RESULT_ACCEPTED

    def _set_mode(self, name: str, reason: str) -> None:
        if name != self.mode:
            if name in ("LAND", "AUTO.LAND"):
                self._mode_before_land = self.mode
            log.info("%s peer: mode %s -> %s (%s)", self.flavour, self.mode, name, reason)
            self.mode = name
            self.mode_history.append(name)
            if name in ("LAND", "AUTO.LAND") and self.uav.is_airborne():
                self._target_alt_m = 0.0
            elif self._target_alt_m is not None and name not in ("AUTO.TAKEOFF", "GUIDED"):
                self._target_alt_m = None  # the pilot interrupted a takeoff or landing

    def _setpoint_msg(self, msg) -> None:
        self.received_setpoints += 1
        self.setpoint_times.append(time.monotonic())
        del self.setpoint_times[:-100_000]
        self.setpoint_frames.add(msg.coordinate_frame)
        self.setpoint_masks.add(msg.type_mask)
        if msg.type_mask & VELOCITY_IGNORED == VELOCITY_IGNORED:
            return  # this peer flies velocity setpoints, with a position z (PX4, MAV_FRAME_LOCAL_NED) or without
        vx, vy, vz = msg.vx, msg.vy, msg.vz
        setpoint_z = None
        if not msg.type_mask & M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            if self.flavour != "px4" or msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                return  # not what this peer flies
            setpoint_z = float(msg.z)
        yaw_rate = 0.0 if msg.type_mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
        if msg.coordinate_frame in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED):
            yaw = self.uav.pose().yaw_rad  # NED -> body for the flight model
            vx, vy = math.cos(yaw) * vx + math.sin(yaw) * vy, -math.sin(yaw) * vx + math.cos(yaw) * vy
        elif msg.coordinate_frame not in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            return
        if self.flavour == "ardupilot" and self.mode != "GUIDED":
            return  # ArduCopter ignores guided setpoints in other modes
        self._setpoint = (vx, vy, vz, yaw_rate)
        self._setpoint_z = setpoint_z
        self._setpoint_t = time.monotonic()
        if setpoint_z is None:
            self._late_setpoints.clear()
            self._held_setpoint = None
        else:  # it takes effect command_delay_s late, as any setpoint
            self._late_setpoints.append((self._setpoint_t, (self._setpoint, setpoint_z)))
