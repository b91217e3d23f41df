"""A taught path in the horizontal plane, for measuring flights against it: distance from the path and
progress (arc length) along it."""

from __future__ import annotations

import math
from typing import Optional

import numpy as np


class PathRef:
    """A polyline in the horizontal plane: distance from it and arc length along it."""

    def __init__(self, xy: np.ndarray):
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6])
        self.xy = np.asarray(xy, float)[keep]
        seg = np.diff(self.xy, axis=0)
        self._seg = seg
        self._len2 = np.maximum((seg ** 2).sum(1), 1e-12)
        self.s = np.concatenate([[0.0], np.cumsum(np.sqrt(self._len2))])

    def project(self, p, around_m: Optional[float] = None, window_m: float = 5.0) -> tuple[float, float]:
        """(distance from the path, arc length of the nearest point). With `around_m`, only the part of the path
        within +-window_m of that arc length is searched: on a route that loops back over itself, the nearest
        point of the whole path may belong to another lap."""
        p = np.asarray(p, float)[:2]
        t = np.clip(((p - self.xy[:-1]) * self._seg).sum(1) / self._len2, 0, 1)
        closest = self.xy[:-1] + t[:, None] * self._seg
        d = np.linalg.norm(closest - p, axis=1)
        if around_m is not None:
            outside = (self.s[1:] < around_m - window_m) | (self.s[:-1] > around_m + window_m)
            d = np.where(outside, np.inf, d)
        i = int(np.argmin(d))
        return float(d[i]), float(self.s[i] + t[i] * math.sqrt(self._len2[i]))

    def signed_offset(self, p) -> float:
        """Distance from the path, positive to the right of its direction of travel (NED: x north, y east)."""
        p = np.asarray(p, float)[:2]
        t = np.clip(((p - self.xy[:-1]) * self._seg).sum(1) / self._len2, 0, 1)
        closest = self.xy[:-1] + t[:, None] * self._seg
        d = np.linalg.norm(closest - p, axis=1)
        i = int(np.argmin(d))
        direction = self._seg[i] / math.sqrt(self._len2[i])
        right = np.array([-direction[1], direction[0]])  # heading psi: forward (cos, sin), right (-sin, cos)
        return float((p - closest[i]) @ right)


class PathProgress:
    """The arc length along a path of a vehicle followed step by step: each step is projected onto the part of
    the path near the previous step's (continuity), so on a looped or self-crossing route the truth follows the
    vehicle's progress instead of jumping to the nearest point of another lap. The first step, with no history,
    takes the nearest point of the whole path."""

    def __init__(self, ref: PathRef, window_m: float = 5.0):
        self.ref = ref
        self.window_m = window_m
        self.s: Optional[float] = None

    def update(self, p) -> float:
        self.s = self.ref.project(p, self.s, self.window_m)[1]
        return self.s
