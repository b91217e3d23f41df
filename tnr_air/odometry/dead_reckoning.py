"""Dead reckoning of commanded body velocities through a first-order response (vehicles with no odometry).

Each body axis (forward, right, down, yaw rate) follows its command as dv/dt = (k * v_cmd - v) / tau, with
tau the platform's time constant (horizontal; optionally separate ones for vertical and yaw) and k its speed
scale (achieved / commanded). The response is integrated in closed form per sub-step with the command held
constant, so a constant command gives the exact analytic distance d(t) = k v (t - tau (1 - exp(-t / tau)))
from rest. Feed it the command actually sent, after any clamping to the platform's limits.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from tnr_air.odometry.base import Odometry, OdometryError, OdometryEstimate
from tnr_air.values import Pose, Telemetry, VelocityCommand, wrap_angle


class DeadReckoning(Odometry):
    name = "dead_reckoning"

    def __init__(self, time_constant_s: float, speed_scale: float = 1.0, max_step_s: float = 0.02,
                 start: Pose = Pose(), vertical_time_constant_s: Optional[float] = None,
                 yaw_time_constant_s: Optional[float] = None):
        taus = [time_constant_s, time_constant_s,
                time_constant_s if vertical_time_constant_s is None else vertical_time_constant_s,
                time_constant_s if yaw_time_constant_s is None else yaw_time_constant_s]
        for tau in taus:
            if not (math.isfinite(tau) and tau >= 0):
                raise OdometryError(f"dead reckoning: time constants must be >= 0, got {tau!r}")
        if speed_scale <= 0:
            raise OdometryError(f"dead reckoning: speed_scale must be positive, got {speed_scale!r}")
        self.time_constants_s = np.array(taus, float)  # forward, right, down, yaw rate
        self.speed_scale = float(speed_scale)
        # sub-steps bound the error of rotating body motion into the local frame during turns
        self.max_step_s = max_step_s
        self._stamp_s: Optional[float] = None
        self._velocity = np.zeros(4)  # achieved body velocity: forward, right, down (m/s), yaw rate (rad/s)
        self._command = np.zeros(4)
        self._position = np.array([start.x_m, start.y_m, start.z_m], float)
        self._yaw_rad = start.yaw_rad
        self._distance_m = 0.0

    @property
    def velocity_body(self) -> np.ndarray:
        """Modelled achieved velocity (forward, right, down m/s, yaw rate rad/s)."""
        return self._velocity.copy()

    def update(self, stamp_s: float, command: Optional[VelocityCommand] = None,
               telemetry: Optional[Telemetry] = None) -> OdometryEstimate:
        dt = self._check_time(self._stamp_s, stamp_s, self.name)
        if dt > 0:
            self._advance(dt)
        self._stamp_s = stamp_s
        if command is not None:
            target = command.as_array()
            if not np.isfinite(target).all():
                raise OdometryError(f"{self.name}: command {command} has a non-finite value")
            target[:3] *= self.speed_scale
            self._command = target
        return self.estimate()

    def _advance(self, dt: float) -> None:
        steps = max(1, math.ceil(dt / self.max_step_s))
        h = dt / steps
        tau = self.time_constants_s
        lagged = tau > 0
        decay = np.where(lagged, np.exp(-h / np.where(lagged, tau, 1.0)), 0.0)
        # integral of (v - v_cmd) * exp(-t / tau) over the step, per unit of (v - v_cmd)
        gain = np.where(lagged, tau * (1.0 - decay), 0.0)
        for _ in range(steps):
            v0 = self._velocity
            moved = self._command * h + (v0 - self._command) * gain  # body displacement and yaw change
            self._velocity = self._command + (v0 - self._command) * decay
            yaw_mid = self._yaw_rad + 0.5 * moved[3]
            c, s = math.cos(yaw_mid), math.sin(yaw_mid)
            self._position += (c * moved[0] - s * moved[1], s * moved[0] + c * moved[1], moved[2])
            self._yaw_rad = wrap_angle(self._yaw_rad + moved[3])
            # the chord is exact while the velocity keeps its direction (e.g. one axis, or a shared tau)
            self._distance_m += math.sqrt(moved[0] ** 2 + moved[1] ** 2 + moved[2] ** 2)

    def estimate(self) -> OdometryEstimate:
        x, y, z = self._position
        return OdometryEstimate(self._stamp_s if self._stamp_s is not None else 0.0, self._distance_m,
                                Pose(float(x), float(y), float(z), float(self._yaw_rad)))


def first_order_distance_m(speed_m_s: float, time_constant_s: float, elapsed_s: float) -> float:
    """Analytic distance of a first-order response to a constant speed command, starting from rest."""
    if time_constant_s == 0:
        return speed_m_s * elapsed_s
    return speed_m_s * (elapsed_s - time_constant_s * (1.0 - math.exp(-elapsed_s / time_constant_s)))
