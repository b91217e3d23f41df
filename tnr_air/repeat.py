"""The repeat loop: fly a taught route again from what the camera sees.

Per step: camera frame -> local features -> place recognition (stage 1 only while the filter is not tracking)
-> particle filter (odometry motion + recognition scores) -> shift against the nearest node, and the lateral offset
from parallax against it -> controller -> safety layer -> vehicle, and one record in the flight log. Written
against interfaces only.

Reverse (`reverse=True`, the console's RETURN, or end_action / link_lost_action "return"): the route is flown back
to its start, tail first with the camera facing the taught way; the filter moves with decreasing distance.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from tnr_air.config import Config
from tnr_air.control.controller import Controller
from tnr_air.control.profile import TaughtProfile
from tnr_air.control.safety import SafetyAction, SafetyDecision, SafetyInputs, SafetyLayer
from tnr_air.exit_codes import Exit, for_signal
from tnr_air.extract_ahead import ExtractAhead
from tnr_air.features import create_extractor
from tnr_air.flight import FlightClock, bring_to_rest, first_frame, go_to_height, interrupted_reason, vehicle_state
from tnr_air.flightlog import FlightLogWriter
from tnr_air.localize.lateral import LateralEstimate, LateralEstimator, known_velocity
from tnr_air.localize.localizer import Localizer
from tnr_air.localize.particle_filter import LocalizationMode
from tnr_air.odometry import create_odometry
from tnr_air.route import RouteError, RouteMap, RouteMetadata
from tnr_air.route.inspection import require_repeatable
from tnr_air.route.learning import Learner, known_conditions
from tnr_air.route.metadata import utc_now
from tnr_air.signals import signal_number
from tnr_air.values import VelocityCommand
from tnr_air.vpr.views import TAUGHT, ViewCache
from tnr_air.vehicles.base import Vehicle

log = logging.getLogger(__name__)

TERMINAL = {SafetyAction.LAND, SafetyAction.HAND_BACK, SafetyAction.PILOT}


def _with_request(decision: SafetyDecision, request) -> tuple[SafetyDecision, bool]:
    """A pilot request from the console (tnr_air.console.PilotRequests) joins the safety decision as one more
    rule: LAND ("land") or PILOT ("take_over"), and the more severe action wins, as among the layer's rules.
    Returns the decision and whether the request changed it."""
    wanted = {"land": SafetyAction.LAND, "take_over": SafetyAction.PILOT}.get(getattr(request, "value", request))
    if wanted is None or decision.action is SafetyAction.PILOT or \
            (wanted is SafetyAction.LAND and decision.action in TERMINAL):
        return decision, False
    why = "console: land" if wanted is SafetyAction.LAND else "console: pilot takes over"
    return SafetyDecision(VelocityCommand.zero(), wanted, decision.reasons + [why]), True


def _outcome(vehicle: Vehicle, action: Optional[SafetyAction], took_over: bool) -> str:
    """What the vehicle did after a console request, in words."""
    where = vehicle_state(vehicle)
    if took_over:
        return f"hover sent once, tnr-air stopped commanding; {where}"
    if action is SafetyAction.LAND:
        return f"landed: {where}"
    return f"{action.value if action else 'stopped'}: tnr-air stopped commanding; {where}"


def _turn_back_outcome(reverse: bool, decision: SafetyDecision, vehicle: Vehicle) -> str:
    """What a RETURN request does, in words."""
    if reverse:
        return f"already flying back to the start of the route; {vehicle_state(vehicle)}"
    if decision.action in TERMINAL:
        return f"not turned back: the safety layer says {decision.action.value}; {vehicle_state(vehicle)}"
    return f"turning back: flying the route back to its start; {vehicle_state(vehicle)}"


@dataclass
class StepInfo:
    """What one step did (the status line, the console and the flight log read it)."""

    t_s: float
    mode: str
    distance_m: float
    confidence: float
    node: int
    similarity: float
    dx_px: Optional[float]
    dy_px: Optional[float]
    command: VelocityCommand
    action: str
    reasons: list[str]
    clamped: bool
    n_candidates: int
    stage_ms: dict
    battery_pct: Optional[float] = None
    altitude_m: Optional[float] = None
    link_ok: bool = True
    particles: Optional[np.ndarray] = None
    true_pose: Optional[tuple] = None  # simulator ground truth (x, y, z, yaw), only for logs and evaluation
    frame: Optional[np.ndarray] = None
    lateral: Optional[LateralEstimate] = None  # the offset from the taught path (right positive) and its std
    reverse: bool = False  # flying the route back to its start
    confirmed: bool = False  # TRACKING on a fix that has held over localize.confirm_distance_m of flight
    frame_age_s: Optional[float] = None  # how old the frame this step steered by was when it acted
    lateral_frame_age_s: Optional[float] = None  # how old the frame of the lateral fit it used was
    lateral_every: int = 1  # the lateral offset is fitted on one frame in this many (more on a slow computer)
    global_search: bool = False  # this frame ran stage 1 over the whole route (not yet TRACKING)
    beside_ms: dict = field(default_factory=dict)  # work beside the loop's own (the lateral fit in its thread)
    experience: int = 0  # the view of the node that matched (0: the taught view; tnr_air/route/experiences.py)
    learned: Optional[str] = None  # "added" (a new experience of the node) or "matched" (a view matched well)
    learned_experience: Optional[int] = None  # the experience added, or the view matched
    learned_score: Optional[float] = None  # the frame's best score against the node's views, which decided it
    learned_tentative: Optional[int] = None  # "matched": the frame's id, kept where the flight turns out new as a whole
    # wall time from handing this step's frame to the extractor to the command (with features.extract_ahead,
    # a step of the loop more than the work itself)
    frame_to_command_ms: Optional[float] = None

    def record(self) -> dict:
        c = self.command
        return {"t_s": self.t_s, "mode": self.mode, "distance_m": self.distance_m, "confidence": self.confidence,
                "node": self.node, "similarity": self.similarity, "dx_px": self.dx_px, "dy_px": self.dy_px,
                "forward_m_s": c.forward_m_s, "right_m_s": c.right_m_s, "down_m_s": c.down_m_s,
                "yaw_rate_rad_s": c.yaw_rate_rad_s, "action": self.action, "reasons": self.reasons,
                "clamped": self.clamped, "candidates": self.n_candidates, "stage_ms": self.stage_ms,
                "battery_pct": self.battery_pct, "altitude_m": self.altitude_m, "link_ok": self.link_ok,
                "true_pose": self.true_pose, "reverse": self.reverse, "confirmed": self.confirmed,
                "frame_age_s": self.frame_age_s, "frame_to_command_ms": self.frame_to_command_ms,
                "lateral_frame_age_s": self.lateral_frame_age_s,
                "lateral_every": self.lateral_every,
                "global_search": self.global_search, "beside_ms": self.beside_ms,
                "experience": self.experience, "learned": self.learned,
                "learned_experience": self.learned_experience, "learned_score": self.learned_score,
                "learned_tentative": self.learned_tentative,
                **lateral_record(self.lateral)}


def lateral_record(lat: Optional[LateralEstimate]) -> dict:
    """The lateral estimate's flight-log fields (None where there is none)."""
    m = lat.measurement if lat is not None else None
    return {"lateral_m": lat.offset_m if lat else None, "lateral_std_m": lat.std_m if lat else None,
            "lateral_drift_m_s": lat.drift_m_s if lat else None,
            "lateral_drift_std_m_s": lat.drift_std_m_s if lat else None, "lateral_usable": bool(lat and lat.usable),
            "lateral_status": lat.status if lat else "off",
            "lateral_measured_m": m.lateral_m if m else None, "lateral_measured_std_m": m.std_m if m else None,
            "lateral_points": m.points if m else None}


