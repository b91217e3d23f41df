"""Ground robots behind the Vehicle interface: forward speed and turn rate only.

`DiffDriveVehicle` wraps any backend (the simulator's ground robot, an ArduPilot Rover over MAVLink) and
enforces what a ground robot can do: no sideways or vertical motion, forward speed and turn rate within the
robot's limits. "Take off" means arm and take command; "land" means stop. Wheel odometry, where the robot
reports it, arrives in `Telemetry.extra` under tnr_air.odometry.wheel's keys.

How it steers (platform.steering, docs/vehicles.md): "skid" (skid-steer, differential drive) turns on the spot;
"ackermann" (a car) turns only while it moves, at most |v| / min_turn_radius_m, so a turn asked at rest is not
sent and a sharper one is sent at full lock (tnr_air.control.controller.limit_turn_to_radius). "auto" asks the
autopilot on connecting: ArduPilot Rover steers skid when two servo outputs are ThrottleLeft (73) and
ThrottleRight (74) (AP_MotorsUGV::have_skid_steering), or it is an omni frame (FRAME_TYPE > 0), and is a car
otherwise (Steering 26 and Throttle 70, Rover's default outputs); its TURN_RADIUS is the car's radius unless
platform.min_turn_radius_m says otherwise. A robot that cannot say (the simulator, ROS 2) steers as "skid".
"""

from __future__ import annotations

import logging
import math
from typing import Optional

from tnr_air.control.controller import limit_turn_to_radius
from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError

log = logging.getLogger(__name__)


# ArduPilot's servo output functions (libraries/SRV_Channel/SRV_Channel.h)
SERVO_STEERING, SERVO_THROTTLE, SERVO_THROTTLE_LEFT, SERVO_THROTTLE_RIGHT = 26, 70, 73, 74
SERVO_OUTPUTS = 16
STEERING_PARAMS = tuple(f"SERVO{n}_FUNCTION" for n in range(1, SERVO_OUTPUTS + 1)) + ("FRAME_TYPE", "TURN_RADIUS")


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v)) if math.isfinite(v) else 0.0


def steering_from_params(params: dict) -> tuple[Optional[str], str]:
    """How an ArduPilot Rover steers, from its parameters: ("skid" | "ackermann" | None, why in words)."""
    functions = {int(v) for k, v in params.items() if k.endswith("_FUNCTION") and v is not None}
    if {SERVO_THROTTLE_LEFT, SERVO_THROTTLE_RIGHT} <= functions:
        return "skid", "ThrottleLeft and ThrottleRight outputs (SERVOn_FUNCTION 73, 74)"
    if (params.get("FRAME_TYPE") or 0) > 0:
        return "skid", f"omni frame (FRAME_TYPE {params['FRAME_TYPE']:.0f})"
    if SERVO_STEERING in functions:
        return "ackermann", "a Steering output (SERVOn_FUNCTION 26)"
    return None, "no steering outputs read" if not functions else "neither Steering nor ThrottleLeft/Right outputs"


