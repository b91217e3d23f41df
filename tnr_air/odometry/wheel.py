"""Wheel odometry for ground robots: forward speed v and yaw rate omega (positive turns right, FRD).

The robot moves on arcs: between two samples v and omega are taken as their mean and integrated exactly along
the arc. Inputs come from `update_wheels`, or from telemetry.extra under WHEEL_SPEED_KEY / WHEEL_YAW_RATE_KEY.
"""

from __future__ import annotations

import math
from typing import Optional

from tnr_air.odometry.base import Odometry, OdometryError, OdometryEstimate
from tnr_air.values import Pose, Telemetry, VelocityCommand, wrap_angle

WHEEL_SPEED_KEY = "wheel_speed_m_s"
WHEEL_YAW_RATE_KEY = "wheel_yaw_rate_rad_s"


class WheelOdometry(Odometry):
    name = "wheel"

    def __init__(self, speed_scale: float = 1.0, start: Pose = Pose()):
        if speed_scale <= 0:
            raise OdometryError(f"wheel odometry: speed_scale must be positive, got {speed_scale!r}")
        self.speed_scale = speed_scale
        self._stamp_s: Optional[float] = None
        self._last: Optional[tuple[float, float]] = None  # (v, omega) of the previous sample
        self._x, self._y, self._z, self._yaw = start.x_m, start.y_m, start.z_m, start.yaw_rad
        self._distance_m = 0.0

    def update(self, stamp_s: float, command: Optional[VelocityCommand] = None,
               telemetry: Optional[Telemetry] = None) -> OdometryEstimate:
        extra = telemetry.extra if telemetry is not None else {}
        if WHEEL_SPEED_KEY not in extra or WHEEL_YAW_RATE_KEY not in extra:
            raise OdometryError(f"{self.name}: telemetry.extra lacks {WHEEL_SPEED_KEY!r} and "
                                f"{WHEEL_YAW_RATE_KEY!r}; the ground adapter must report wheel speeds")
        return self.update_wheels(stamp_s, float(extra[WHEEL_SPEED_KEY]), float(extra[WHEEL_YAW_RATE_KEY]))

    def update_wheels(self, stamp_s: float, speed_m_s: float, yaw_rate_rad_s: float) -> OdometryEstimate:
        if not (math.isfinite(speed_m_s) and math.isfinite(yaw_rate_rad_s)):
            raise OdometryError(f"{self.name}: non-finite wheel reading v={speed_m_s!r}, omega={yaw_rate_rad_s!r}")
        dt = self._check_time(self._stamp_s, stamp_s, self.name)
        v_now = speed_m_s * self.speed_scale
        if self._last is not None and dt > 0:
            v = 0.5 * (self._last[0] + v_now)
            omega = 0.5 * (self._last[1] + yaw_rate_rad_s)
            self._arc(v, omega, dt)
        self._last = (v_now, yaw_rate_rad_s)
        self._stamp_s = stamp_s
        return self.estimate()

    def _arc(self, v: float, omega: float, dt: float) -> None:
        yaw0, turn = self._yaw, omega * dt
        if abs(turn) < 1e-9:
            self._x += v * dt * math.cos(yaw0)
            self._y += v * dt * math.sin(yaw0)
        else:
            radius = v / omega
            self._x += radius * (math.sin(yaw0 + turn) - math.sin(yaw0))
            self._y += radius * (math.cos(yaw0) - math.cos(yaw0 + turn))
        self._yaw = wrap_angle(yaw0 + turn)
        self._distance_m += abs(v) * dt

    def estimate(self) -> OdometryEstimate:
        return OdometryEstimate(self._stamp_s if self._stamp_s is not None else 0.0, self._distance_m,
                                Pose(self._x, self._y, self._z, self._yaw))
