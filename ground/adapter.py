"""Differential-drive ground robots behind the Vehicle interface: forward speed and turn rate only.

`DiffDriveVehicle` wraps any backend (the simulator's ground robot, an ArduPilot Rover over MAVLink) and
enforces what a differential drive can do: no sideways or vertical motion, forward speed and turn rate within
the robot's limits. "Take off" means arm and take command; "land" means stop. Wheel odometry, where the robot
reports it, arrives in `Telemetry.extra` under tnr_air.odometry.wheel's keys.
"""

from __future__ import annotations

import logging
import math
from typing import Optional

from tnr_air.values import Frame, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle

log = logging.getLogger(__name__)


def _clamp(v: float, limit: float) -> float:
    return max(-limit, min(limit, v)) if math.isfinite(v) else 0.0


class DiffDriveVehicle(Vehicle):
    kind = "ground"

    def __init__(self, inner: Vehicle, max_speed_m_s: float = 1.0, max_turn_rate_rad_s: float = math.radians(60),
                 allow_reverse: bool = False):
        if max_speed_m_s <= 0 or max_turn_rate_rad_s <= 0:
            raise ValueError("max_speed_m_s and max_turn_rate_rad_s must be positive")
        self.inner = inner
        self.name = f"ground:{inner.name}"
        self.max_speed_m_s = max_speed_m_s
        self.max_turn_rate_rad_s = max_turn_rate_rad_s
        self.allow_reverse = allow_reverse

    def connect(self) -> None:
        self.inner.connect()

    def close(self) -> None:
        self.inner.close()

    def arm(self) -> None:
        self.inner.arm()

    def takeoff(self, height_m: float | None = None) -> None:
        """Arm and take command (a rover's GUIDED mode); there is nothing to climb."""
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

    def send_velocity(self, cmd: VelocityCommand) -> None:
        forward = _clamp(cmd.forward_m_s, self.max_speed_m_s)
        if not self.allow_reverse:
            forward = max(0.0, forward)
        self.inner.send_velocity(VelocityCommand(forward_m_s=forward,
                                                 yaw_rate_rad_s=_clamp(cmd.yaw_rate_rad_s, self.max_turn_rate_rad_s)))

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
                            allow_reverse=s.max_backward_m_s > 0)
