"""When teaching captures a node: adaptive spacing along the route (SSM-Nav2).

Nodes are spaced by distance from odometry: `max_spacing_m` on straights, down to `min_spacing_m` in turns.
How much the route turns is the larger of two measures, each scaled to [0, 1]: the heading change over the
last `turn_window_m` metres against `turn_heading_change_for_min_deg`, and the yaw rate over the last
`yaw_rate_window_s` against `turn_rate_for_min_deg_s`. The spacing interpolates linearly between max and min
with it. A node is also captured after `max_heading_change_deg` of turning since the last one (a turn on the
spot covers no distance) and, when the caller supplies the image shift against the last node, when the view
has moved more than `max_image_shift_px`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Optional

from tnr_air.config import CaptureConfig
from tnr_air.values import wrap_angle

DISTANCE_STEP_M = 0.01  # resolution of the heading-over-distance history


@dataclass(frozen=True)
class CaptureSample:
    distance_m: float  # along the path, from odometry
    yaw_rad: float
    time_s: float
    image_shift_px: Optional[float] = None  # |shift| of the current view against the last node, if computed


@dataclass(frozen=True)
class CaptureDecision:
    capture: bool
    reason: str  # "first", "spacing", "heading", "image_shift", or "" when not capturing
    spacing_m: float  # the spacing in force at this sample
    turn: float  # how much the route turns here, 0 (straight) .. 1 (min spacing)


class CapturePolicy:
    """Feed it every odometry sample with `update`; it says when to capture and assumes the caller does.
    (Use `decide` and `mark_captured` separately when a capture can fail, e.g. no camera frame.)"""

    def __init__(self, cfg: CaptureConfig):
        self.cfg = cfg
        self._by_distance: deque[tuple[float, float]] = deque()  # (distance_m, unwrapped yaw)
        self._by_time: deque[tuple[float, float]] = deque()  # (time_s, unwrapped yaw)
        self._yaw_unwrapped = 0.0
        self._last_yaw_wrapped: Optional[float] = None
        self._last_sample: Optional[CaptureSample] = None
        self._node: Optional[tuple[float, float]] = None  # (distance_m, unwrapped yaw) of the last node

    def update(self, sample: CaptureSample) -> CaptureDecision:
        decision = self.decide(sample)
        if decision.capture:
            self.mark_captured(sample)
        return decision

    def decide(self, sample: CaptureSample) -> CaptureDecision:
        self._record(sample)
        turn = self.turn_intensity()
        cfg = self.cfg
        spacing = cfg.max_spacing_m - (cfg.max_spacing_m - cfg.min_spacing_m) * turn
        if self._node is None:
            return CaptureDecision(True, "first", spacing, turn)
        node_distance, node_yaw = self._node
        if sample.distance_m - node_distance >= spacing - 1e-9:
            return CaptureDecision(True, "spacing", spacing, turn)
        if cfg.max_heading_change_deg is not None and \
                abs(self._yaw_unwrapped - node_yaw) >= math.radians(cfg.max_heading_change_deg) - 1e-9:
            return CaptureDecision(True, "heading", spacing, turn)
        if cfg.max_image_shift_px is not None and sample.image_shift_px is not None and \
                abs(sample.image_shift_px) >= cfg.max_image_shift_px:
            return CaptureDecision(True, "image_shift", spacing, turn)
        return CaptureDecision(False, "", spacing, turn)

    def mark_captured(self, sample: CaptureSample) -> None:
        if self._last_sample is not sample:
            self._record(sample)
        self._node = (sample.distance_m, self._yaw_unwrapped)

    def turn_intensity(self) -> float:
        """0 on a straight, 1 in a turn sharp enough for the minimum spacing."""
        if self._last_sample is None:
            return 0.0
        cfg, now = self.cfg, self._last_sample
        yaw_back = _interpolate(self._by_distance, now.distance_m - cfg.turn_window_m)
        turn = abs(self._yaw_unwrapped - yaw_back) / math.radians(cfg.turn_heading_change_for_min_deg)
        if cfg.turn_rate_for_min_deg_s is not None:
            t_back = max(self._by_time[0][0], now.time_s - cfg.yaw_rate_window_s)
            if now.time_s - t_back > 1e-6:
                rate = abs(self._yaw_unwrapped - _interpolate(self._by_time, t_back)) / (now.time_s - t_back)
                turn = max(turn, rate / math.radians(cfg.turn_rate_for_min_deg_s))
        return min(1.0, turn)

    # -- internals ---------------------------------------------------------------------------------------------
    def _record(self, s: CaptureSample) -> None:
        for name in ("distance_m", "yaw_rad", "time_s"):
            if not math.isfinite(getattr(s, name)):
                raise ValueError(f"capture sample {name} is {getattr(s, name)!r}, not finite")
        if self._last_sample is not None:
            if s.distance_m < self._last_sample.distance_m - 1e-9:
                raise ValueError(f"capture: distance went backwards ({s.distance_m:.3f} m after "
                                 f"{self._last_sample.distance_m:.3f} m)")
            if s.time_s < self._last_sample.time_s:
                raise ValueError(f"capture: time went backwards ({s.time_s:.6f} s after "
                                 f"{self._last_sample.time_s:.6f} s)")
        if self._last_yaw_wrapped is not None:
            self._yaw_unwrapped += wrap_angle(s.yaw_rad - self._last_yaw_wrapped)
        else:
            self._yaw_unwrapped = s.yaw_rad
        self._last_yaw_wrapped = s.yaw_rad
        self._last_sample = s
        # yaw by distance, one entry per DISTANCE_STEP_M so hovering does not grow it; yaw by time for the rate
        if not self._by_distance or s.distance_m - self._by_distance[-1][0] >= DISTANCE_STEP_M:
            self._by_distance.append((s.distance_m, self._yaw_unwrapped))
        self._by_time.append((s.time_s, self._yaw_unwrapped))
        # keep one entry beyond each window so interpolation at its far end is possible
        while len(self._by_distance) > 2 and self._by_distance[1][0] <= s.distance_m - self.cfg.turn_window_m:
            self._by_distance.popleft()
        while len(self._by_time) > 2 and self._by_time[1][0] <= s.time_s - self.cfg.yaw_rate_window_s:
            self._by_time.popleft()


def _interpolate(history: deque, at: float) -> float:
    """Unwrapped yaw where the first column of `history` equals `at`, clamped to the history's span."""
    if at <= history[0][0]:
        return history[0][1]
    previous = history[0]
    for entry in history:
        if entry[0] >= at:
            span = entry[0] - previous[0]
            w = (at - previous[0]) / span if span > 0 else 1.0
            return previous[1] + w * (entry[1] - previous[1])
        previous = entry
    return history[-1][1]
