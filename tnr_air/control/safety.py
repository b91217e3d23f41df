"""The safety layer between the controller and the vehicle backend.

Each loop cycle the repeat loop hands in what it knows (`SafetyInputs`) and gets a `SafetyDecision`: the command
to send and what to do with it:

    FLY        send `command` (clamped to the platform limits and the altitude band)
    HOVER      send `command` (zero velocity): a UAV holds position
    STOP       the same for a ground robot (HOVER and LAND become STOP on kind "ground")
    LAND       call the vehicle's land() (once); send nothing else afterwards
    HAND_BACK  send nothing: stop commanding so that the autopilot's own failsafe (RTL, land) acts
    PILOT      send nothing, at once and for good (until reset()): the pilot has taken over

The rules, each with the action it asks for; the most severe action wins (PILOT > HAND_BACK > LAND >
HOVER/STOP > FLY) and every rule that fired is named in `reasons`:

    pilot override (telemetry.pilot_override)                   PILOT, latched until reset()
    low battery (battery_pct <= low_battery_pct)                low_battery_action: LAND or HAND_BACK, latched
    stale or invalid inputs: no telemetry, link lost, no camera
      frame for frame_timeout_s, command older than
      decision_timeout_s, no command or a non-finite one,
      a clock that is not finite or goes backwards              HOVER; LAND after stale_land_after_s
    localisation lost                                           HOVER; LAND after lost_land_after_s
    localisation not confirmed (a fix not yet flown on)         FLY, but the lost timer runs on: LAND
                                                                after lost_land_after_s unless confirmed
    geofence: farther than geofence_m from the taught path      HOVER for geofence_hover_s, then LAND (latched)
    end of the route (distance >= end - end_margin_m, on fresh
      inputs only: a stale camera cannot place it there)        end_action: HOVER or LAND, latched; "return":
                                                                HOVER and `turn_back` (fly the route back)
    otherwise                                                   FLY

Reverse (`set_reverse(True)`: flying the route back to its start, tail first): the layer applies as forwards,
mirrored. The end of the route is its start (distance <= start + end_margin_m; return_end_action: HOVER or
LAND), and the forward limits bound the backward speed (max_backward_m_s bounds any forward speed). With
link_lost_action "return", a link that comes back after a loss (before the landing) sets `turn_back`.

FLY commands are clamped to max_forward/backward/lateral/vertical speed and max yaw rate; inside the altitude
band vertical speed towards an edge is limited to (distance to the edge) / altitude_approach_s, and outside the
band the vehicle is commanded back in at altitude_recover_m_s. Every other action sends zero velocity. No input,
whatever its value (NaN, inf, None, any order), makes the layer emit a non-finite command or one outside the
limits. Time is passed in (`SafetyInputs.now_s`, monotonic seconds); the layer never reads a clock.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Literal, Optional

import numpy as np

from tnr_air.config import SafetyConfig
from tnr_air.control.geofence import RouteCorridor
from tnr_air.values import Telemetry, VelocityCommand


class SafetyAction(enum.Enum):
    FLY = "fly"
    HOVER = "hover"
    STOP = "stop"
    LAND = "land"
    HAND_BACK = "hand_back"
    PILOT = "pilot"


_SEVERITY = {SafetyAction.FLY: 0, SafetyAction.HOVER: 1, SafetyAction.STOP: 1, SafetyAction.LAND: 2,
             SafetyAction.HAND_BACK: 3, SafetyAction.PILOT: 4}


@dataclass(frozen=True)
class SafetyInputs:
    """What the loop knows this cycle. Leave out what it does not have (None)."""

    now_s: float  # monotonic seconds
    command: Optional[VelocityCommand] = None  # the controller's command
    telemetry: Optional[Telemetry] = None
    frame_stamp_s: Optional[float] = None  # capture time of the newest camera frame
    decision_stamp_s: Optional[float] = None  # when `command` was computed
    localization_lost: bool = False  # the filter is not TRACKING (initialising or lost)
    localization_unconfirmed: bool = False  # TRACKING on a fix not yet confirmed by flying on it
    distance_m: Optional[float] = None  # the filter's estimate along the route, while tracking
    position_xy_m: Optional[tuple[float, float]] = None  # horizontal position in the taught path's frame


@dataclass(frozen=True)
class SafetyDecision:
    command: VelocityCommand
    action: SafetyAction
    reasons: list[str] = field(default_factory=list)
    clamped: bool = False  # FLY: the controller's command was changed to fit the limits or the altitude band
    turn_back: bool = False  # fly the route back to its start from here (end_action or link_lost_action return)

    @property
    def sends_command(self) -> bool:
        """Whether the loop should send `command` to the vehicle this cycle."""
        return self.action in (SafetyAction.FLY, SafetyAction.HOVER, SafetyAction.STOP)


def clamp_command(cmd: VelocityCommand, cfg: SafetyConfig) -> VelocityCommand:
    """The platform's limits applied to a pilot's command (teaching, a baseline); NaN becomes 0."""
    def c(v: float, lo: float, hi: float) -> float:
        return min(max(v, lo), hi) if math.isfinite(v) else 0.0

    yaw = cfg.max_yaw_rate_rad_s
    return VelocityCommand(c(cmd.forward_m_s, -cfg.max_backward_m_s, cfg.max_forward_m_s),
                           c(cmd.right_m_s, -cfg.max_lateral_m_s, cfg.max_lateral_m_s),
                           c(cmd.down_m_s, -cfg.max_vertical_m_s, cfg.max_vertical_m_s),
                           c(cmd.yaw_rate_rad_s, -yaw, yaw))


def _finite(value) -> Optional[float]:
    """value as a float when it is a finite number, else None."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


