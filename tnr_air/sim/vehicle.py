"""Simulated vehicle dynamics: a multirotor taking body-frame velocity setpoints, a ground robot (skid-steer or a
car), wind gusts and a battery. Stepped with an explicit dt in simulated time; nothing here sleeps.

A ground robot steers one of two ways, as ArduPilot Rover's SITL models do (libraries/SITL/SIM_Rover.cpp):
`steering="skid"` turns on the spot (left and right wheels driven apart, a unicycle); `steering="ackermann"` (a
car, SITL's default `rover` model) turns only while it moves: its yaw rate is its speed times the curvature of its
steered wheels, at most 1 / `turn_radius_m` (SITL's turning circle of 1.8 m, Rover's TURN_RADIUS default 0.9 m).
Rover's rate controller steers for the yaw rate it is asked and reverses the steering when backing up
(libraries/AR_Motors/AP_MotorsUGV.cpp, output_regular), so an asked yaw rate keeps its sign in either direction
of travel, and at rest a car does not turn at all.

A velocity-controlled multirotor's own autopilot closes the velocity loop, so each axis follows its setpoint
as a first-order lag with a per-platform time constant; the lag is integrated exactly within a step, so the
result does not depend on dt. Wind pushes the vehicle by the share its autopilot does not reject.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, Optional

import numpy as np

from tnr_air.config import ConfigError
from tnr_air.values import Pose, VelocityCommand, wrap_angle

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class Dynamics:
    """Response and limits of one platform (metres, seconds, radians)."""

    kind: Literal["uav", "ground"] = "uav"
    time_constant_s: float = 0.35  # horizontal velocity lag
    vertical_time_constant_s: float = 0.3
    yaw_time_constant_s: float = 0.15
    max_speed_m_s: float = 2.0  # horizontal
    max_vertical_m_s: float = 1.0
    max_yaw_rate_rad_s: float = math.radians(90.0)
    velocity_noise_m_s: float = 0.0  # std of the velocity error (a slow random walk of the actual speed)
    yaw_rate_noise_rad_s: float = 0.0
    tilt_with_acceleration: bool = False  # pitch/roll the body (and camera) as a multirotor accelerates
    battery_minutes: float = 13.0  # time from 100 % to 0 % while flying / driving
    idle_drain: float = 0.05  # drain on the ground, relative to flying
    camera_height_m: float = 0.3  # ground robots: the camera's fixed height above the ground
    steering: Literal["skid", "ackermann"] = "skid"  # ground robots: turns on the spot, or only while moving
    turn_radius_m: float = 0.9  # ackermann: the tightest turn


PRESETS: dict[str, Dynamics] = {
    # DJI Tello: soft velocity response through its rc command, 100 cm/s at speed 100, ~13 min battery
    "tello": Dynamics("uav", 0.45, 0.35, 0.2, 1.0, 1.0, math.radians(100.0), battery_minutes=13.0),
    # PX4 / ArduPilot quadrotor in offboard / guided velocity control
    "px4": Dynamics("uav", 0.3, 0.3, 0.15, 5.0, 2.0, math.radians(60.0), battery_minutes=20.0),
    "ardupilot": Dynamics("uav", 0.35, 0.3, 0.2, 5.0, 2.0, math.radians(60.0), battery_minutes=20.0),
    # a small differential-drive robot
    "ground": Dynamics("ground", 0.25, 0.2, 0.15, 1.0, 0.0, math.radians(90.0), battery_minutes=120.0,
                       camera_height_m=0.3),
}


def preset(name: str) -> Dynamics:
    if name not in PRESETS:
        raise ConfigError(f"unknown vehicle preset {name!r}; choose one of {', '.join(sorted(PRESETS))}")
    return PRESETS[name]


@dataclass(frozen=True)
class WindConfig:
    """The `wind:` section: a mean wind plus gusts (an Ornstein-Uhlenbeck process per axis)."""

    north_m_s: float = 0.0
    east_m_s: float = 0.0
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    rejection: float = 0.85  # share of the wind the vehicle's own velocity loop cancels
    seed: int = 0

    def validate(self, key: str) -> None:
        if self.gust_std_m_s < 0:
            raise ConfigError(f"{key}.gust_std_m_s: must be >= 0")
        if self.gust_time_constant_s <= 0:
            raise ConfigError(f"{key}.gust_time_constant_s: must be positive")
        if not 0 <= self.rejection <= 1:
            raise ConfigError(f"{key}.rejection: must be in [0, 1]")


class Wind:
    """Wind velocity over time (world north/east, m/s)."""

    def __init__(self, cfg: WindConfig) -> None:
        self.cfg = cfg
        self._rng = np.random.default_rng(cfg.seed)
        self._gust = np.zeros(2)

    def step(self, dt_s: float) -> np.ndarray:
        c = self.cfg
        if c.gust_std_m_s > 0:
            a = math.exp(-dt_s / c.gust_time_constant_s)
            self._gust = a * self._gust + c.gust_std_m_s * math.sqrt(1 - a * a) * self._rng.standard_normal(2)
        return np.array([c.north_m_s, c.east_m_s]) + self._gust

    def push(self, dt_s: float) -> np.ndarray:
        """The part of the wind that moves the vehicle during this step."""
        return (1.0 - self.cfg.rejection) * self.step(dt_s)


class Battery:
    """Linear drain: full to empty in `minutes` of flight, `idle_drain` times slower when not flying."""

    def __init__(self, minutes: float, idle_drain: float, start_pct: float = 100.0) -> None:
        if minutes <= 0:
            raise ValueError("battery minutes must be positive")
        self.minutes = minutes
        self.idle_drain = idle_drain
        self.pct = float(start_pct)

    def step(self, dt_s: float, active: bool) -> float:
        rate = 100.0 / (self.minutes * 60.0) * (1.0 if active else self.idle_drain)
        self.pct = max(0.0, self.pct - rate * dt_s)
        return self.pct


def _lag(v0: float, target: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """First-order response over dt: the new value and the exact integral of the value over the step."""
    if tau_s <= 0:
        return target, target * dt_s
    a = math.exp(-dt_s / tau_s)
    return target + (v0 - target) * a, target * dt_s + (v0 - target) * tau_s * (1 - a)


@dataclass
class VehicleState:
    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    yaw_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    # actual velocity in the level body frame (forward, right, down) and yaw rate
    velocity_body: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate_rad_s: float = 0.0
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))


class VehicleModel:
    """A multirotor (kind "uav": forward, right, down, yaw rate) or a unicycle ground robot (kind
    "ground": forward and yaw rate only, camera at a fixed height)."""

    def __init__(self, dynamics: Dynamics, start: Pose, wind: Optional[WindConfig] = None, seed: int = 0,
                 ground_z_m: float = 0.0) -> None:
        self.dyn = dynamics
        self.ground_z_m = ground_z_m
        self.state = VehicleState(start.x_m, start.y_m, start.z_m, start.yaw_rad)
        if dynamics.kind == "ground":
            self.state.z_m = ground_z_m - dynamics.camera_height_m
        self.wind = Wind(wind) if wind is not None and dynamics.kind == "uav" else None
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros(4)

    @property
    def pose(self) -> Pose:
        s = self.state
        return Pose(s.x_m, s.y_m, s.z_m, s.yaw_rad, s.pitch_rad, s.roll_rad)

    @property
    def on_ground(self) -> bool:
        return self.dyn.kind == "uav" and self.state.z_m >= self.ground_z_m - 1e-6

    def clamp(self, cmd: VelocityCommand) -> np.ndarray:
        """The command limited to the platform: (forward, right, down, yaw rate)."""
        d = self.dyn
        f, r, dn, w = cmd.as_array()
        if not np.all(np.isfinite([f, r, dn, w])):
            raise ValueError(f"velocity command has a non-finite value: {cmd}")
        if d.kind == "ground":
            r, dn = 0.0, 0.0
        speed = math.hypot(f, r)
        if speed > d.max_speed_m_s:
            f, r = f * d.max_speed_m_s / speed, r * d.max_speed_m_s / speed
        dn = min(max(dn, -d.max_vertical_m_s), d.max_vertical_m_s)
        w = min(max(w, -d.max_yaw_rate_rad_s), d.max_yaw_rate_rad_s)
        return np.array([f, r, dn, w])

    def step(self, cmd: VelocityCommand, dt_s: float) -> None:
        if dt_s <= 0:
            raise ValueError(f"dt must be positive, got {dt_s}")
        d, s = self.dyn, self.state
        target = self.clamp(cmd)
        if d.velocity_noise_m_s > 0 or d.yaw_rate_noise_rad_s > 0:
            # the error is a random walk with a 2 s memory, like an autopilot's slowly wandering speed
            a = math.exp(-dt_s / 2.0)
            std = np.array([d.velocity_noise_m_s] * 3 + [d.yaw_rate_noise_rad_s])
            self._noise = a * self._noise + std * math.sqrt(1 - a * a) * self._rng.standard_normal(4)
            if d.kind == "ground":
                self._noise[1:3] = 0.0
            target = target + self._noise
        v0 = s.velocity_body.copy()
        taus = (d.time_constant_s, d.time_constant_s, d.vertical_time_constant_s)
        v1, disp = np.zeros(3), np.zeros(3)
        for k in range(3):
            v1[k], disp[k] = _lag(v0[k], target[k], taus[k], dt_s)
        if d.kind == "ground" and d.steering == "ackermann":
            target[3] = car_yaw_rate(target[3], float(v0[0]), d.turn_radius_m)
        w1, dyaw = _lag(s.yaw_rate_rad_s, target[3], d.yaw_time_constant_s, dt_s)
        yaw_mid = s.yaw_rad + 0.5 * dyaw  # the body displacement is rotated at the mid-step heading
        c, sn = math.cos(yaw_mid), math.sin(yaw_mid)
        dn_ = c * disp[0] - sn * disp[1]
        de_ = sn * disp[0] + c * disp[1]
        if self.wind is not None and not self.on_ground:
            push = self.wind.push(dt_s) * dt_s
            dn_, de_ = dn_ + push[0], de_ + push[1]
        s.x_m += dn_
        s.y_m += de_
        s.z_m += disp[2]
        if d.kind == "uav" and s.z_m > self.ground_z_m:  # the ground stops a descent
            s.z_m = self.ground_z_m
            v1[2] = min(v1[2], 0.0)
        s.yaw_rad = wrap_angle(s.yaw_rad + dyaw)
        if d.tilt_with_acceleration and d.kind == "uav":
            acc = (v1 - v0) / dt_s
            s.pitch_rad = -math.atan2(acc[0], GRAVITY_M_S2)  # nose down to speed up
            s.roll_rad = math.atan2(acc[1], GRAVITY_M_S2)
        s.velocity_body = v1
        s.yaw_rate_rad_s = w1
        c1, s1 = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        s.velocity_ned = np.array([c1 * v1[0] - s1 * v1[1], s1 * v1[0] + c1 * v1[1], v1[2]])

    def place(self, pose: Pose) -> None:
        """Put the vehicle at a pose, at rest."""
        self.state = VehicleState(pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.pitch_rad, pose.roll_rad)
        if self.dyn.kind == "ground":
            self.state.z_m = self.ground_z_m - self.dyn.camera_height_m


def car_yaw_rate(asked_rad_s: float, speed_m_s: float, turn_radius_m: float) -> float:
    """The yaw rate a car makes at `speed_m_s` when asked for `asked_rad_s`: the autopilot steers for the asked
    rate (steering reversed when backing up); the wheels bend the path at most to the turning radius."""
    if abs(speed_m_s) < 1e-3:
        return 0.0
    limit = 1.0 / turn_radius_m
    curvature = max(-limit, min(limit, asked_rad_s / speed_m_s))  # the steered wheels' curvature, 1/m
    return speed_m_s * curvature


def with_overrides(base: Dynamics, **changes) -> Dynamics:
    """`base` with the given fields replaced (None values are ignored)."""
    return replace(base, **{k: v for k, v in changes.items() if v is not None})
