"""Odometry from the vehicle's own telemetry (PX4/ArduPilot local position, a simulator's state).

Distance integrates the reported NED velocity (trapezoid between samples), since differencing noisy positions
adds their noise to the path length; with positions only, a move counts once it exceeds a deadband. The pose
is the reported position and yaw where they exist, else the integrated velocity and the last known yaw.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from tnr_air.odometry.base import Odometry, OdometryError, OdometryEstimate
from tnr_air.values import Pose, Telemetry, VelocityCommand


def reports_motion(telemetry: Optional[Telemetry]) -> bool:
    return telemetry is not None and (telemetry.velocity_ned_m_s is not None or telemetry.position_ned_m is not None)


class TelemetryOdometry(Odometry):
    name = "telemetry"

    def __init__(self, position_deadband_m: float = 0.05):
        self.position_deadband_m = position_deadband_m
        self._stamp_s: Optional[float] = None
        self._sample_s: Optional[float] = None  # time of the last telemetry sample used
        self._velocity: Optional[np.ndarray] = None
        self._integrated = np.zeros(3)
        self._position: Optional[np.ndarray] = None  # last reported position
        self._anchor: Optional[np.ndarray] = None  # position where the distance was last advanced
        self._yaw_rad = 0.0
        self._distance_m = 0.0

    def update(self, stamp_s: float, command: Optional[VelocityCommand] = None,
               telemetry: Optional[Telemetry] = None) -> OdometryEstimate:
        self._check_time(self._stamp_s, stamp_s, self.name)
        self._stamp_s = stamp_s
        if telemetry is None:
            return self.estimate()
        # integrate from the previous telemetry sample, not the previous call: calls may come without telemetry
        dt = 0.0 if self._sample_s is None else stamp_s - self._sample_s
        self._sample_s = stamp_s
        if not reports_motion(telemetry):
            raise OdometryError(f"{self.name}: the vehicle reports neither velocity_ned_m_s nor position_ned_m; "
                                "use odometry.source: dead_reckoning")
        if telemetry.yaw_rad is not None and math.isfinite(telemetry.yaw_rad):
            self._yaw_rad = float(telemetry.yaw_rad)
        position = self._finite(telemetry.position_ned_m, "position_ned_m")
        velocity = self._finite(telemetry.velocity_ned_m_s, "velocity_ned_m_s")
        if velocity is not None:
            previous = self._velocity if self._velocity is not None else velocity
            step = 0.5 * (previous + velocity) * dt
            self._integrated += step
            self._distance_m += float(np.linalg.norm(step))
            self._velocity = velocity
        elif position is not None:
            if self._anchor is None:
                self._anchor = position
            moved = float(np.linalg.norm(position - self._anchor))
            if moved > self.position_deadband_m:
                self._distance_m += moved
                self._anchor = position
        if position is not None:
            self._position = position
        return self.estimate()

    def _finite(self, value, name: str) -> Optional[np.ndarray]:
        if value is None:
            return None
        arr = np.asarray(value, float).reshape(3)
        if not np.isfinite(arr).all():
            raise OdometryError(f"{self.name}: telemetry {name} {tuple(value)} has a non-finite value")
        return arr

    def estimate(self) -> OdometryEstimate:
        xyz = self._position if self._position is not None else self._integrated
        return OdometryEstimate(self._stamp_s if self._stamp_s is not None else 0.0, self._distance_m,
                                Pose(float(xyz[0]), float(xyz[1]), float(xyz[2]), self._yaw_rad))


def flown_command(telemetry: Optional[Telemetry], previous: Optional[Telemetry]) -> VelocityCommand:
    """The body velocity and yaw rate the vehicle flew, from its telemetry: what a pilot flying with the RC
    transmitter commanded, as far as teaching can know it (tnr-air sent nothing). Zero where it reports none."""
    if telemetry is None or telemetry.velocity_ned_m_s is None or telemetry.yaw_rad is None:
        return VelocityCommand.zero()
    vn, ve, vd = telemetry.velocity_ned_m_s
    c, s = math.cos(telemetry.yaw_rad), math.sin(telemetry.yaw_rad)
    yaw_rate = 0.0
    if previous is not None and previous.yaw_rad is not None and telemetry.stamp > previous.stamp:
        turned = math.remainder(telemetry.yaw_rad - previous.yaw_rad, 2 * math.pi)
        yaw_rate = turned / (telemetry.stamp - previous.stamp)
    values = (c * vn + s * ve, -s * vn + c * ve, vd, yaw_rate)  # NED -> body FRD
    if not all(math.isfinite(v) for v in values):
        return VelocityCommand.zero()
    return VelocityCommand(*values)
