"""The teach loop: a pilot flies, tnr-air records a route map.

Written against interfaces only: a `Vehicle`, a pilot (anything with `next_command(now_s)`), the extractor,
the odometry and the route writer. Every node is committed as it is captured; on Ctrl-C, an error or the
pilot's "land" the loop stops the vehicle, lands it and closes the route, which stays valid.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Optional, Protocol

from tnr_air.config import Config
from tnr_air.control.safety import clamp_command
from tnr_air.exit_codes import Exit, for_signal
from tnr_air.features import create_extractor
from tnr_air.flight import FlightClock, bring_to_rest, first_frame, interrupted_reason, vehicle_state
from tnr_air.odometry import create_odometry
from tnr_air.odometry.telemetry import flown_command
from tnr_air.route import CapturePolicy, CaptureSample, NodeShift, RouteMetadata, RouteWriter
from tnr_air.route.upgrade import ensure_route_index
from tnr_air.signals import signal_number
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import Vehicle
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
    signal: Optional[int] = None  # the signal (2: Ctrl-C, 15: SIGTERM, 1: SIGHUP) that stopped the flight
    vehicle: str = ""  # what the vehicle did at the end and where it is, in words ("landed: on the ground, ...")

    @property
    def exit_code(self) -> int:
        """0 for a finished route of 2 nodes or more; a signal's code when one stopped the flight (the route
        recorded so far is kept and valid)."""
        if self.signal is not None:
            return for_signal(self.signal)
        return Exit.OK if self.completed and self.nodes >= 2 else Exit.FAILED


def _outcome(vehicle: Vehicle, hand_over: bool, passive: bool, took_off: bool = True) -> str:
    """What the vehicle did at the end of the teach (a console request, a signal, the pilot's land), in words."""
    where = vehicle_state(vehicle)
    if not took_off and not passive:
        return f"nothing flown: {where}"
    if passive:
        return f"recording stopped (the pilot flies with the transmitter); {where}"
    if hand_over:
        return f"hover sent once, tnr-air stopped commanding; {where}"
    if vehicle.kind == "ground":
        return f"stopped: {where}"
    return f"{'not landed' if where.startswith('flying') else 'landed'}: {where}"


def teach(vehicle: Vehicle, cfg: Config, route_path: Path, pilot: Pilot, *, period_s: float = 0.05,
          store_node_shifts: bool = True, takeoff: bool = True, passive: bool = False,
          max_seconds: Optional[float] = None,
          on_status: Optional[Callable[[TeachStatus], None]] = None,
          on_node: Optional[Callable[[int, object], None]] = None, requests=None,
          start_when: Optional[Callable[[], object]] = None) -> TeachResult:
    """Fly `pilot`'s commands on a connected `vehicle` and record the route at `route_path`.

    The vehicle takes off first and lands at the end. `passive=True` (a MAVLink vehicle the pilot flies with
    the RC transmitter) sends nothing to the vehicle at all: no takeoff, no setpoints, no landing; tnr-air
    only records, with odometry from the vehicle's telemetry. Simulated vehicles (with a `clock()`) run as fast
    as they can; real ones are paced at `period_s`.

    `requests` (optional, e.g. the console's PilotRequests): `pending()` is read every tick; "land" finishes as
    the pilot's own land does, "take_over" sends hover once and ends without landing (the route is kept);
    `done(request, outcome)` reports what the vehicle did.

    `start_when` (optional, e.g. waiting for the pilot's RC switch): called once everything is ready (the network
    loaded and run once, the route open), so that recording begins the moment it returns, not seconds later."""
    extractor = create_extractor(cfg.features)
    odometry = create_odometry(cfg.odometry)
    policy = CapturePolicy(cfg.route.capture)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor)) if store_node_shifts else None
    loop = FlightClock(vehicle, period_s, max_seconds)
    clock = loop.clock
    meta = RouteMetadata.from_setup(cfg, extractor, odometry_source=cfg.odometry.source)
    status = TeachStatus()
    completed, reason = False, ""
    node_distances: list[float] = []
    t0 = clock()
    prev_feats = None
    writer = RouteWriter.create(route_path, meta, cfg.route.storage)
    last_est = None
    acted_on = None  # the console request that ended the flight
    hand_over = False  # the pilot took over: hover once, no landing
    stopped_by = None  # the signal that ended the flight
    prev_tel = None  # passive teaching: the previous telemetry, for the yaw rate flown
    took_off = not takeoff  # a flight that starts in the air (takeoff=False) has flown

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
        idx = writer.add_node(distance_m=est.distance_m, time_s=est.stamp_s - t0, pose=est.pose,
                              command=cmd, image=frame.image, features=feats,
                              global_descriptor=pooled_descriptor(feats), shift_from_previous=shift)
        status.last_spacing_m = est.distance_m - (node_distances[-1] if node_distances else 0.0)
        node_distances.append(est.distance_m)
        prev_feats = feats
        if on_node is not None:
            on_node(idx, frame)
        return True

    try:
        extractor.extract(first_frame(vehicle).image)  # refused on the ground without a camera; warms the network
        if takeoff and not passive:
            took_off = True  # from the first command on: a takeoff cut short may have left the ground
            vehicle.takeoff()
        if start_when is not None:
            start_when()
        loop.start()
        while True:
            now = clock()
            over = loop.time_up(now)
            if over:
                completed, reason = True, over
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
            cmd = vehicle.feasible(clamp_command(pc.velocity, cfg.safety))  # as driven: a car does not turn at rest
            if not passive:
                vehicle.send_velocity(cmd)
            tel = vehicle.telemetry()
            if passive:  # the pilot flies with the transmitter: the route's profile is what the vehicle flew
                cmd, prev_tel = flown_command(tel, prev_tel), tel
            est = last_est = odometry.update(clock(), cmd, tel)
            writer.add_command(est.stamp_s - t0, est.distance_m, cmd)
            sample = CaptureSample(est.distance_m, est.pose.yaw_rad, est.stamp_s)
            if policy.decide(sample).capture and capture(sample, est, cmd):
                policy.mark_captured(sample)
            status.nodes, status.distance_m, status.seconds = len(writer), est.distance_m, loop.elapsed_s(now)
            status.battery_pct = tel.battery_pct
            status.altitude_m, status.link_ok, status.command = tel.altitude_m, tel.link_ok, cmd
            loop.count_tick()
            status.loop_hz = loop.loop_hz
            if on_status is not None:
                on_status(status)
            loop.pace(now)
        # the route ends where the flight ended, not at the last spacing-driven node
        if completed and last_est is not None and node_distances and \
                last_est.distance_m - node_distances[-1] >= 0.25 * cfg.route.capture.min_spacing_m:
            capture(CaptureSample(last_est.distance_m, last_est.pose.yaw_rad, last_est.stamp_s), last_est,
                    VelocityCommand.zero())
    except KeyboardInterrupt as exc:
        reason, stopped_by = interrupted_reason(exc), signal_number(exc)
        completed = True  # what was recorded is a valid, shorter route
    finally:
        if not passive:  # after a take-over, the one hover before the pilot flies
            bring_to_rest(vehicle, land=not hand_over, who="teach")
        ended_as = _outcome(vehicle, hand_over, passive, took_off)
        if acted_on is not None:
            requests.done(acted_on, ended_as)
        writer.close(complete=completed and len(writer) >= 2)
    if completed and len(node_distances) >= 2:
        # the levels need the whole route (each node against a sample spread along all of it); an interrupted
        # teach has none until repeat or `tnr-air route upgrade` makes them
        ensure_route_index(route_path, cfg)
    if len(node_distances) < 2:
        log.warning("teach: only %d node(s) recorded; a route needs at least 2 to be repeated", len(node_distances))
    return TeachResult(Path(route_path), len(node_distances), node_distances[-1] if node_distances else 0.0,
                       status.seconds, status.loop_hz, completed, reason, node_distances, stopped_by, ended_as)