class SafetyLayer:
    """`kind`: "uav" or "ground". `backend`: the vehicle backend's name, which decides low_battery_action "auto"
    (mavlink: hand_back, else land). `corridor`: the taught path for the geofence (None: no geofence).
    `route_end_m`: the distance of the route's last node (None: no end-of-route rule); `route_start_m`: its
    first node's (the end of a flight back; None: no such rule)."""

    def __init__(self, cfg: Optional[SafetyConfig] = None, *, kind: Literal["uav", "ground"] = "uav",
                 backend: str = "sim", corridor: Optional[RouteCorridor] = None,
                 route_end_m: Optional[float] = None, route_start_m: Optional[float] = None):
        if kind not in ("uav", "ground"):
            raise ValueError(f"kind is {kind!r}, must be 'uav' or 'ground'")
        for name, value in (("route_end_m", route_end_m), ("route_start_m", route_start_m)):
            if value is not None and _finite(value) is None:
                raise ValueError(f"{name} is {value!r}, not a finite distance")
        self.cfg = cfg if cfg is not None else SafetyConfig()
        self.kind = kind
        self.corridor = corridor
        self.route_end_m = route_end_m
        self.route_start_m = route_start_m
        self.reverse = False
        action = self.cfg.low_battery_action
        if action == "auto":
            action = "hand_back" if backend in ("mavlink", "mavsdk") else "land"
        self.low_battery_action = SafetyAction.HAND_BACK if action == "hand_back" else SafetyAction.LAND
        self.reset()

    @classmethod
    def for_route(cls, cfg: Optional[SafetyConfig], route, *, kind: Literal["uav", "ground"] = "uav",
                  backend: str = "sim") -> "SafetyLayer":
        """Geofence and route end from a RouteMap (node poses x, y and distances)."""
        poses = route.poses()
        corridor = RouteCorridor(poses[:, :2]) if len(poses) else None
        end = float(route.distances[-1]) if len(poses) else None
        start = float(route.distances[0]) if len(poses) else None
        return cls(cfg, kind=kind, backend=backend, corridor=corridor, route_end_m=end, route_start_m=start)

    def reset(self) -> None:
        """Back to the initial state: clears every latch (pilot override included) and timer."""
        self._last_now_s: Optional[float] = None
        self._latched: Optional[tuple[SafetyAction, str]] = None  # a terminal action and why
        self._stale_since_s: Optional[float] = None
        self._lost_since_s: Optional[float] = None
        self._outside = False
        self._outside_since_s: Optional[float] = None
        self._route_done = False
        self._link_down = False  # the link was lost and has not come back yet
        self._turn_back = False

    def set_reverse(self, reverse: bool) -> None:
        """Fly the route back to its start (True) or on to its end (False): the end rule and the forward/backward
        limits follow. The end of the route is found anew in the new direction."""
        self.reverse = bool(reverse)
        self._route_done = False
        self._turn_back = False

    def step(self, inputs: SafetyInputs) -> SafetyDecision:
        cfg = self.cfg
        reasons: list[str] = []
        now, clock_problem = self._clock(inputs.now_s)
        tel = inputs.telemetry if isinstance(inputs.telemetry, Telemetry) else None

        if (self._latched is not None and self._latched[0] is SafetyAction.PILOT) or \
                (tel is not None and bool(tel.pilot_override)):
            self._latched = (SafetyAction.PILOT, "pilot override: not commanding until reset")
            return self._stop(SafetyAction.PILOT, [self._latched[1]])

        fired: list[SafetyAction] = []
        if self._latched is not None:
            fired.append(self._latched[0])
            reasons.append(self._latched[1])

        # low battery: terminal
        battery = _finite(tel.battery_pct) if tel is not None else None
        if battery is not None and battery <= cfg.low_battery_pct:
            why = f"low battery {battery:.0f}% <= {cfg.low_battery_pct:.0f}%: {self.low_battery_action.value}"
            fired.append(self._latch(self.low_battery_action, why))
            reasons.append(why)

        self._link_return(tel, reasons)
        # stale or invalid inputs
        stale = ([clock_problem] if clock_problem else []) + self._stale_reasons(inputs, tel, now)
        if stale:
            reasons += stale
            fired.append(self._timed("_stale_since_s", now, cfg.stale_land_after_s, "stale inputs", reasons))
        else:
            self._stale_since_s = None

        # localisation
        if bool(inputs.localization_lost):
            reasons.append("localisation lost")
            fired.append(self._timed("_lost_since_s", now, cfg.lost_land_after_s, "localisation lost", reasons))
        elif bool(inputs.localization_unconfirmed) and self._lost_since_s is not None:
            # a fix flown on to confirm it does not stop the clock: a run of wrong fixes still ends in a landing
            reasons.append("localisation not confirmed")
            if self._timed("_lost_since_s", now, cfg.lost_land_after_s, "localisation lost", reasons) \
                    is SafetyAction.LAND:
                fired.append(SafetyAction.LAND)
        else:
            self._lost_since_s = None

        fired += self._geofence(inputs, now, reasons)
        if not stale:  # the end of the route is where localisation says it is: only on fresh inputs
            fired += self._route_end(inputs, reasons)

        action = max(fired, key=_SEVERITY.__getitem__, default=SafetyAction.FLY)
        turn_back, self._turn_back = self._turn_back, False
        if action is not SafetyAction.FLY:
            decision = self._stop(action, reasons)
            if turn_back and action in (SafetyAction.HOVER, SafetyAction.STOP):
                decision = dataclasses.replace(decision, turn_back=True)
            return decision
        command, clamped = self._limit(inputs.command, tel, reasons)
        return SafetyDecision(command, SafetyAction.FLY, list(dict.fromkeys(reasons)), clamped, turn_back)

    # -- rules -------------------------------------------------------------------------------------------------
    def _clock(self, now_s) -> tuple[Optional[float], Optional[str]]:
        """The time to run the timers on (now_s, or the last good time when now_s is not usable) and what is
        wrong with now_s, if anything."""
        now = _finite(now_s)
        if now is None:
            return self._last_now_s, f"clock invalid ({now_s!r})"
        if self._last_now_s is not None and now < self._last_now_s:
            return self._last_now_s, f"clock went backwards ({now:.3f} s after {self._last_now_s:.3f} s)"
        self._last_now_s = now
        return now, None

    def _stale_reasons(self, inputs: SafetyInputs, tel: Optional[Telemetry], now: Optional[float]) -> list[str]:
        cfg = self.cfg
        out = []
        if tel is None:
            out.append("no telemetry")
        elif not bool(tel.link_ok):
            out.append("link lost")
        for name, stamp, limit in (("camera frame", inputs.frame_stamp_s, cfg.frame_timeout_s),
                                   ("decision", inputs.decision_stamp_s, cfg.decision_timeout_s)):
            t = _finite(stamp)
            if t is None:
                out.append(f"no {name}")
            elif now is not None and now - t > limit:
                out.append(f"{name} {now - t:.2f} s old (limit {limit:.2f} s)")
        cmd = inputs.command
        if not isinstance(cmd, VelocityCommand):
            out.append("no command")
        elif any(_finite(v) is None for v in (cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yaw_rate_rad_s)):
            out.append("non-finite command")
        return out

    def _geofence(self, inputs: SafetyInputs, now: Optional[float], reasons: list[str]) -> list[SafetyAction]:
        cfg = self.cfg
        if cfg.geofence_m is None or self.corridor is None:
            return []
        if not self._outside:
            xy = inputs.position_xy_m
            x, y = (_finite(xy[0]), _finite(xy[1])) if isinstance(xy, (tuple, list)) and len(xy) == 2 \
                else (None, None)
            if x is None or y is None:
                reasons.append("no position: geofence not checked")
                return []
            off_m = self.corridor.distance_m(x, y)
            if off_m <= cfg.geofence_m:
                return []
            reasons.append(f"outside the geofence: {off_m:.1f} m from the taught path (limit {cfg.geofence_m:.1f} m)")
            self._outside = True
        # once outside, the hover-then-land sequence runs to its end even if the vehicle drifts back in
        if self._outside_since_s is None:
            self._outside_since_s = now
        since = self._outside_since_s
        if since is not None and now is not None and now - since >= cfg.geofence_hover_s:
            why = "geofence breached: land"
            reasons.append(why)
            return [self._latch(SafetyAction.LAND, why)]
        reasons.append("geofence breached: hover")
        return [SafetyAction.HOVER]

    def _route_end(self, inputs: SafetyInputs, reasons: list[str]) -> list[SafetyAction]:
        end = self.route_start_m if self.reverse else self.route_end_m
        if end is None:
            return []
        distance = _finite(inputs.distance_m)
        margin = self.cfg.end_margin_m
        if not self._route_done and distance is not None and \
                (distance <= end + margin if self.reverse else distance >= end - margin):
            self._route_done = True
            if not self.reverse and self.cfg.end_action == "return":
                self._turn_back = True
        if not self._route_done:
            return []
        if self.reverse:
            what, action = "end of the route (back at its start)", self.cfg.return_end_action
        else:
            what, action = "end of the route", self.cfg.end_action
        if action == "land":
            why = f"{what}: land"
            reasons.append(why)
            return [self._latch(SafetyAction.LAND, why)]
        reasons.append(f"{what}: {action}")
        return [SafetyAction.HOVER]

    def _link_return(self, tel: Optional[Telemetry], reasons: list[str]) -> None:
        """link_lost_action "return": the link came back after a loss, so turn back (once per loss)."""
        if tel is None:
            return
        if not bool(tel.link_ok):
            self._link_down = True
        elif self._link_down:
            self._link_down = False
            if self.cfg.link_lost_action == "return" and not self.reverse:
                self._turn_back = True
                reasons.append("link back after a loss: return along the route")

    def _timed(self, attr: str, now: Optional[float], land_after_s: Optional[float], what: str,
               reasons: list[str]) -> SafetyAction:
        """HOVER while a condition holds, LAND once it has held for land_after_s (None: never)."""
        since = getattr(self, attr)
        if since is None and now is not None:
            setattr(self, attr, now)
            since = now
        if land_after_s is not None and since is not None and now is not None and now - since >= land_after_s:
            why = f"{what} for {now - since:.1f} s: land"
            reasons.append(why)
            return self._latch(SafetyAction.LAND, why)
        return SafetyAction.HOVER

    def _latch(self, action: SafetyAction, why: str) -> SafetyAction:
        if self._latched is None or _SEVERITY[action] > _SEVERITY[self._latched[0]]:
            self._latched = (action, why)
        return action

    # -- output ------------------------------------------------------------------------------------------------
    def _stop(self, action: SafetyAction, reasons: list[str]) -> SafetyDecision:
        if self.kind == "ground" and action in (SafetyAction.HOVER, SafetyAction.LAND):
            action = SafetyAction.STOP
        return SafetyDecision(VelocityCommand.zero(), action, list(dict.fromkeys(reasons)), False)  # each once

    def _limit(self, cmd: VelocityCommand, tel: Optional[Telemetry],
               reasons: list[str]) -> tuple[VelocityCommand, bool]:
        """Clamp a finite command to the platform limits and the altitude band."""
        cfg = self.cfg
        wanted = np.array([cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yaw_rate_rad_s], float)
        back, ahead = (cfg.max_forward_m_s, cfg.max_backward_m_s) if self.reverse else \
            (cfg.max_backward_m_s, cfg.max_forward_m_s)  # flying back, the forward limit bounds the backward speed
        low = np.array([-back, -cfg.max_lateral_m_s, -cfg.max_vertical_m_s, -cfg.max_yaw_rate_rad_s])
        high = np.array([ahead, cfg.max_lateral_m_s, cfg.max_vertical_m_s, cfg.max_yaw_rate_rad_s])
        out = np.clip(wanted, low, high)
        if self.kind == "ground":
            out[2] = 0.0
        else:
            out[2] = self._altitude_band(out[2], tel, reasons)
        out = np.clip(out, low, high)  # a recovery speed above the vertical limit is cut to it too
        changed = out != wanted
        for name, i in (("forward", 0), ("lateral", 1), ("vertical", 2), ("yaw rate", 3)):
            if changed[i]:
                reasons.append(f"{name} {wanted[i]:.3g} clamped to {out[i]:.3g}")
        return VelocityCommand(*map(float, out)), bool(changed.any())

    def _altitude_band(self, down_m_s: float, tel: Optional[Telemetry], reasons: list[str]) -> float:
        cfg = self.cfg
        if cfg.min_altitude_m is None and cfg.max_altitude_m is None:
            return down_m_s
        altitude = _finite(tel.altitude_m) if tel is not None else None
        if altitude is None:
            reasons.append("no altitude: altitude band not enforced")
            return down_m_s
        if cfg.min_altitude_m is not None:
            room_m = altitude - cfg.min_altitude_m
            if room_m < 0:
                reasons.append(f"below the altitude floor {cfg.min_altitude_m:.2f} m: climbing back")
                down_m_s = min(down_m_s, -cfg.altitude_recover_m_s)
            else:
                down_m_s = min(down_m_s, room_m / cfg.altitude_approach_s)
        if cfg.max_altitude_m is not None:
            room_m = cfg.max_altitude_m - altitude
            if room_m < 0:
                reasons.append(f"above the altitude ceiling {cfg.max_altitude_m:.2f} m: descending")
                down_m_s = max(down_m_s, cfg.altitude_recover_m_s)
            else:
                down_m_s = max(down_m_s, -room_m / cfg.altitude_approach_s)
        return down_m_s
