"""Odometry: distance along the path and a pose estimate, from dead reckoning, telemetry or wheels."""

from __future__ import annotations

import logging
from typing import Optional

from tnr_air.config import OdometryConfig
from tnr_air.odometry.base import Odometry, OdometryError, OdometryEstimate
from tnr_air.odometry.dead_reckoning import DeadReckoning, first_order_distance_m
from tnr_air.odometry.telemetry import TelemetryOdometry, reports_motion
from tnr_air.odometry.wheel import WHEEL_SPEED_KEY, WHEEL_YAW_RATE_KEY, WheelOdometry
from tnr_air.values import Pose, Telemetry, VelocityCommand, wrap_angle

__all__ = ["AutoOdometry", "DeadReckoning", "Odometry", "OdometryError", "OdometryEstimate", "Pose",
           "TelemetryOdometry", "WHEEL_SPEED_KEY", "WHEEL_YAW_RATE_KEY", "WheelOdometry", "create_odometry",
           "first_order_distance_m", "wrap_angle"]

log = logging.getLogger(__name__)


class AutoOdometry(Odometry):
    """Telemetry when the vehicle's first telemetry reports velocity or position, else dead reckoning.
    The choice is made once, so one route never mixes two error models."""

    name = "auto"

    def __init__(self, cfg: OdometryConfig):
        self.cfg = cfg
        self.source: Optional[Odometry] = None

    def update(self, stamp_s: float, command: Optional[VelocityCommand] = None,
               telemetry: Optional[Telemetry] = None) -> OdometryEstimate:
        if self.source is None:
            if reports_motion(telemetry):
                self.source = TelemetryOdometry(self.cfg.position_deadband_m)
            else:
                self.source = dead_reckoning(self.cfg)
            log.info("odometry: using %s", self.source.name)
        return self.source.update(stamp_s, command, telemetry)

    def estimate(self) -> OdometryEstimate:
        return self.source.estimate() if self.source is not None else OdometryEstimate(0.0, 0.0, Pose())


def dead_reckoning(cfg: OdometryConfig) -> DeadReckoning:
    return DeadReckoning(cfg.time_constant_s, cfg.speed_scale, vertical_time_constant_s=cfg.vertical_time_constant_s,
                         yaw_time_constant_s=cfg.yaw_time_constant_s)


def create_odometry(cfg: OdometryConfig) -> Odometry:
    if cfg.source == "dead_reckoning":
        return dead_reckoning(cfg)
    if cfg.source == "telemetry":
        return TelemetryOdometry(cfg.position_deadband_m)
    if cfg.source == "wheel":
        return WheelOdometry(cfg.speed_scale)
    return AutoOdometry(cfg)