@dataclass
class RepeatResult:
    completed: bool  # reached the end of the route
    reason: str
    steps: int
    seconds: float
    loop_hz: float
    final_distance_m: float  # the estimate at the end (meaningless unless final_mode is "tracking")
    route_length_m: float
    true_path: list = field(default_factory=list)  # simulator only: (x, y) per step
    reverse: bool = False  # the flight ended flying the route back to its start
    turned_back_at_step: Optional[int] = None  # when it turned back (RETURN, end or lost-link action), if it did
    signal: Optional[int] = None  # the signal (2: Ctrl-C, 15: SIGTERM, 1: SIGHUP) that stopped the flight
    pilot: bool = False  # the pilot took over (RC override, or the console's PILOT TAKES OVER)
    final_mode: str = "tracking"  # the localisation mode at the end (LocalizationMode's value)
    learning: bool = False  # the flight learned into its route
    experiences_added: int = 0  # new experiences kept in the route (0 when the flight's outcome dropped them)
    experiences_dropped: int = 0  # added while flying, then dropped (a lost fix, or the flight did not complete)
    experiences_matched: int = 0  # nodes passed where an existing view matched well
    learn_median_score: Optional[float] = None  # the median of the scores of the nodes decided (flight_is_new)
    learned_whole_flight: bool = False  # the flight was new as a whole: its well-matched frames were kept too

    def where(self) -> str:
        """Where on the route the flight ended, as the stop line says it."""
        if self.final_mode != "tracking":  # the estimate is the particle cloud's, not a place the vehicle was
            return f"position on the {self.route_length_m:.1f} m route not known ({self.final_mode})"
        return f"{self.final_distance_m:.1f} of {self.route_length_m:.1f} m"

    @property
    def exit_code(self) -> int:
        if self.completed:
            return Exit.OK
        if self.signal is not None:
            return for_signal(self.signal)
        return Exit.PILOT if self.pilot else Exit.FAILED



