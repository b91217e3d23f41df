"""The taught flight as functions of the distance along the route: forward speed, heading and altitude change per
metre, and the image shift expected between stored nodes.

Teaching recorded every command with the time and the distance travelled when it was sent. Each command is taken
to act from its own time and distance until the next command's. Running sums over the stream (built once, O(M))
give, at any distance, averages over a window of `window_m` metres in O(log M):
- forward speed: the distance-weighted mean of the commanded forward speed (hovering before the start, while the
  distance does not grow, weighs nothing, so the profile never says "stand still" where the pilot moved on);
- the leading and trailing hover is not part of the profile at all: a vehicle whose odometry creeps while it
  hovers (a real autopilot's position noise) adds distance with no motion commanded, and a profile that began
  there would say "0 m/s" at the start for ever. The profile spans the first to the last command that moves;
  queries before or after it read its ends;
- heading change per metre: the commanded yaw rate integrated over time, per metre travelled; a turn on the spot
  (heading changes while the distance does not) is spread over the window, so repeat flies it as a tight turn;
- altitude change per metre: the same for the commanded vertical speed (positive down, body FRD).
"""

from __future__ import annotations

import math

import numpy as np

# a command below these moves nothing (the pilot's hover, an RC stick at rest)
MOVING_M_S = 0.05
MOVING_RAD_S = 0.03


