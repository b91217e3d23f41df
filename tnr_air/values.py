"""The value types every layer shares: a pose, a velocity command, a camera frame, vehicle telemetry.

They sit at the bottom of the house: odometry, control, the route store, the simulator, the vehicle backends and
the two loops all import them from here, and this module imports nothing of tnr-air's.

Frames and conventions:
- World frame NED: x north (or the heading at the start), y east, z down, metres; altitude = -z. Yaw 0 = north,
  positive clockwise seen from above. R_world_from_body = Rz(yaw) @ Ry(pitch) @ Rx(roll).
- Velocity commands are body-frame FRD: `forward_m_s` (x, ahead), `right_m_s` (y, to the right), `down_m_s`
  (z, downwards; climbing is negative), `yaw_rate_rad_s` (about z-down: positive turns right, clockwise seen
  from above). This is MAVLink's body frame, so the MAVLink backends pass it through.
- Telemetry positions are local NED in metres from the takeoff point, yaw in radians. Anything a vehicle does
  not report is None.
- Camera frames are RGB uint8 (H, W, 3) with a monotonic timestamp in seconds (time.monotonic(), or simulated
  seconds on a simulated vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np


def wrap_angle(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Pose:
    """A body pose in a NED frame: position (m) and yaw/pitch/roll (rad)."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.z_m])

    @property
    def altitude_m(self) -> float:
        return -self.z_m

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(x, y, z, yaw): what a route node stores of its pose."""
        return (self.x_m, self.y_m, self.z_m, self.yaw_rad)

    def world_from_body(self) -> np.ndarray:
        return rot_z(self.yaw_rad) @ rot_y(self.pitch_rad) @ rot_x(self.roll_rad)

    def moved(self, forward_m: float = 0.0, right_m: float = 0.0, down_m: float = 0.0,
              yaw_rad: float = 0.0) -> "Pose":
        """This pose moved in its own level (yaw-only) frame and turned by `yaw_rad` (positive right)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Pose(self.x_m + c * forward_m - s * right_m, self.y_m + s * forward_m + c * right_m,
                    self.z_m + down_m, wrap_angle(self.yaw_rad + yaw_rad), self.pitch_rad, self.roll_rad)


@dataclass(frozen=True)
class VelocityCommand:
    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0

    @staticmethod
    def zero() -> "VelocityCommand":
        return VelocityCommand()

    def as_array(self) -> np.ndarray:
        return np.array([self.forward_m_s, self.right_m_s, self.down_m_s, self.yaw_rate_rad_s], float)


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    stamp: float  # seconds at capture (or arrival, where the camera gives no stamp), on the vehicle's clock
    seq: int = 0


@dataclass
class Telemetry:
    stamp: float = 0.0
    battery_pct: Optional[float] = None
    altitude_m: Optional[float] = None  # above takeoff (or ground, for a range sensor), positive up
    roll_rad: Optional[float] = None
    pitch_rad: Optional[float] = None
    yaw_rad: Optional[float] = None
    velocity_ned_m_s: Optional[tuple[float, float, float]] = None
    position_ned_m: Optional[tuple[float, float, float]] = None
    armed: bool = False
    flying: bool = False
    link_ok: bool = True
    pilot_override: bool = False  # the pilot took control (mode switch, stick input); stop commanding
    mode: str = ""
    extra: dict = field(default_factory=dict)

    def pose(self) -> Optional[Pose]:
        """The reported position and attitude as a Pose, or None while the vehicle reports no position or yaw."""
        if self.position_ned_m is None or self.yaw_rad is None:
            return None
        n, e, d = self.position_ned_m
        return Pose(n, e, d, self.yaw_rad, self.pitch_rad or 0.0, self.roll_rad or 0.0)
