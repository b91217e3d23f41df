"""A taught path in the horizontal plane, for measuring flights against it: distance from the path and
progress (arc length) along it."""

from __future__ import annotations

import math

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

    def project(self, p) -> tuple[float, float]:
        """(distance from the path, arc length of the nearest point)."""
        p = np.asarray(p, float)[:2]
        t = np.clip(((p - self.xy[:-1]) * self._seg).sum(1) / self._len2, 0, 1)
        closest = self.xy[:-1] + t[:, None] * self._seg
        d = np.linalg.norm(closest - p, axis=1)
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
