"""A scripted pilot: route segments (straight, turn, climb, hover) turned into velocity commands at a fixed dt,
and the path those commands trace (used to build the scene around the route and to place the repeat start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Literal, Optional, Sequence

import numpy as np

from tnr_air.config import ConfigError
from tnr_air.values import Pose, VelocityCommand, wrap_angle


@dataclass(frozen=True)
class Segment:
    """One piece of the taught route. Which keys apply depends on `type`:

    - straight: speed_m_s and one of distance_m / duration_s
    - turn: yaw_rate_deg_s (positive = right) and one of angle_deg / duration_s; speed_m_s (forward while
      turning, 0 = on the spot)
    - climb: climb_m_s (positive = up) and one of height_m / duration_s; speed_m_s optional
    - hover: duration_s
    """

    type: Literal["straight", "turn", "climb", "hover"]
    speed_m_s: float = 0.0
    distance_m: Optional[float] = None
    duration_s: Optional[float] = None
    yaw_rate_deg_s: Optional[float] = None
    angle_deg: Optional[float] = None
    climb_m_s: Optional[float] = None
    height_m: Optional[float] = None

    def validate(self, key: str) -> None:
        allowed = {"straight": {"speed_m_s", "distance_m", "duration_s"},
                   "turn": {"speed_m_s", "yaw_rate_deg_s", "angle_deg", "duration_s"},
                   "climb": {"speed_m_s", "climb_m_s", "height_m", "duration_s"},
                   "hover": {"duration_s"}}[self.type]
        for name in ("distance_m", "yaw_rate_deg_s", "angle_deg", "climb_m_s", "height_m"):
            if getattr(self, name) is not None and name not in allowed:
                raise ConfigError(f"{key}.{name}: not used by a {self.type} segment")
        if self.speed_m_s != 0 and "speed_m_s" not in allowed:
            raise ConfigError(f"{key}.speed_m_s: not used by a {self.type} segment")
        if self.speed_m_s < 0:
            raise ConfigError(f"{key}.speed_m_s: must be >= 0 (fly backwards by turning round)")
        if self.duration_s is not None and self.duration_s <= 0:
            raise ConfigError(f"{key}.duration_s: must be positive")

        def one_of(a: str, b: str) -> None:
            if (getattr(self, a) is None) == (getattr(self, b) is None):
                raise ConfigError(f"{key}: a {self.type} segment needs exactly one of {a}, {b}")

        if self.type == "straight":
            if self.speed_m_s <= 0:
                raise ConfigError(f"{key}.speed_m_s: a straight segment needs a positive speed")
            one_of("distance_m", "duration_s")
            if self.distance_m is not None and self.distance_m <= 0:
                raise ConfigError(f"{key}.distance_m: must be positive")
        elif self.type == "turn":
            if not self.yaw_rate_deg_s:
                raise ConfigError(f"{key}.yaw_rate_deg_s: a turn needs a non-zero yaw rate")
            one_of("angle_deg", "duration_s")
            if self.angle_deg is not None and self.angle_deg <= 0:
                raise ConfigError(f"{key}.angle_deg: must be positive (the sign of yaw_rate_deg_s gives the side)")
        elif self.type == "climb":
            if not self.climb_m_s:
                raise ConfigError(f"{key}.climb_m_s: a climb needs a non-zero rate (negative = descend)")
            one_of("height_m", "duration_s")
            if self.height_m is not None and self.height_m <= 0:
                raise ConfigError(f"{key}.height_m: must be positive (the sign of climb_m_s gives the way)")
        elif self.duration_s is None:
            raise ConfigError(f"{key}.duration_s: a hover needs a duration")

    def seconds(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        if self.type == "straight":
            return self.distance_m / self.speed_m_s
        if self.type == "turn":
            return abs(self.angle_deg / self.yaw_rate_deg_s)
        return abs(self.height_m / self.climb_m_s)

    def command(self) -> VelocityCommand:
        if self.type == "turn":
            return VelocityCommand(self.speed_m_s, 0.0, 0.0, math.radians(self.yaw_rate_deg_s))
        if self.type == "climb":
            return VelocityCommand(self.speed_m_s, 0.0, -self.climb_m_s, 0.0)
        if self.type == "hover":
            return VelocityCommand.zero()
        return VelocityCommand(self.speed_m_s, 0.0, 0.0, 0.0)


def route_seconds(route: Sequence[Segment]) -> float:
    return sum(s.seconds() for s in route)


def pilot_commands(route: Sequence[Segment], dt_s: float) -> Iterator[VelocityCommand]:
    """The scripted pilot's stick input: one command per control period of `dt_s` for the whole route.
    A segment's time is rounded to whole periods, with the rounding carried into the next segment."""
    if dt_s <= 0:
        raise ValueError(f"dt must be positive, got {dt_s}")
    t_end, emitted = 0.0, 0
    for seg in route:
        t_end += seg.seconds()
        cmd = seg.command()
        while (emitted + 0.5) * dt_s < t_end:
            emitted += 1
            yield cmd


def ideal_path(route: Sequence[Segment], start: Pose, step_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The path the commands trace with an instant response: (N, 3) NED points and (N,) headings (rad)."""
    pose = start
    pts, yaws = [pose.position], [pose.yaw_rad]
    for seg in route:
        cmd = seg.command()
        n = max(1, int(math.ceil(seg.seconds() / step_s)))
        dt = seg.seconds() / n
        for _ in range(n):
            # the mid-step heading makes arcs accurate
            half = pose.moved(yaw_rad=cmd.yaw_rate_rad_s * dt / 2)
            moved = half.moved(cmd.forward_m_s * dt, cmd.right_m_s * dt, cmd.down_m_s * dt,
                               cmd.yaw_rate_rad_s * dt / 2)
            pose = moved
            pts.append(pose.position)
            yaws.append(pose.yaw_rad)
    return np.array(pts), np.array(yaws)


def pose_along(path: np.ndarray, yaws: np.ndarray, fraction: float, lateral_m: float = 0.0,
               yaw_offset_rad: float = 0.0) -> Pose:
    """The pose at `fraction` of the path's horizontal length, moved `lateral_m` to the right of the path
    heading and turned by `yaw_offset_rad`."""
    seg = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise ValueError("the route has no horizontal length")
    target = min(max(fraction, 0.0), 1.0) * s[-1]
    i = int(min(np.searchsorted(s, target, side="right") - 1, len(seg) - 1))
    t = (target - s[i]) / max(seg[i], 1e-12)
    p = path[i] + t * (path[i + 1] - path[i])
    heading = wrap_angle(yaws[i] + t * wrap_angle(yaws[i + 1] - yaws[i]))
    base = Pose(float(p[0]), float(p[1]), float(p[2]), heading)
    return base.moved(right_m=lateral_m, yaw_rad=yaw_offset_rad)