class DiffDriveVehicle(Vehicle):
    kind = "ground"

    def __init__(self, inner: Vehicle, max_speed_m_s: float = 1.0, max_turn_rate_rad_s: float = math.radians(60),
                 allow_reverse: bool = False, steering: str = "skid", min_turn_radius_m: Optional[float] = None):
        """`steering`: "skid", "ackermann" or "auto" (ask the autopilot on connecting); `min_turn_radius_m`: a
        car's tightest turn (None: the autopilot's TURN_RADIUS)."""
        if max_speed_m_s <= 0 or max_turn_rate_rad_s <= 0:
            raise ValueError("max_speed_m_s and max_turn_rate_rad_s must be positive")
        if steering not in ("auto", "skid", "ackermann"):
            raise ValueError(f"steering must be auto, skid or ackermann, not {steering!r}")
        if min_turn_radius_m is not None and not min_turn_radius_m > 0:
            raise ValueError(f"min_turn_radius_m must be positive, not {min_turn_radius_m!r}")
        self.inner = inner
        self.name = f"ground:{inner.name}"
        self.max_speed_m_s = max_speed_m_s
        self.max_turn_rate_rad_s = max_turn_rate_rad_s
        self.allow_reverse = allow_reverse
        self.configured_steering = steering
        self.configured_radius_m = min_turn_radius_m
        self.steering = steering if steering != "auto" else "skid"
        self.min_turn_radius_m = min_turn_radius_m if self.steering == "ackermann" else None
        self.steering_note = f"{self.steering} (platform.steering)"
        self.steering_problem = ""  # why it cannot be driven (a car whose turning radius nobody knows)

    def connect(self) -> None:
        self.inner.connect()
        self._find_steering()

    def _find_steering(self) -> None:
        """How the robot steers: the config's word, else the autopilot's parameters (see the module's doc)."""
        read = getattr(self.inner, "read_params", None)
        wanted = self.configured_steering == "auto" or (self.configured_steering == "ackermann"
                                                        and self.configured_radius_m is None)
        params = read(STEERING_PARAMS) if wanted and callable(read) else {}
        kind, why = steering_from_params(params)
        if self.configured_steering != "auto":
            kind, why = self.configured_steering, "platform.steering"
        elif kind is None:
            kind, why = "skid", f"the robot does not say ({why}): turns on the spot"
        radius, source = None, ""
        if kind == "ackermann":
            if self.configured_radius_m is not None:
                radius, source = self.configured_radius_m, "platform.min_turn_radius_m"
            elif params.get("TURN_RADIUS"):
                radius, source = float(params["TURN_RADIUS"]), "TURN_RADIUS"
        self.steering, self.min_turn_radius_m = kind, radius
        self.steering_note = f"{kind}: {why}" + (f"; turning radius {radius:.2f} m ({source})" if radius else "")
        self.steering_problem = "" if kind != "ackermann" or radius else (
            "a car (ackermann steering) needs its turning radius: set platform.min_turn_radius_m "
            "(ArduPilot Rover: TURN_RADIUS)")
        log.info("%s: steering %s", self.name, self.steering_note)

    def close(self) -> None:
        self.inner.close()

    def arm(self) -> None:
        self.inner.arm()

    def wait_ready(self) -> None:
        self.inner.wait_ready()

    def takeoff(self, height_m: float | None = None) -> None:
        """Arm and take command (a rover's GUIDED mode); there is nothing to climb."""
        if self.steering_problem:
            raise VehicleError(f"{self.name}: {self.steering_problem}")
        self.inner.arm()
        engage = getattr(self.inner, "engage", None)
        if callable(engage):
            engage()
        elif self.inner.kind == "ground":
            self.inner.takeoff()

    def land(self) -> None:
        """Stop where it is."""
        self.inner.send_velocity(VelocityCommand.zero())

    def emergency_stop(self) -> None:
        self.inner.emergency_stop()

    def hand_back(self, reason: str) -> None:
        self.inner.hand_back(reason)

    def feasible(self, cmd: VelocityCommand) -> VelocityCommand:
        """Forward speed and turn rate within the limits; nothing sideways or vertical; a car turns only while it
        moves, within its radius."""
        forward = _clamp(cmd.forward_m_s, self.max_speed_m_s)
        if not self.allow_reverse:
            forward = max(0.0, forward)
        turn = _clamp(cmd.yaw_rate_rad_s, self.max_turn_rate_rad_s)
        if self.steering == "ackermann":
            turn = limit_turn_to_radius(turn, forward, self.min_turn_radius_m or math.inf)
        return VelocityCommand(forward_m_s=forward, yaw_rate_rad_s=turn)

    def send_velocity(self, cmd: VelocityCommand) -> None:
        self.inner.send_velocity(self.feasible(cmd))

    def latest_frame(self) -> Optional[Frame]:
        return self.inner.latest_frame()

    def telemetry(self) -> Telemetry:
        return self.inner.telemetry()

    # what passes through to the wrapped backend: the simulator's clock and ground truth (for evaluation), and
    # what the preflight check and the RC switch start read of an autopilot
    PASSED = ("clock", "true_pose", "step", "info", "message_rates", "read_params", "position_estimate_ok",
              "command_mode", "flavour", "cfg", "await_pilot_start", "rc_channel_us", "camera_fps", "video_error")

    def __getattr__(self, name):
        if name in DiffDriveVehicle.PASSED:
            return getattr(self.inner, name)
        raise AttributeError(name)


def mavlink_rover(cfg) -> DiffDriveVehicle:
    """An ArduPilot Rover in GUIDED mode through the MAVLink backend (velocity + yaw-rate setpoints)."""
    from tnr_air.vehicles.mavlink import MavlinkVehicle

    s = cfg.safety
    return DiffDriveVehicle(MavlinkVehicle(cfg.mavlink), s.max_forward_m_s, math.radians(s.max_yaw_rate_deg_s),
                            allow_reverse=s.max_backward_m_s > 0, steering=cfg.platform.steering,
                            min_turn_radius_m=cfg.platform.min_turn_radius_m)
