"""The odometry interface: how far the vehicle has travelled along its path, and where it is.

Frame: local NED-like, metres and radians. x ahead at the start (north for telemetry), y to the right (east),
z down, yaw clockwise seen from above (0 = start heading or north). `distance_m` is the length of the path
travelled (never decreases), which is what the route and the particle filter measure positions in.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Optional

from tnr_air.values import Pose, Telemetry, VelocityCommand, wrap_angle  # noqa: F401 (re-exported)


class OdometryError(RuntimeError):
    """Odometry got input it cannot use (time going backwards, a non-finite value, a missing source)."""


@dataclass(frozen=True)
class OdometryEstimate:
    stamp_s: float
    distance_m: float
    pose: Pose


class Odometry(abc.ABC):
    """One source of distance and pose. The loops call `update` once per cycle with everything they have;
    each source uses what it needs and ignores the rest."""

    name = "odometry"

    @abc.abstractmethod
    def update(self, stamp_s: float, command: Optional[VelocityCommand] = None,
               telemetry: Optional[Telemetry] = None) -> OdometryEstimate:
        """Advance to `stamp_s` (monotonic seconds). `command` is the velocity command in force from now on."""

    @abc.abstractmethod
    def estimate(self) -> OdometryEstimate:
        """The latest estimate without advancing time."""

    @staticmethod
    def _check_time(previous_s: Optional[float], stamp_s: float, source: str) -> float:
        if not math.isfinite(stamp_s):
            raise OdometryError(f"{source}: timestamp {stamp_s!r} is not finite")
        if previous_s is None:
            return 0.0
        if stamp_s < previous_s:
            raise OdometryError(f"{source}: time went backwards ({stamp_s:.6f} s after {previous_s:.6f} s)")
        return stamp_s - previous_s
