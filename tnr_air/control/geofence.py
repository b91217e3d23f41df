"""Horizontal distance from the taught path (the polyline through the nodes' x, y), for the geofence.

The segments are grouped in chunks of CHUNK_SEGMENTS with a bounding box each (built once). A query computes the
distance to every box (N / CHUNK_SEGMENTS values) and the exact distance only to the segments of the chunks
that can hold the nearest point, so a long route costs little per frame. The result does not depend on the
localisation estimate: a wrong estimate must not move the fence.
"""

from __future__ import annotations

import math

import numpy as np

CHUNK_SEGMENTS = 64


class RouteCorridor:
    """`xy_m` (N, 2): the taught path's horizontal positions in metres, in the frame positions are given in."""

    def __init__(self, xy_m):
        xy = np.asarray(xy_m, float)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1:
            raise ValueError(f"xy_m must be an (N, 2) array of at least one point, got shape {xy.shape}")
        if not np.isfinite(xy).all():
            raise ValueError(f"xy_m: point {int(np.flatnonzero(~np.isfinite(xy).all(axis=1))[0])} is not finite")
        if xy.shape[0] == 1:
            xy = np.vstack((xy, xy))  # one point: a zero-length segment
        self._a = xy[:-1]
        self._b = xy[1:]
        n_chunks = -(-self._a.shape[0] // CHUNK_SEGMENTS)
        pad = n_chunks * CHUNK_SEGMENTS - self._a.shape[0]
        ends = np.concatenate((self._a, self._b), axis=1)  # (S, 4): ax, ay, bx, by
        ends = np.concatenate((ends, np.repeat(ends[-1:], pad, axis=0))).reshape(n_chunks, CHUNK_SEGMENTS, 4)
        self._box_min = np.minimum(ends[..., :2].min(axis=1), ends[..., 2:].min(axis=1))  # (C, 2)
        self._box_max = np.maximum(ends[..., :2].max(axis=1), ends[..., 2:].max(axis=1))

    def distance_m(self, x_m: float, y_m: float) -> float:
        """Distance from (x_m, y_m) to the nearest point of the path."""
        p = np.array((x_m, y_m), float)
        if not np.isfinite(p).all():
            raise ValueError(f"position ({x_m!r}, {y_m!r}) is not finite")
        # a position some 1e154 m away overflows the squares: infinitely far is the right answer (outside)
        with np.errstate(over="ignore", invalid="ignore"):
            gap = np.maximum(np.maximum(self._box_min - p, p - self._box_max), 0.0)
            lower = np.hypot(gap[:, 0], gap[:, 1])  # no point of chunk c is nearer than lower[c]
            best = self._chunk_distance(p, np.array([int(np.argmin(lower))]))
            rest = np.flatnonzero(lower < best)
            if rest.size:
                best = min(best, self._chunk_distance(p, rest))
        return best

    def _chunk_distance(self, p: np.ndarray, chunks: np.ndarray) -> float:
        index = (chunks[:, None] * CHUNK_SEGMENTS + np.arange(CHUNK_SEGMENTS)).reshape(-1)
        index = index[index < self._a.shape[0]]
        a, b = self._a[index], self._b[index]
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        t = np.where(length2 > 0, np.einsum("ij,ij->i", p - a, ab) / np.where(length2 > 0, length2, 1.0), 0.0)
        nearest = a + np.clip(t, 0.0, 1.0)[:, None] * ab
        return float(math.sqrt(np.min(np.einsum("ij,ij->i", p - nearest, p - nearest))))