class LateralFit:
    """The lateral fit beside the loop. Each step's `LateralEstimator.step` runs in one worker thread while the
    loop extracts and recognises the next frame, and the next step steers by it: one frame late, always in the
    order the steps came (the same estimates as fitted in the loop itself, one step later). A fit whose frame is
    older than `max_age_s` (the safety layer's frame_timeout_s) when it would be used is not used.

    Where the loop's own step takes longer than its period, a new frame is fitted only every `every` frames
    (the others coast): the fit's share of the cores goes to extraction and recognition, which the heading needs
    every frame. Only in real time (`adapt`): a simulated world waits for the loop."""

    MAX_EVERY = 4

    def __init__(self, estimator: LateralEstimator, route: RouteMap, max_age_s: float, period_s: float,
                 adapt: bool = True, views: Optional[ViewCache] = None):
        self.adapt = adapt
        self.estimator = estimator
        self.route = route
        self.views = views  # the recogniser's learned views: a node matched through one is measured through it
        self.max_age_s = max_age_s
        self.period_s = period_s
        self.every = 1
        self._frames = 0  # new frames since the last fitted one
        self._step_s: Optional[float] = None  # running mean of the loop's step time
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lateral-fit")
        self._pending: Optional[tuple[Future, Optional[float]]] = None
        self._result: Optional[tuple[LateralEstimate, Optional[float]]] = None  # with its frame's stamp
        self.fit_ms: Optional[float] = None  # the worker's time on the last collected fit of a frame

    def _fit(self, *args) -> tuple[LateralEstimate, Optional[float]]:
        t0 = time.perf_counter()
        lat = self.estimator.step(*args)
        return lat, 1e3 * (time.perf_counter() - t0) if args[1] is not None else None

    def collect(self) -> float:
        """Wait for the fit submitted last step (normally done by now); returns the ms waited."""
        if self._pending is None:
            return 0.0
        t0 = time.perf_counter()
        future, stamp = self._pending
        self._pending = None
        lat, self.fit_ms = future.result()
        self._result = (lat, stamp)
        return 1e3 * (time.perf_counter() - t0)

    def current(self, now_s: float, tracking: bool) -> Optional[LateralEstimate]:
        """The newest fit, unless localisation is not tracking or its frame is too old to act on."""
        if not tracking:
            return LateralEstimate.none("not localised")
        if self._result is None:
            return LateralEstimate.none("no fit yet")
        lat, stamp = self._result
        if stamp is not None and now_s - stamp > self.max_age_s:
            return LateralEstimate.none(f"fit of a frame {now_s - stamp:.2f} s old (limit {self.max_age_s:.2f} s)")
        return lat

    def age_s(self, now_s: float) -> Optional[float]:
        """How old the frame of the newest fit is."""
        stamp = self._result[1] if self._result is not None else None
        return now_s - stamp if stamp is not None else None

    def submit(self, now_s: float, feats, node: Optional[int], dx, dy, velocity, shifts,
               frame_stamp: Optional[float], experience: int = TAUGHT) -> None:
        """This step's fit (`feats` None without a new frame), started in the worker. `experience`: the view of
        `node` the frame matched (dx, dy composed to the taught view), measured through where it is a learned one."""
        if feats is not None:
            self._frames += 1
            if self._frames < self.every:
                feats = None  # coasts: this frame is not fitted
            else:
                self._frames = 0
        if feats is None:
            frame_stamp = self._result[1] if self._result is not None else None
        through_view = node is not None and feats is not None and experience != TAUGHT and self.views is not None
        # the view's partners are needed (and read) only until its structure is made
        partners = through_view and not self.estimator.has_view_structure(experience)
        window = {i: self.route.features(i) for i in self.estimator.nodes_needed(node, partners)} \
            if node is not None and feats is not None else None
        # read here, like the window: the worker never reads the route from its thread
        view = self.views.view_of_node(experience, partners) if through_view else None
        future = self._pool.submit(self._fit, now_s, feats, node, dx, dy, velocity, shifts, window, view)
        self._pending = (future, frame_stamp)

    def note_step(self, step_s: float) -> None:
        """The loop's step time (wall seconds): `every` follows its running mean against the period."""
        if not self.adapt:
            return
        self._step_s = step_s if self._step_s is None else 0.9 * self._step_s + 0.1 * step_s
        need = max(1, min(self.MAX_EVERY, math.ceil(self._step_s / self.period_s - 0.05)))
        if need != self.every:
            log.info("repeat: step %.0f ms against a %.0f ms period: the lateral offset is fitted on one frame "
                     "in %d", 1e3 * self._step_s, 1e3 * self.period_s, need)
            self.every = need

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class OdometryAlignment:
    """Odometry positions in the taught route's frame, for the geofence.

    The repeat may start anywhere, and odometry's origin and heading are not the route's. While the filter
    tracks, each step pairs the odometry position with the taught position at the estimated distance; a 2-D
    rigid fit (Kabsch) over those pairs maps odometry into the route frame. Until the pairs span
    `min_span_m` (and while not tracking) there is no position and the geofence is not checked. A vehicle that
    leaves the route shows up as odometry moving away from where the visual localisation says it is.

    A pair is taken only after the odometry has moved `min_step_m` since the last one: while the vehicle hovers
    the estimate may still drift along the route (odometry noise), and a pile of pairs that all put one spot on
    many places of the route would bend the fit."""

    def __init__(self, node_distances_m: np.ndarray, node_poses: np.ndarray, min_span_m: float = 4.0,
                 window: int = 400, min_step_m: float = 0.2):
        self.d = np.asarray(node_distances_m, float)
        self.xy = np.asarray(node_poses, float)[:, :2]
        self.min_span_m = min_span_m
        self.window = window
        self.min_step_m = min_step_m
        self._odo: list[np.ndarray] = []
        self._route: list[np.ndarray] = []

    def route_xy(self, distance_m: float) -> np.ndarray:
        return np.array([np.interp(distance_m, self.d, self.xy[:, 0]), np.interp(distance_m, self.d, self.xy[:, 1])])

    def position(self, tracking: bool, distance_m: float, odo_xy) -> Optional[tuple[float, float]]:
        p = np.asarray(odo_xy, float)[:2]
        if tracking and (not self._odo or np.linalg.norm(p - self._odo[-1]) >= self.min_step_m):
            self._odo.append(p)
            self._route.append(self.route_xy(distance_m))
            del self._odo[:-self.window], self._route[:-self.window]
        if len(self._odo) < 3:
            return None
        a, b = np.array(self._odo), np.array(self._route)
        if np.linalg.norm(a - a.mean(0), axis=1).max() < self.min_span_m / 2:
            return None
        ca, cb = a.mean(0), b.mean(0)
        u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
        r = (u @ vt).T
        if np.linalg.det(r) < 0:  # a reflection is never a valid alignment
            vt[-1] *= -1
            r = (u @ vt).T
        q = r @ (p - ca) + cb
        return float(q[0]), float(q[1])


