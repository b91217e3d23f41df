"""How late a camera's pictures arrive, measured from motion: while the vehicle yaws, the picture pans, and it
pans as late after the telemetry's yaw as the video lags.

The picture's yaw angle is the sum of the shifts between consecutive frames (OpenCV's phase correlation on small
grey images: a yaw to the right pans the scene to the left), the telemetry's is its unwrapped yaw; both are
resampled on one time grid and turned into rates over 0.3 s (samples stamped on arrival come in bursts, and rates
between neighbours a few ms apart are noise), and the lag is where the two rate series correlate best. It needs yawing in the recording (the preflight check's
yaw steps) and says so (None) when the correlation is too weak to trust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

GRID_S = 0.05  # resampling step of both series
RATE_WINDOW_S = 0.3  # yaw rates are angle differences over this long
WORK_WIDTH = 160  # frames are shrunk to this width before the phase correlation
MIN_CORRELATION = 0.6


@dataclass(frozen=True)
class LatencyMeasurement:
    latency_s: float  # how much later the picture shows a motion than the telemetry reports it
    correlation: float  # of the two yaw-rate series at that lag (1 = identical shapes)
    window_s: float  # length of the recording it was measured over
    frames: int


def shrink(image: np.ndarray) -> np.ndarray:
    """`image` resized to WORK_WIDTH wide (at least 8 rows), as the lag is measured on it."""
    h, w = image.shape[:2]
    return cv2.resize(image, (WORK_WIDTH, max(8, int(round(h * WORK_WIDTH / w)))), interpolation=cv2.INTER_AREA)


def image_yaw_angles(frames: Sequence[tuple[float, np.ndarray]], fx_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, yaw angle in rad since the first frame, positive right): the shifts between consecutive frames
    (stamp, RGB image), summed."""
    times, angles = [], []
    prev = None
    for stamp, image in frames:
        scale = WORK_WIDTH / image.shape[1]
        grey = cv2.cvtColor(shrink(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
        if prev is None:
            times.append(stamp)
            angles.append(0.0)
        elif stamp > prev[0]:
            (dx, _dy), _response = cv2.phaseCorrelate(prev[1], grey)
            # yawing right pans the scene left (dx < 0)
            times.append(stamp)
            angles.append(angles[-1] - math.atan(dx / scale / fx_px))
        else:
            continue
        prev = (stamp, grey)
    return np.array(times), np.array(angles)


def telemetry_yaw_angles(yaws: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, unwrapped yaw in rad) from (stamp, yaw) samples; repeated stamps are dropped."""
    times, angles = [], []
    for stamp, yaw in yaws:
        if times and stamp <= times[-1]:
            continue
        angles.append(yaw if not angles else angles[-1] + math.remainder(yaw - angles[-1], 2 * math.pi))
        times.append(stamp)
    return np.array(times), np.array(angles)


def _rates(at: np.ndarray, times: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Yaw rates at the instants `at`, each the angle's change over RATE_WINDOW_S around it: samples that
    arrive in bursts (stamped on arrival, a few ms apart) would give huge rates between neighbours, while the
    angles they reach are right."""
    h = RATE_WINDOW_S / 2
    return (np.interp(at + h, times, angles) - np.interp(at - h, times, angles)) / RATE_WINDOW_S


def measure_latency(frames: Sequence[tuple[float, np.ndarray]], yaws: Sequence[tuple[float, float]], fx_px: float,
                    max_lag_s: float = 5.0) -> Optional[LatencyMeasurement]:
    """The video's lag behind the telemetry, or None when the recording holds too little yawing to tell."""
    ti, ai = image_yaw_angles(frames, fx_px)
    tt, at = telemetry_yaw_angles(yaws)
    if ti.size < 10 or tt.size < 10:
        return None
    grid = np.arange(max(ti[0], tt[0]), ti[-1], GRID_S)
    if grid.size < 20:
        return None
    image = _rates(grid, ti, ai)
    best = None
    for lag in np.arange(0.0, max_lag_s + 1e-9, GRID_S):
        shifted = grid - lag  # what the telemetry said `lag` before each image
        keep = shifted >= tt[0]
        if keep.sum() < 20:
            break
        a, b = image[keep], _rates(shifted[keep], tt, at)
        if a.std() < 1e-6 or b.std() < 0.02:  # no yawing in this part of the recording
            continue
        c = float(np.corrcoef(a, b)[0, 1])
        if best is None or c > best[1]:
            best = (float(lag), c)
    if best is None or best[1] < MIN_CORRELATION:
        return None
    return LatencyMeasurement(best[0], best[1], float(grid[-1] - grid[0]), len(frames))


class LatencyTracker:
    """The video's lag measured on the go: the last `window_s` of small grey frames (by arrival time) and yaw
    samples, and every `every_s` a measurement over them in a thread of its own. `latency_s` is the newest
    confident measurement (None until one), so a stream whose lag grows in flight is seen as soon as the vehicle
    yaws (it does so in every turn, and correcting its heading)."""

    def __init__(self, fx_px: float, window_s: float = 20.0, every_s: float = 5.0, max_lag_s: float = 5.0):
        import threading
        from collections import deque

        self.fx_px = fx_px
        self.window_s = window_s
        self.every_s = every_s
        self.max_lag_s = max_lag_s
        self._frames: deque = deque()
        self._yaws: deque = deque()
        self._lock = threading.Lock()
        self._busy = threading.Event()
        self._last_t = 0.0
        self.latency_s: Optional[float] = None
        self.last: Optional[LatencyMeasurement] = None

    def add_frame(self, arrival_s: float, image: np.ndarray) -> None:
        small = shrink(image)
        with self._lock:
            self._frames.append((arrival_s, small))
            while self._frames and arrival_s - self._frames[0][0] > self.window_s:
                self._frames.popleft()
        if arrival_s - self._last_t >= self.every_s and not self._busy.is_set():
            self._last_t = arrival_s
            self._busy.set()
            import threading

            threading.Thread(target=self._measure, name="latency", daemon=True).start()

    def add_yaw(self, stamp_s: float, yaw_rad: float) -> None:
        with self._lock:
            self._yaws.append((stamp_s, yaw_rad))
            while self._yaws and stamp_s - self._yaws[0][0] > self.window_s + self.max_lag_s:
                self._yaws.popleft()

    def _measure(self) -> None:
        try:
            with self._lock:
                frames, yaws = list(self._frames), list(self._yaws)
            m = measure_latency(frames, yaws, self.fx_px, self.max_lag_s)
            if m is not None:
                self.last, self.latency_s = m, m.latency_s
        finally:
            self._busy.clear()
