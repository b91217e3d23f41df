"""How late a camera's pictures arrive, measured from motion: while the vehicle yaws, the picture pans, and it
pans as late after the telemetry's yaw as the video lags.

The picture's yaw rate comes from the shift between consecutive frames (OpenCV's phase correlation on small grey
images: a yaw to the right pans the scene to the left), the telemetry's from its yaw angle; the lag is where the
two series, resampled on one time grid, correlate best. It needs yawing in the recording (the preflight check's
yaw steps) and says so (None) when the correlation is too weak to trust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

GRID_S = 0.05  # resampling step of both series
WORK_WIDTH = 160  # frames are shrunk to this width before the phase correlation
MIN_CORRELATION = 0.6


@dataclass(frozen=True)
class LatencyMeasurement:
    latency_s: float  # how much later the picture shows a motion than the telemetry reports it
    correlation: float  # of the two yaw-rate series at that lag (1 = identical shapes)
    window_s: float  # length of the recording it was measured over
    frames: int


def image_yaw_rates(frames: Sequence[tuple[float, np.ndarray]], fx_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(times, yaw rates in rad/s, positive right) between consecutive frames (stamp, RGB image)."""
    times, rates = [], []
    prev = None
    for stamp, image in frames:
        h, w = image.shape[:2]
        scale = WORK_WIDTH / w
        grey = cv2.resize(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), (WORK_WIDTH, max(8, int(round(h * scale)))),
                          interpolation=cv2.INTER_AREA).astype(np.float32)
        if prev is not None and stamp > prev[0]:
            (dx, _dy), _response = cv2.phaseCorrelate(prev[1], grey)
            # yawing right pans the scene left (dx < 0): yaw rate = -atan(dx / fx) per second
            times.append(0.5 * (stamp + prev[0]))
            rates.append(-math.atan(dx / scale / fx_px) / (stamp - prev[0]))
        prev = (stamp, grey)
    return np.array(times), np.array(rates)


def telemetry_yaw_rates(yaws: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """(times, yaw rates in rad/s) from (stamp, yaw) samples, unwrapped; repeated stamps are dropped."""
    t, rates = [], []
    for (t0, y0), (t1, y1) in zip(yaws[:-1], yaws[1:]):
        if t1 > t0:
            t.append(0.5 * (t0 + t1))
            rates.append(math.remainder(y1 - y0, 2 * math.pi) / (t1 - t0))
    return np.array(t), np.array(rates)


def measure_latency(frames: Sequence[tuple[float, np.ndarray]], yaws: Sequence[tuple[float, float]], fx_px: float,
                    max_lag_s: float = 5.0) -> Optional[LatencyMeasurement]:
    """The video's lag behind the telemetry, or None when the recording holds too little yawing to tell."""
    ti, ri = image_yaw_rates(frames, fx_px)
    tt, rt = telemetry_yaw_rates(yaws)
    if ti.size < 10 or tt.size < 10:
        return None
    grid = np.arange(max(ti[0], tt[0]), ti[-1], GRID_S)
    if grid.size < 20:
        return None
    image = np.interp(grid, ti, ri)
    best = None
    for lag in np.arange(0.0, max_lag_s + 1e-9, GRID_S):
        shifted = grid - lag  # what the telemetry said `lag` before each image
        keep = shifted >= tt[0]
        if keep.sum() < 20:
            break
        a, b = image[keep], np.interp(shifted[keep], tt, rt)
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
        h, w = image.shape[:2]
        small = cv2.resize(image, (WORK_WIDTH, max(8, int(round(h * WORK_WIDTH / w)))), interpolation=cv2.INTER_AREA)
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
