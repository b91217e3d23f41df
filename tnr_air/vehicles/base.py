"""The vehicle interface. Teach and repeat talk to vehicles only through this.

Frames and conventions:
- Velocity commands are body-frame FRD: `forward_m_s` (x, ahead), `right_m_s` (y, to the right),
  `down_m_s` (z, downwards; climbing is negative), `yaw_rate_rad_s` (about z-down: positive turns right,
  clockwise seen from above). This is MAVLink's body frame, so the MAVLink backend passes it through.
- Telemetry positions are local NED in metres from the takeoff point, yaw in radians (0 = north/start
  heading, positive clockwise). Anything a vehicle does not report is None.
- Camera frames are RGB uint8 (H, W, 3) with a monotonic timestamp in seconds (time.monotonic()).
"""

from __future__ import annotations

import abc
import logging
import time
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

log = logging.getLogger(__name__)


class VehicleError(RuntimeError):
    """A vehicle refused or failed an action; the message carries the vehicle's own words where it has them."""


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
    stamp: float  # time.monotonic() seconds at capture (or arrival, where the camera gives no stamp)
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


class Vehicle(abc.ABC):
    """A vehicle backend. Use it as a context manager: leaving the block lands (UAV) or stops (ground),
    also on an exception, and then closes the connection."""

    kind: str = "uav"  # "uav" or "ground"
    name: str = "vehicle"

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    def arm(self) -> None:
        """Arm the motors where the vehicle needs it (no-op otherwise)."""

    @abc.abstractmethod
    def takeoff(self, height_m: float | None = None) -> None: ...

    @abc.abstractmethod
    def land(self) -> None: ...

    @abc.abstractmethod
    def send_velocity(self, cmd: VelocityCommand) -> None:
        """Send one body-frame velocity setpoint; call it at the loop rate."""

    @abc.abstractmethod
    def latest_frame(self) -> Optional[Frame]:
        """The newest camera frame, or None when none has arrived yet."""

    @abc.abstractmethod
    def telemetry(self) -> Telemetry: ...

    def emergency_stop(self) -> None:
        """Stop the motors at once (a UAV falls). Default: land."""
        self.land()

    def hover(self) -> None:
        self.send_velocity(VelocityCommand.zero())

    def __enter__(self) -> "Vehicle":
        self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is not None:
                log.error("%s: leaving on %s: %s; landing", self.name, exc_type.__name__, exc)
            self.hover()
            if self.telemetry().flying:
                self.land()
        except Exception:  # landing must not hide the original error
            log.exception("%s: landing on exit failed", self.name)
        finally:
            self.close()


def vehicle_clock(vehicle: Vehicle) -> tuple[Callable[[], float], bool]:
    """The clock a loop should run on and whether it is simulated: a simulated vehicle's `clock()` (the loop
    then runs as fast as it can, nothing sleeps), else time.monotonic (the loop paces itself)."""
    sim_clock = getattr(vehicle, "clock", None)
    if callable(sim_clock):
        return sim_clock, True
    return time.monotonic, False


def wait_until(cond: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
    """Poll `cond` until it holds or `timeout_s` passes; its last answer."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


def wait_for_climb(vehicle: Vehicle, target_m: float, timeout_s: float, who: str) -> None:
    """After a takeoff command: wait until the vehicle is within 10% of `target_m`, or raise VehicleError."""
    if not wait_until(lambda: (vehicle.telemetry().altitude_m or 0.0) >= 0.9 * target_m, timeout_s):
        raise VehicleError(f"{who}: takeoff to {target_m:.1f} m not reached within {timeout_s:.0f} s "
                           f"(altitude {vehicle.telemetry().altitude_m})")
