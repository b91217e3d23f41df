"""The vehicle interface. Teach and repeat talk to vehicles only through this.

The values it passes (VelocityCommand, Frame, Telemetry) and their frames and units are in tnr_air.values.
"""

from __future__ import annotations

import abc
import logging
import time
from typing import Callable, Optional

from tnr_air.values import Frame, Telemetry, VelocityCommand

log = logging.getLogger(__name__)


class VehicleError(RuntimeError):
    """A vehicle refused or failed an action; the message carries the vehicle's own words where it has them."""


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

    def wait_ready(self) -> None:
        """Before anything flies: wait, commanding nothing, until the vehicle can fly (an autopilot started
        together with tnr-air: its position estimate), or raise VehicleError. Ready at once by default."""

    @abc.abstractmethod
    def takeoff(self, height_m: float | None = None) -> None: ...

    @abc.abstractmethod
    def land(self) -> None: ...

    @abc.abstractmethod
    def send_velocity(self, cmd: VelocityCommand) -> None:
        """Send one body-frame velocity setpoint; call it at the loop rate."""

    def feasible(self, cmd: VelocityCommand) -> VelocityCommand:
        """`cmd` as this vehicle will move on it (what a teach records): a ground robot drops what it cannot do."""
        return cmd

    @abc.abstractmethod
    def latest_frame(self) -> Optional[Frame]:
        """The newest camera frame, or None when none has arrived yet."""

    @abc.abstractmethod
    def telemetry(self) -> Telemetry: ...

    def hand_back(self, reason: str) -> None:
        """Stop commanding for good and leave the vehicle to its autopilot (the safety layer's HAND_BACK, and the
        dead-man's); land() and hover() do nothing afterwards. A vehicle with no autopilot to hand to lands."""
        self.land()

    def emergency_stop(self) -> None:
        """Stop the motors at once (a UAV falls). Default: land."""
        self.land()

    def hover(self) -> None:
        self.send_velocity(VelocityCommand.zero())

    def lands_on_exit(self) -> bool:
        """Whether leaving the `with` block should land: when the vehicle flies under tnr-air's command."""
        return self.telemetry().flying

    def __enter__(self) -> "Vehicle":
        self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is not None:
                log.error("%s: leaving on %s: %s; landing", self.name, exc_type.__name__, exc)
            self.hover()
            if self.lands_on_exit():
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
