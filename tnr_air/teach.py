"""The teach loop: a pilot flies, tnr-air records a route map.

Written against interfaces only: a `Vehicle`, a pilot (anything with `next_command(now_s)`), the extractor,
the odometry and the route writer. Every node is committed as it is captured; on Ctrl-C, an error or the
pilot's "land" the loop stops the vehicle, lands it and closes the route, which stays valid.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Optional, Protocol

from tnr_air.config import Config
from tnr_air.features import create_extractor
from tnr_air.odometry import create_odometry
from tnr_air.odometry.base import Pose
from tnr_air.route import CapturePolicy, CaptureSample, NodeShift, RouteMetadata, RouteWriter
from tnr_air.route.upgrade import ensure_route_index
from tnr_air.vehicles.base import Vehicle, VelocityCommand, vehicle_clock
from tnr_air.vpr.global_descriptor import pooled_descriptor
from tnr_air.vpr.hos import HistogramOfShifts

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PilotCommand:
    """One tick of pilot input: a body velocity, or a request."""

    velocity: VelocityCommand = VelocityCommand()
    land: bool = False  # finish: stop, land, close the route
    emergency: bool = False  # motors off at once (the route so far is kept)


class Pilot(Protocol):
    def next_command(self, now_s: float) -> Optional[PilotCommand]:
        """The pilot's input now; None when a scripted pilot has finished (treated as land)."""


class ScriptedPilot:
    """Replays a sequence of velocity commands, one per control tick (the simulator's scenarios)."""

    def __init__(self, commands: Iterator[VelocityCommand]):
        self._it = iter(commands)

    def next_command(self, now_s: float) -> Optional[PilotCommand]:
        cmd = next(self._it, None)
        return None if cmd is None else PilotCommand(cmd)


@dataclass
class TeachStatus:
    nodes: int = 0
    distance_m: float = 0.0
    seconds: float = 0.0
    loop_hz: float = 0.0
    battery_pct: Optional[float] = None
    last_spacing_m: float = 0.0
    altitude_m: Optional[float] = None
    link_ok: bool = True
    command: Optional[VelocityCommand] = None  # the (clamped) command sent this tick


@dataclass
class TeachResult:
    route: Path
    nodes: int
    length_m: float
    seconds: float
    loop_hz: float
    completed: bool
    reason: str = ""
    node_distances_m: list[float] = field(default_factory=list)


def clamp_command(cmd: VelocityCommand, cfg: Config) -> VelocityCommand:
    """The platform's limits (safety section) applied to a pilot command; NaN becomes 0."""
    s = cfg.safety

    def c(v: float, lo: float, hi: float) -> float:
        return min(max(v, lo), hi) if math.isfinite(v) else 0.0

    yaw = math.radians(s.max_yaw_rate_deg_s)
    return VelocityCommand(c(cmd.forward_m_s, -s.max_backward_m_s, s.max_forward_m_s),
                           c(cmd.right_m_s, -s.max_lateral_m_s, s.max_lateral_m_s),
                           c(cmd.down_m_s, -s.max_vertical_m_s, s.max_vertical_m_s),
                           c(cmd.yaw_rate_rad_s, -yaw, yaw))



def _outcome(vehicle: Vehicle, hand_over: bool, passive: bool) -> str:
    """What the vehicle did after a console request, in words (from its telemetry)."""
    try:
        tel = vehicle.telemetry()
        where = ("on the ground" if not tel.flying else "flying") + \
            (f", altitude {round(tel.altitude_m, 1) + 0.0:.1f} m" if tel.altitude_m is not None else "")  # no -0.0
    except Exception as exc:  # the report must not fail the stop
        where = f"telemetry unavailable ({exc})"
    if passive:
        return f"recording stopped (the pilot flies with the transmitter); {where}"
    if hand_over:
        return f"hover sent once, tnr-air stopped commanding; {where}"
    return f"landed: {where}"


