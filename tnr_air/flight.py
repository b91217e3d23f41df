"""What the teach and repeat loops share: the clock a flight runs on, its time limit and pacing, the loop rate,
and how a flight ends (hover, land, or leave the vehicle to the pilot) with the outcome in words.

A simulated vehicle brings its own clock (`clock()`): the loop then runs as fast as it can and nothing sleeps.
Any other vehicle runs on time.monotonic() and the loop paces itself to `period_s`.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Optional

from tnr_air.values import Frame, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError, vehicle_clock, wait_until

log = logging.getLogger(__name__)

CAMERA_WAIT_S = 5.0  # before a takeoff, the camera has this long to deliver its first frame
HEIGHT_TOLERANCE_M = 0.15  # go_to_height: done this close
HEIGHT_GAIN_PER_S = 1.0  # go_to_height: climb rate per metre to go


class FlightClock:
    """The loop's clock, time limit and pacing. Call `start()` when the flight proper begins (after the
    takeoff), `time_up(now)` at the top of each tick, `count_tick()` once its work is done and `pace(now)`
    before the next one."""

    def __init__(self, vehicle: Vehicle, period_s: float, max_seconds: Optional[float] = None):
        self.clock, self.simulated = vehicle_clock(vehicle)
        self.period_s = period_s
        self.max_seconds = max_seconds
        self.t_start: Optional[float] = None
        self.ticks = 0
        self._wall_start = time.monotonic()

    def start(self) -> float:
        self.t_start = self.clock()
        self._wall_start = time.monotonic()
        return self.t_start

    def now(self) -> float:
        return self.clock()

    def elapsed_s(self, now: Optional[float] = None) -> float:
        """Seconds of flight since start() (0 before it)."""
        if self.t_start is None:
            return 0.0
        return (self.clock() if now is None else now) - self.t_start

    def time_up(self, now: float) -> Optional[str]:
        """The reason to stop when the time limit has passed, else None."""
        if self.max_seconds is not None and self.elapsed_s(now) > self.max_seconds:
            return f"time limit {self.max_seconds:.0f} s"
        return None

    def count_tick(self) -> None:
        self.ticks += 1

    def pace(self, now: float) -> None:
        """On a real vehicle, sleep out the rest of the period that began at `now`."""
        if not self.simulated:
            time.sleep(max(0.0, self.period_s - (self.clock() - now)))

    @property
    def loop_hz(self) -> float:
        """Ticks per second of wall time since start()."""
        return self.ticks / max(time.monotonic() - self._wall_start, 1e-9)


def first_frame(vehicle: Vehicle, timeout_s: float = CAMERA_WAIT_S) -> Frame:
    """The camera's first frame, before anything flies: a flight without pictures is refused on the ground. The
    vehicle is waited for first (an autopilot booting with tnr-air: `Vehicle.wait_ready`), and the camera's
    `timeout_s` counts from then: a camera rendered from the vehicle's pose has nothing to show before."""
    vehicle.wait_ready()
    if not wait_until(lambda: vehicle.latest_frame() is not None, timeout_s, poll_s=0.05):
        why = getattr(vehicle, "video_error", "") or "no frame arrived"
        raise VehicleError(f"{vehicle.name}: no camera frame within {timeout_s:.0f} s ({why}): not taking off")
    return vehicle.latest_frame()


def go_to_height(vehicle: Vehicle, height_m: float, loop: FlightClock, max_vertical_m_s: float,
                 timeout_s: float = 30.0, who: str = "flight") -> Optional[float]:
    """Climb or descend to `height_m` (above the takeoff point) before the flight proper, straight up or down:
    a proportional climb on the reported altitude until within HEIGHT_TOLERANCE_M, then a hover. Returns the
    altitude reached; None when the vehicle reports none (nothing is flown)."""
    start = loop.clock()
    while True:
        now = loop.clock()
        altitude = vehicle.telemetry().altitude_m
        if altitude is None or not math.isfinite(altitude):
            log.warning("%s: no altitude reported: not going to the taught height %.2f m", who, height_m)
            return None
        to_go = height_m - altitude
        if abs(to_go) <= HEIGHT_TOLERANCE_M or now - start > timeout_s:
            vehicle.hover()
            if abs(to_go) > HEIGHT_TOLERANCE_M:
                log.warning("%s: %.2f m after %.0f s, not the taught %.2f m; flying on", who, altitude, timeout_s,
                            height_m)
            return altitude
        climb = max(-max_vertical_m_s, min(max_vertical_m_s, HEIGHT_GAIN_PER_S * to_go))
        vehicle.send_velocity(VelocityCommand(down_m_s=-climb))
        loop.pace(now)


def interrupted_reason(exc: BaseException) -> str:
    """How a KeyboardInterrupt (Ctrl-C, or SIGTERM/SIGHUP turned into one by tnr_air.signals) reads in a result."""
    return f"interrupted ({exc})" if str(exc) else "interrupted (Ctrl-C)"


def bring_to_rest(vehicle: Vehicle, *, land: bool, hover: bool = True, who: str = "flight") -> None:
    """The end of a flight: hover once, then land if `land` and the vehicle is flying. A failure is logged,
    never raised, so that it does not hide why the flight ended nor lose what was recorded."""
    try:
        if hover:
            vehicle.hover()
        if land and vehicle.telemetry().flying:
            vehicle.land()
    except Exception:
        log.exception("%s: stopping the vehicle failed", who)


def vehicle_state(vehicle: Vehicle) -> str:
    """Where the vehicle is, in words, from its telemetry: 'on the ground, altitude 0.0 m'."""
    try:
        tel = vehicle.telemetry()
    except Exception as exc:  # the report must not fail the stop
        return f"telemetry unavailable ({exc})"
    where = "on the ground" if not tel.flying else "flying"
    if tel.altitude_m is not None:
        where += f", altitude {round(tel.altitude_m, 1) + 0.0:.1f} m"  # + 0.0: no -0.0
    return where