def taught_height(route: RouteMap, reverse: bool) -> Optional[float]:
    """The height the route was taught at where a repeat starts on it (its last node flying back), from the
    pose each node stores; None for a route whose heights are not from the vehicle's own position (dead
    reckoning starts its z at zero in the air)."""
    if route.metadata.odometry_source == "dead_reckoning" or len(route) == 0:
        return None
    z = float(route.poses()[-1 if reverse else 0, 2])
    return -z if math.isfinite(z) else None


def _go_to_taught_height(vehicle: Vehicle, route: RouteMap, reverse: bool, cfg: Config, loop: FlightClock) -> None:
    """Before the flight proper: the height the route was taught at where it starts, inside the altitude band (the
    camera then sees what it saw; a start metres off the taught height reads a large dy and may never localise)."""
    height = taught_height(route, reverse)
    if height is None or vehicle.telemetry().position_ned_m is None:
        return  # a vehicle without a position taught heights from where its flight began, not from the ground
    band = cfg.safety
    if band.min_altitude_m is not None:
        height = max(height, band.min_altitude_m)
    if band.max_altitude_m is not None:
        height = min(height, band.max_altitude_m)
    reached = go_to_height(vehicle, height, loop, band.max_vertical_m_s, who="repeat")
    if reached is not None:
        log.info("repeat: at %.2f m, the height the route was taught at where it starts (%.2f m)", reached, height)