class TaughtProfile:
    """The taught command stream, indexed by distance along the route.

    command_distance_m (M,), command_time_s (M,): when and where each command was sent (non-decreasing).
    command_velocity (M, 4): forward, right, down (m/s, body FRD) and yaw rate (rad/s, positive right).
    node_distance_m (N,): the nodes' distances; node_shift_px (N, 2): each node's stored shift to the next node
    (dx, dy, pixels; NaN where none is stored), used by `expected_shift_px`."""

    def __init__(self, command_distance_m, command_time_s, command_velocity, node_distance_m,
                 node_shift_px=None, window_m: float = 1.0):
        d = np.asarray(command_distance_m, float).reshape(-1)
        t = np.asarray(command_time_s, float).reshape(-1)
        v = np.asarray(command_velocity, float)
        if v.ndim != 2 or v.shape != (d.size, 4) or t.size != d.size:
            raise ValueError(f"commands: expected distances (M,), times (M,) and velocities (M, 4), got "
                             f"{d.shape}, {t.shape} and {v.shape}")
        if d.size < 2:
            raise ValueError(f"the taught profile needs at least 2 commands, got {d.size}")
        for name, a in (("distance", d), ("time", t), ("velocity", v)):
            if not np.isfinite(a).all():
                raise ValueError(f"commands: a {name} is not finite")
        if (np.diff(d) < 0).any() or (np.diff(t) < 0).any():
            raise ValueError("commands: distances and times must not decrease")
        if not (window_m > 0 and math.isfinite(window_m)):
            raise ValueError(f"window_m is {window_m!r}, must be a positive number of metres")
        nodes = np.asarray(node_distance_m, float).reshape(-1)
        if nodes.size < 1 or not np.isfinite(nodes).all() or (np.diff(nodes) < 0).any():
            raise ValueError("node_distance_m: must be at least one finite, non-decreasing distance")
        shifts = (np.full((nodes.size, 2), np.nan) if node_shift_px is None
                  else np.asarray(node_shift_px, float).reshape(-1, 2))
        if shifts.shape[0] != nodes.size:
            raise ValueError(f"node_shift_px has {shifts.shape[0]} rows for {nodes.size} nodes")
        self.window_m = float(window_m)
        moving = np.flatnonzero((np.abs(v[:, :3]) > MOVING_M_S).any(axis=1) | (np.abs(v[:, 3]) > MOVING_RAD_S))
        # the distance span of the taught motion: from the first moving command to where the last one ended
        self.motion_start_m = float(d[moving[0]]) if moving.size else float(d[0])
        self.motion_end_m = float(d[min(moving[-1] + 1, d.size - 1)]) if moving.size else float(d[-1])
        self._d = d
        step_m = np.diff(d)
        step_s = np.diff(t)
        zero = np.zeros(1)
        # running integrals at each command, over the commands before it
        self._forward_m2_s = np.concatenate((zero, np.cumsum(v[:-1, 0] * step_m)))  # speed x distance
        self._heading_rad = np.concatenate((zero, np.cumsum(v[:-1, 3] * step_s)))
        self._down_m = np.concatenate((zero, np.cumsum(v[:-1, 2] * step_s)))
        self._nodes = nodes
        self._shifts = shifts

    @classmethod
    def from_route(cls, route, window_m: float = 1.0) -> "TaughtProfile":
        """From a RouteMap: its command stream, or the nodes' own commands when it holds fewer than 2."""
        nodes = list(route.nodes())
        log = route.commands()
        if len(log) >= 2:
            d, t, v = log.distance_m, log.time_s, log.velocity
        else:
            d = np.array([n.distance_m for n in nodes], float)
            t = np.array([n.time_s for n in nodes], float)
            v = np.array([n.command.as_array() for n in nodes], float).reshape(-1, 4)
        shifts = np.array([(n.shift_to_next.dx_px, n.shift_to_next.dy_px) if n.shift_to_next else (np.nan, np.nan)
                           for n in nodes], float).reshape(-1, 2)
        return cls(d, t, v, [n.distance_m for n in nodes], shifts, window_m)

    @property
    def start_m(self) -> float:
        return float(self._d[0])

    @property
    def end_m(self) -> float:
        return float(self._d[-1])

    def forward_m_s(self, distance_m: float) -> float:
        """Mean taught forward speed over the window around `distance_m`."""
        return self._per_metre(self._forward_m2_s, distance_m)

    def heading_rate_rad_m(self, distance_m: float) -> float:
        """Taught heading change per metre (curvature, positive = turning right) around `distance_m`."""
        return self._per_metre(self._heading_rad, distance_m)

    def down_rate_m_m(self, distance_m: float) -> float:
        """Taught downward change per metre travelled (negative: climbing) around `distance_m`."""
        return self._per_metre(self._down_m, distance_m)

    def expected_shift_px(self, distance_m: float, node_index: int) -> tuple[float, float]:
        """The shift (dx, dy) an image taken at `distance_m` on the taught path would have against node
        `node_index`, from the stored node-to-node shifts: the shift to the neighbouring node, scaled by how far
        towards it `distance_m` lies. (0, 0) where no shift is stored."""
        n = int(node_index)
        if not 0 <= n < self._nodes.size:
            raise ValueError(f"node_index {node_index} is not on the route (nodes 0..{self._nodes.size - 1})")
        offset_m = float(distance_m) - self._nodes[n]
        if offset_m >= 0 and n + 1 < self._nodes.size:
            segment, gap_m = n, self._nodes[n + 1] - self._nodes[n]
        elif offset_m < 0 and n > 0:
            segment, gap_m = n - 1, self._nodes[n] - self._nodes[n - 1]
        else:
            return 0.0, 0.0
        shift = self._shifts[segment]
        if gap_m <= 0 or not np.isfinite(shift).all():
            return 0.0, 0.0
        fraction = max(-1.0, min(1.0, offset_m / gap_m))
        return float(fraction * shift[0]), float(fraction * shift[1])

    def _per_metre(self, integral: np.ndarray, distance_m: float) -> float:
        """Change of `integral` per metre over a window of window_m around distance_m, kept inside the taught
        motion."""
        x = float(distance_m)
        if not math.isfinite(x):
            raise ValueError(f"distance_m is {distance_m!r}, not a finite distance")
        start, end = self.motion_start_m, self.motion_end_m
        if end - start <= 0:
            return 0.0
        width = min(self.window_m, end - start)
        a = min(max(x - width / 2, start), end - width)
        b = a + width
        ends = np.interp((a, b), self._d, integral)
        return float((ends[1] - ends[0]) / width)

