"""The peers' flight model: a point UAV whose body velocities follow the commanded ones through a first-order
response, and its pose for the camera.

Frames: world NED (x north = heading at start, y east, z down), body FRD; yaw positive clockwise from above.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass


@dataclass(frozen=True)
class UavPose:
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0  # NED, so altitude = -z
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0

    @property
    def altitude_m(self) -> float:
        return -self.z_m


def wrap_pi(a_rad: float) -> float:
    return (a_rad + math.pi) % (2 * math.pi) - math.pi


class FirstOrderUav:
    """Thread-safe: the peer's protocol threads read it while its physics loop steps it."""

    def __init__(self, tau_s: float = 0.25, yaw_tau_s: float = 0.15, max_speed_m_s: float = 5.0,
                 max_yaw_rate_rad_s: float = math.radians(120.0), tilt_rad_per_m_s2: float = 0.1):
        self.tau_s = tau_s
        self.yaw_tau_s = yaw_tau_s
        self.max_speed_m_s = max_speed_m_s
        self.max_yaw_rate_rad_s = max_yaw_rate_rad_s
        self.tilt_rad_per_m_s2 = tilt_rad_per_m_s2
        self._lock = threading.Lock()
        self._pos = [0.0, 0.0, 0.0]
        self._vel_ned = [0.0, 0.0, 0.0]
        self._yaw = 0.0
        self._yaw_rate = 0.0
        self._acc_body = (0.0, 0.0)
        self._cmd_body = (0.0, 0.0, 0.0, 0.0)
        self.motors_on = False

    def command(self, forward_m_s: float, right_m_s: float, down_m_s: float, yaw_rate_rad_s: float) -> None:
        lim = self.max_speed_m_s
        clamp = lambda v, m: max(-m, min(m, v))  # noqa: E731
        with self._lock:
            self._cmd_body = (clamp(forward_m_s, lim), clamp(right_m_s, lim), clamp(down_m_s, lim),
                              clamp(yaw_rate_rad_s, self.max_yaw_rate_rad_s))

    def step(self, dt_s: float) -> None:
        with self._lock:
            f, r, d, wz = self._cmd_body if self.motors_on else (0.0, 0.0, 0.0, 0.0)
            on_ground = self._pos[2] >= 0.0
            if not self.motors_on and not on_ground:
                d = 3.0  # unpowered: it falls
            c, s = math.cos(self._yaw), math.sin(self._yaw)
            target = (c * f - s * r, s * f + c * r, d)
            a = min(1.0, dt_s / self.tau_s)
            old = list(self._vel_ned)
            self._vel_ned = [v + (t - v) * a for v, t in zip(self._vel_ned, target)]
            acc_n, acc_e = ((self._vel_ned[0] - old[0]) / dt_s, (self._vel_ned[1] - old[1]) / dt_s)
            self._acc_body = (c * acc_n + s * acc_e, -s * acc_n + c * acc_e)
            self._yaw_rate += (wz - self._yaw_rate) * min(1.0, dt_s / self.yaw_tau_s)
            if on_ground and self._vel_ned[2] >= 0.0:  # resting on the ground: no sliding, no turning
                self._vel_ned = [0.0, 0.0, 0.0]
                self._yaw_rate = 0.0
            for i in range(3):
                self._pos[i] += self._vel_ned[i] * dt_s
            self._pos[2] = min(self._pos[2], 0.0)
            self._yaw = wrap_pi(self._yaw + self._yaw_rate * dt_s)

    def pose(self) -> UavPose:
        with self._lock:
            ax, ay = self._acc_body
            return UavPose(self._pos[0], self._pos[1], self._pos[2], self._yaw,
                           pitch_rad=-self.tilt_rad_per_m_s2 * ax, roll_rad=self.tilt_rad_per_m_s2 * ay)

    def velocity_ned(self) -> tuple[float, float, float]:
        with self._lock:
            return tuple(self._vel_ned)  # type: ignore[return-value]

    def yaw_rate(self) -> float:
        with self._lock:
            return self._yaw_rate

    @property
    def altitude_m(self) -> float:
        with self._lock:
            return -self._pos[2]

    def is_airborne(self) -> bool:
        return self.altitude_m > 0.05