def teach(vehicle: Vehicle, cfg: Config, route_path: Path, pilot: Pilot, *, period_s: float = 0.05,
          store_node_shifts: bool = True, takeoff: bool = True, passive: bool = False,
          max_seconds: Optional[float] = None,
          on_status: Optional[Callable[[TeachStatus], None]] = None,
          on_node: Optional[Callable[[int, object], None]] = None, requests=None) -> TeachResult:
    """Fly `pilot`'s commands on a connected `vehicle` and record the route at `route_path`.

    The vehicle takes off first and lands at the end. `passive=True` (a MAVLink vehicle the pilot flies with
    the RC transmitter) sends nothing to the vehicle at all: no takeoff, no setpoints, no landing; tnr-air
    only records, with odometry from the vehicle's telemetry. Simulated vehicles (with a `clock()`) run as fast as they can; real
    ones are paced at `period_s`.

    `requests` (optional, e.g. the console's PilotRequests): `pending()` is read every tick; "land" finishes as
    the pilot's own land does, "take_over" sends hover once and ends without landing (the route is kept);
    `done(request, outcome)` reports what the vehicle did."""
    extractor = create_extractor(cfg.features)
    odometry = create_odometry(cfg.odometry)
    policy = CapturePolicy(cfg.route.capture)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor)) if store_node_shifts else None
    clock, simulated = vehicle_clock(vehicle)
    meta = RouteMetadata.from_setup(cfg, extractor, odometry_source=cfg.odometry.source)
    status = TeachStatus()
    completed, reason = False, ""
    node_distances: list[float] = []
    t0 = clock()
    ticks = 0
    wall0 = time.monotonic()
    prev_feats = None
    writer = RouteWriter.create(route_path, meta, cfg.route.storage)
    last_est = None
    acted_on = None  # the console request that ended the flight
    hand_over = False  # the pilot took over: hover once, no landing

    def capture(sample, est, cmd) -> bool:
        """Store the current frame as the next node; False when there is no frame."""
        nonlocal prev_feats
        frame = vehicle.latest_frame()
        if frame is None:
            return False
        feats = extractor.extract(frame.image)
        shift = None
        if hos is not None and prev_feats is not None:
            r = hos.compare(feats, [prev_feats])[0]
            if r.has_shift:
                shift = NodeShift(r.dx, r.dy, r.similarity)
        idx = writer.add_node(distance_m=est.distance_m, time_s=est.stamp_s - t0, pose=Pose(*est.pose.as_tuple()),
                              command=cmd, image=frame.image, features=feats,
                              global_descriptor=pooled_descriptor(feats), shift_from_previous=shift)
        status.last_spacing_m = est.distance_m - (node_distances[-1] if node_distances else 0.0)
        node_distances.append(est.distance_m)
        prev_feats = feats
        if on_node is not None:
            on_node(idx, frame)
        return True

    try:
        if takeoff and not passive:
            vehicle.takeoff()
        t_start = clock()
        while True:
            now = clock()
            if max_seconds is not None and now - t_start > max_seconds:
                reason = f"time limit {max_seconds:.0f} s"
                completed = True
                break
            pc = pilot.next_command(now)
            if pc is None or pc.land:
                completed, reason = True, "pilot finished"
                break
            request = requests.pending() if requests is not None else None
            if request is not None and getattr(request, "value", request) in ("land", "take_over"):
                acted_on = request
                hand_over = getattr(request, "value", request) == "take_over"
                completed, reason = True, "console: pilot takes over" if hand_over else "console: land"
                break
            if pc.emergency:
                vehicle.emergency_stop()
                reason = "emergency stop"
                break
            cmd = clamp_command(pc.velocity, cfg)
            if not passive:
                vehicle.send_velocity(cmd)
            tel = vehicle.telemetry()
            est = last_est = odometry.update(clock(), cmd, tel)
            writer.add_command(est.stamp_s - t0, est.distance_m, cmd)
            sample = CaptureSample(est.distance_m, est.pose.yaw_rad, est.stamp_s)
            if policy.decide(sample).capture and capture(sample, est, cmd):
                policy.mark_captured(sample)
            ticks += 1
            status.nodes, status.distance_m, status.seconds = len(writer), est.distance_m, now - t_start
            status.battery_pct = tel.battery_pct
            status.altitude_m, status.link_ok, status.command = tel.altitude_m, tel.link_ok, cmd
            status.loop_hz = ticks / max(time.monotonic() - wall0, 1e-9)
            if on_status is not None:
                on_status(status)
            if not simulated:
                time.sleep(max(0.0, period_s - (clock() - now)))
        # the route ends where the flight ended, not at the last spacing-driven node
        if completed and last_est is not None and node_distances and \
                last_est.distance_m - node_distances[-1] >= 0.25 * cfg.route.capture.min_spacing_m:
            capture(CaptureSample(last_est.distance_m, last_est.pose.yaw_rad, last_est.stamp_s), last_est,
                    VelocityCommand.zero())
    except KeyboardInterrupt:
        reason = "interrupted (Ctrl-C)"
        completed = True  # what was recorded is a valid, shorter route
    finally:
        try:
            if not passive:
                vehicle.hover()  # after a take-over, the one hover before the pilot flies
                if vehicle.telemetry().flying and not hand_over:
                    vehicle.land()
        except Exception:  # landing must not hide the original error nor lose the route
            log.exception("teach: stopping the vehicle failed")
        if acted_on is not None:
            requests.done(acted_on, _outcome(vehicle, hand_over, passive))
        writer.close(complete=completed and len(writer) >= 2)
    if completed and len(node_distances) >= 2:
        # the levels need the whole route (each node against a sample spread along all of it); an interrupted
        # teach has none until repeat or `tnr-air route upgrade` makes them
        ensure_route_index(route_path, cfg)
    if len(node_distances) < 2:
        log.warning("teach: only %d node(s) recorded; a route needs at least 2 to be repeated", len(node_distances))
    return TeachResult(Path(route_path), len(node_distances), node_distances[-1] if node_distances else 0.0,
                       status.seconds, status.loop_hz, completed, reason, node_distances)
