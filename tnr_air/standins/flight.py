"""The peers' flight model: the simulator's multirotor (`tnr_air.sim.vehicle.VehicleModel`, each axis a
first-order lag with the platform's time constants and limits), made thread-safe for the peers' protocol
threads, with motors that can be off and a ground that stops it. `command_delay_s` makes a setpoint take effect
that long after it arrived (a busy link or autopilot: a check's yaw step once began half a second late).

Frames: world NED (x north = heading at start, y east, z down), body FRD; yaw positive clockwise from above.
"""

from __future__ import annotations

import threading
import time
from collections import deque

from tnr_air.sim.vehicle import Dynamics, VehicleModel, preset, with_overrides
from tnr_air.values import Pose, VelocityCommand


class PeerUav:
    def __init__(self, dynamics: Dynamics | str = "px4", command_delay_s: float = 0.0, **overrides) -> None:
        """`dynamics`: a Dynamics or a preset name ("tello", "px4", "ardupilot"); `overrides` replace its
        fields (e.g. max_vertical_m_s=3.0 for quicker tests). `command_delay_s`: how long after its arrival a
        setpoint takes effect."""
        dyn = preset(dynamics) if isinstance(dynamics, str) else dynamics
        self.dynamics = with_overrides(dyn, tilt_with_acceleration=True, **overrides)
        self._model = VehicleModel(self.dynamics, Pose())
        self._lock = threading.Lock()
        self._cmd = VelocityCommand.zero()
        self.command_delay_s = command_delay_s
        self._pending: deque[tuple[float, VelocityCommand]] = deque()  # (arrived, setpoint), not in effect yet
        self.motors_on = False

    def command(self, forward_m_s: float, right_m_s: float, down_m_s: float, yaw_rate_rad_s: float,
                delayed: bool = True) -> None:
        """`delayed=False`: a command the autopilot computed now from a setpoint that was itself late (a position
        loop runs on the current state)."""
        cmd = VelocityCommand(forward_m_s, right_m_s, down_m_s, yaw_rate_rad_s)
        with self._lock:
            if self.command_delay_s > 0 and delayed:
                self._pending.append((time.monotonic(), cmd))
            else:
                self._cmd = cmd

    def step(self, dt_s: float) -> None:
        if dt_s <= 0:
            return
        with self._lock:
            due = time.monotonic() - self.command_delay_s
            while self._pending and self._pending[0][0] <= due:
                self._cmd = self._pending.popleft()[1]
            model = self._model
            cmd = self._cmd if self.motors_on else VelocityCommand.zero()
            if not self.motors_on and not model.on_ground:
                cmd = VelocityCommand(down_m_s=self.dynamics.max_vertical_m_s)  # unpowered: it drops
            if self.dynamics.kind == "ground":  # a rover drives on the ground: nothing to land on or fall from
                model.step(VelocityCommand(cmd.forward_m_s, 0.0, 0.0, cmd.yaw_rate_rad_s), dt_s)
                return
            if model.on_ground and cmd.down_m_s >= 0:
                if any(abs(v) > 1e-9 for v in model.state.velocity_body) or model.state.yaw_rate_rad_s:
                    p = model.pose
                    model.place(Pose(p.x_m, p.y_m, p.z_m, p.yaw_rad))  # touched down: at rest, no sliding
                return
            model.step(cmd, dt_s)

    def steer_as(self, steering: str, turn_radius_m: float) -> None:
        """A ground robot's steering: "skid" (turns on the spot) or "ackermann" (a car; tnr_air/sim/vehicle.py)."""
        if steering not in ("skid", "ackermann") or not turn_radius_m > 0:
            raise ValueError(f"steering {steering!r} with turn radius {turn_radius_m!r}: expected skid or "
                             f"ackermann and a positive radius")
        with self._lock:
            self.dynamics = with_overrides(self.dynamics, steering=steering, turn_radius_m=float(turn_radius_m))
            self._model.dyn = self.dynamics

    def pose(self) -> Pose:
        with self._lock:
            return self._model.pose

    def velocity_ned(self) -> tuple[float, float, float]:
        with self._lock:
            v = self._model.state.velocity_ned
            return float(v[0]), float(v[1]), float(v[2])

    def yaw_rate(self) -> float:
        with self._lock:
            return float(self._model.state.yaw_rate_rad_s)

    @property
    def altitude_m(self) -> float:
        with self._lock:
            return -self._model.state.z_m

    def is_airborne(self) -> bool:
        return self.altitude_m > 0.05
