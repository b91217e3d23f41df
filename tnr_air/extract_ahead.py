"""A camera frame's features, extracted in a worker thread while the repeat loop localises by the frame before
(`features.extract_ahead`).

While the repeat is not tracking, each frame's recognition searches the whole route (stage 1) and takes two to
three times the extraction; one after the other the loop then acts on half the camera's frames or fewer, exactly
when it needs the most. Extracting the next frame beside that search, on the other core, acts on more of them
(measured in real time, docs/measured.md: 60% against 56% quiet, 65% against 50% with a busy process beside it),
each acted on 43-51 ms later after its arrival; a vehicle not yet tracking holds or creeps. While tracking, the
recognition is short and the lateral fit already runs beside the loop: extracting ahead then gains no frames and
costs a step of latency, so `auto` extracts in the loop there. A simulated world waits for the loop, so there
it gains no frames either and would only act a step late: `auto` extracts in the loop in a simulation
(`always` extracts ahead there too). Each frame is acted on whole, in the order the frames came, and the safety
layer sees the stamp of the frame the step acts on: its frame timeout stays in charge of staleness.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Optional

from tnr_air.features.base import Extractor, Features
from tnr_air.values import Frame


class ExtractAhead:
    """`step(frame, ahead)` returns the frame to act on now and its features. In the loop: the new frame itself,
    extracted now. Ahead: the frame handed over at the step before (waited for if its extraction is not done
    yet), while the new one starts in the worker. From ahead back to the loop the handed-over frame is acted on
    and the new one dropped (the next step takes the newest); from the loop to ahead the first step has nothing
    to act on yet."""

    def __init__(self, extractor: Extractor, setting: str, threads: int, real_time: bool = True):
        self.extractor = extractor
        # auto: only in real time, where a second core can take the extraction, and only while not tracking
        self.setting = setting if setting != "auto" or (threads >= 2 and real_time) else "off"
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="extract-ahead") \
            if self.setting != "off" else None
        self._pending: Optional[tuple[Future, Frame, float]] = None  # with its frame and when it was handed over
        self.extract_ms: Optional[float] = None  # the extraction's own time for the frame returned last
        self.handed_at: Optional[float] = None  # perf_counter() when the frame returned last was handed over
        self.ahead_last = False  # whether the frame returned last was extracted ahead

    def wanted(self, tracking: bool) -> bool:
        """Whether this step extracts ahead: always with `always`, while not tracking with `auto`."""
        return self.setting == "always" or (self.setting == "auto" and not tracking)

    def _extract(self, frame: Frame) -> tuple[Features, float]:
        t0 = time.perf_counter()
        feats = self.extractor.extract(frame.image)
        return feats, 1e3 * (time.perf_counter() - t0)

    def step(self, frame: Optional[Frame], ahead: bool) -> tuple[Optional[Frame], Optional[Features], float]:
        """`frame`: this step's new frame (None without one). Returns (frame to act on, its features, ms the loop
        waited for them or spent extracting); (None, None, ms) when there is none this step. An extraction's
        error is raised here."""
        t0 = time.perf_counter()
        if self._pending is not None:
            future, acted, handed_at = self._pending
            self._pending = None
            feats, self.extract_ms = future.result()
            self.handed_at, self.ahead_last = handed_at, True
            if ahead and frame is not None:
                self._pending = (self._pool.submit(self._extract, frame), frame, time.perf_counter())
            return acted, feats, 1e3 * (time.perf_counter() - t0)
        if frame is None:
            return None, None, 0.0
        if ahead:
            self._pending = (self._pool.submit(self._extract, frame), frame, t0)
            return None, None, 1e3 * (time.perf_counter() - t0)
        self.handed_at, self.ahead_last = t0, False
        feats, self.extract_ms = self._extract(frame)
        return frame, feats, self.extract_ms

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