def repeat(vehicle: Vehicle, cfg: Config, route: RouteMap, *, log_path: Optional[Path] = None,
           takeoff: bool = True, max_seconds: Optional[float] = None, period_s: float = 0.05,
           backend: str = "sim", rng: Optional[np.random.Generator] = None,
           on_step: Optional[Callable[[StepInfo], None]] = None, requests=None, reverse: bool = False,
           start_on_switch: bool = False, learn: Optional[bool] = None) -> RepeatResult:
    """Repeat `route` on a connected `vehicle`. Stops at the end of the route, on a terminal safety action
    (land, hand back, pilot override), on Ctrl-C (hover, land) or after `max_seconds`. `reverse`: fly the route
    back to its start from wherever the vehicle is on it (its end is then the route's start).

    `requests` (optional, e.g. the console's PilotRequests): `pending()` is read every step; "land" lands and
    ends the flight, "take_over" sends hover once and stops commanding (no landing), "return" turns back and
    flies the route to its start; `done(request, outcome)` reports what the vehicle did.

    `start_on_switch` (MAVLink): instead of taking off, wait until the pilot, flying by hand, selects
    GUIDED/OFFBOARD or raises `mavlink.start_channel`; the pilot-override rules apply from then on.

    `learn` (default `experiences.learn`): add new views of the nodes passed at a confirmed fix to the route,
    kept only when the flight reaches the end of the route (tnr_air/route/learning.py)."""
    require_repeatable(route)
    extractor = create_extractor(cfg.features)
    route.check_compatible(RouteMetadata.from_setup(cfg, extractor))
    localizer = Localizer.for_route(route, cfg, rng)
    pf = localizer.pf
    profile = TaughtProfile.from_route(route, cfg.control.profile_window_m)
    controller = Controller(profile, cfg.camera.focal_x, cfg.camera.focal_y, cfg.control, kind=cfg.platform.kind,
                            min_turn_radius_m=getattr(vehicle, "min_turn_radius_m", None))  # a car's (ground/)
    loop = FlightClock(vehicle, period_s, max_seconds)
    ahead = ExtractAhead(extractor, cfg.features.extract_ahead, cfg.features.threads, real_time=not loop.simulated)
    lateral = LateralFit(LateralEstimator(route, cfg.camera, localizer.recognizer.hos, cfg.lateral), route,
                         cfg.safety.frame_timeout_s, period_s, adapt=not loop.simulated,
                         views=localizer.recognizer.views) \
        if controller.lateral_mode != "off" else None
    lat: Optional[LateralEstimate] = None
    safety = SafetyLayer.for_route(cfg.safety, route, kind=cfg.platform.kind, backend=backend)
    safety.set_reverse(reverse)
    turned_back_at = None
    # the geofence needs a position in the taught frame, which dead reckoning from an arbitrary start lacks
    odometry = create_odometry(cfg.odometry)
    clock = loop.clock
    flight_log = FlightLogWriter(log_path) if log_path else None
    learn = cfg.experiences.learn if learn is None else learn
    learner = Learner.open(route, localizer.recognizer, cfg.experiences,
                           Path(log_path).name if log_path else f"repeat {utc_now()}") if learn else None
    if flight_log:
        flight_log.route(route.distances, route.poses()[:, :2])

    route_length = float(route.distances[-1] - route.distances[0])
    frame_align = OdometryAlignment(route.distances, route.poses())
    last_cmd = VelocityCommand.zero()
    last_seq = None
    frame = None  # the frame the loop acts on (extracting ahead, the one before the newest)
    tracking = False  # as of the step before
    prev_odo = None
    reason, completed = "", False
    match_sim, dx, dy, n_cand, viewed = 0.0, None, None, 0, 0
    kept = 0  # experiences this flight added to the route
    true_path = []
    last_action: Optional[SafetyAction] = None
    acted_on = None  # the console request pending when the flight ended
    took_over = False  # the console's PILOT TAKES OVER (not the RC override) ended it
    stopped_by = None  # the signal that ended the flight
    try:
        # on the ground: refused without a camera; the network's first run and the stage-1 index are paid for
        # before the takeoff, so that the first step in the air is not seconds late
        localizer.recognizer.recognize(extractor.extract(first_frame(vehicle).image), top_k=1)
        if start_on_switch:
            vehicle.await_pilot_start(cfg.mavlink.start_channel, cfg.mavlink.start_channel_high_us)
        elif takeoff:
            vehicle.takeoff()
        if (start_on_switch or takeoff) and cfg.platform.kind == "uav":
            _go_to_taught_height(vehicle, route, reverse, cfg, loop)
        t_start = loop.start()
        while True:
            now = clock()
            t_step = time.perf_counter()
            over = loop.time_up(now)
            if over:
                reason = over
                break
            stage_ms = {}
            tel = vehicle.telemetry()
            odo = odometry.update(now, last_cmd, tel)
            if prev_odo is not None:  # flying back, the vehicle moves towards the start
                localizer.predict((odo.distance_m - prev_odo) * (-1.0 if reverse else 1.0))
            prev_odo = odo.distance_m
            newest = vehicle.latest_frame()
            fresh = newest is not None and newest.seq != last_seq
            if fresh:
                last_seq = newest.seq
            # ahead while the last estimate was not tracking: stage 1's long search beside the next extraction
            acted, feats, waited_ms = ahead.step(newest if fresh else None, ahead.wanted(tracking))
            new_frame = acted is not None
            if new_frame:
                frame = acted
            elif newest is None:
                frame = None  # no camera: the safety layer sees none
            if new_frame:
                located = localizer.step(feats)
                est, m = located.estimate, located.match
                n_cand = len(located.matches)
                match_sim, dx, dy = (m.similarity, m.dx, m.dy) if m is not None else (0.0, None, None)
                viewed = m.experience if m is not None else TAUGHT
                stage_ms = {"extract": waited_ms, "recognize": located.recognize_ms,
                            "filter": located.filter_ms}
            else:
                est = localizer.estimate()
            tracking = est.mode is LocalizationMode.TRACKING
            if lateral is not None:  # the fit of the step before, made while this frame was extracted
                stage_ms["lateral"] = lateral.collect()
                lat = lateral.current(now, tracking)
                lateral.submit(now, feats if new_frame else None, est.node_index if tracking else None, dx, dy,
                               known_velocity(tel, last_cmd),
                               {m.node: (m.dx, m.dy) for m in located.matches} if new_frame else None,
                               frame.stamp if new_frame else None,
                               viewed if new_frame and m is not None and tracking and m.node == est.node_index
                               else TAUGHT)
            t4 = time.perf_counter()
            position_xy = frame_align.position(tracking, est.distance_m, (odo.pose.x_m, odo.pose.y_m)) \
                if cfg.safety.geofence_m else None
            confirming = tracking and not est.confirmed
            ctrl = controller.command(est.distance_m, est.confidence, est.node_index, dx, dy, lat, reverse,
                                      confirming)
            decision = safety.step(SafetyInputs(
                now_s=now, command=ctrl.command, telemetry=tel,
                frame_stamp_s=frame.stamp if frame is not None else None, decision_stamp_s=now,
                localization_lost=not tracking, localization_unconfirmed=confirming,
                distance_m=est.distance_m if tracking else None,
                position_xy_m=position_xy))
            request = requests.pending() if requests is not None else None
            if getattr(request, "value", request) == "return":  # RETURN: not a stop; the flight turns back
                requests.done(request, _turn_back_outcome(reverse, decision, vehicle))
                request = None
                if not reverse and decision.action not in TERMINAL:
                    decision = dataclasses.replace(decision, turn_back=True)
            if request is not None:
                decision, applied = _with_request(decision, request)
                if decision.action in TERMINAL:
                    acted_on = request
                    took_over = applied and decision.action is SafetyAction.PILOT
            stage_ms["control"] = 1e3 * (time.perf_counter() - t4)
            last_action = decision.action
            if decision.sends_command:
                vehicle.send_velocity(decision.command)
                last_cmd = decision.command
            else:
                last_cmd = VelocityCommand.zero()
            frame_to_command_ms = 1e3 * (time.perf_counter() - ahead.handed_at) if new_frame else None
            truth = getattr(vehicle, "true_pose", None)
            true_pose = (truth.x_m, truth.y_m, truth.z_m, truth.yaw_rad) if truth is not None else None
            if true_pose is not None:
                true_path.append(true_pose[:2])
            event = None
            if learner is not None and new_frame:
                t5 = time.perf_counter()
                event = learner.step(est, m, feats, frame.image, lat.offset_m if lat is not None and lat.usable
                                     else None, lambda: known_conditions(vehicle, frame.image), located.matches)
                stage_ms["learn"] = 1e3 * (time.perf_counter() - t5)
            info = StepInfo(now - t_start, est.mode.value, est.distance_m, est.confidence, est.node_index,
                            match_sim, dx, dy, decision.command, decision.action.value, decision.reasons,
                            decision.clamped, n_cand, stage_ms, tel.battery_pct, tel.altitude_m, tel.link_ok,
                            pf.particles, true_pose, frame.image if new_frame else None, lat, reverse,
                            est.confirmed, now - frame.stamp if frame is not None else None,
                            lateral.age_s(now) if lateral is not None and lat is not None and lat.usable else None,
                            lateral.every if lateral is not None else 1, new_frame and located.global_search,
                            {**({"lateral fit": lateral.fit_ms} if lateral is not None and lateral.fit_ms else {}),
                             **({"extract": ahead.extract_ms} if ahead.ahead_last and new_frame else {})},
                            experience=viewed, learned=event.what if event else None,
                            frame_to_command_ms=frame_to_command_ms,
                            learned_experience=event.experience if event else None,
                            learned_score=event.score if event else None,
                            learned_tentative=event.tentative if event else None)
            loop.count_tick()
            if flight_log:
                jpeg = None
                if new_frame and frame.seq % flight_log.image_every == 0:
                    jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR),
                                        [cv2.IMWRITE_JPEG_QUALITY, 70])[1].tobytes()
                flight_log.step(info.record(), jpeg)
            if on_step is not None:
                on_step(info)
            if lateral is not None and new_frame:
                lateral.note_step(time.perf_counter() - t_step)
            if decision.turn_back and not reverse and decision.action not in TERMINAL:
                reverse, turned_back_at = True, loop.ticks
                safety.set_reverse(True)
                log.info("repeat: turning back along the route (%s)", "; ".join(decision.reasons) or "request")
                loop.pace(now)
                continue
            # reaching the end is success whatever the end action (hover, or a LAND decision)
            if any(r.startswith("end of the route") for r in decision.reasons):
                completed, reason = True, "end of the route"
                break
            if decision.action in TERMINAL:
                reason = "; ".join(decision.reasons) or decision.action.value
                break
            loop.pace(now)
    except KeyboardInterrupt as exc:
        reason, stopped_by = interrupted_reason(exc), signal_number(exc)
    finally:
        # after a hand-back or an override the autopilot or the pilot has the vehicle: command nothing, except
        # the one hover of a console take-over, so that the vehicle holds still while the pilot takes the sticks
        if last_action is SafetyAction.HAND_BACK:
            try:
                vehicle.hand_back(reason)
            except Exception:
                log.exception("repeat: handing the vehicle back failed")
        elif last_action is not SafetyAction.PILOT:
            end_action = cfg.safety.return_end_action if reverse else cfg.safety.end_action
            bring_to_rest(vehicle, land=not completed or end_action == "land", who="repeat")
        elif took_over:
            bring_to_rest(vehicle, land=False, who="repeat")
        if acted_on is not None:
            requests.done(acted_on, _outcome(vehicle, last_action, took_over))
        if flight_log:
            flight_log.close()
        if lateral is not None:
            lateral.close()
        ahead.close()
        final = pf.estimate()
        if learner is not None:  # kept only from a flight that reached the end of the route, knowing where it was
            try:
                kept = learner.finish(keep=completed and final.mode is LocalizationMode.TRACKING)
            except RouteError as exc:  # the route stays as it was; the pending rows go at the next open
                log.warning("repeat: could not finish learning: %s", exc)
    return RepeatResult(completed, reason, loop.ticks, loop.elapsed_s(), loop.loop_hz,
                        float(final.distance_m), route_length, true_path, reverse, turned_back_at,
                        stopped_by, last_action is SafetyAction.PILOT, final.mode.value, learner is not None,
                        kept, learner.dropped if learner else 0,
                        len(learner.matched) if learner else 0, learner.verdict[1] if learner else None,
                        bool(learner and learner.verdict[0] and kept))
