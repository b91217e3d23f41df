"""Scenarios: one YAML file says which world, camera, vehicle, route, repeat start, lighting, wind and faults.

Loaded with the same rules as the platform config (tnr_air/config.py): an unknown key, a missing required
key or a bad value raises `ConfigError` naming the key. Packaged scenarios live in tnr_air/sim/scenarios/;
`load_scenario("default")` finds them by name, anything else is read as a path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import yaml

from tnr_air.config import CameraConfig, ConfigError, from_dict
from tnr_air.sim.lighting import Lighting
from tnr_air.sim.pilot import Segment, ideal_path, pilot_commands, pose_along, route_seconds
from tnr_air.sim.scenes import SceneConfig, build_world
from tnr_air.sim.vehicle import Dynamics, WindConfig, preset, with_overrides
from tnr_air.sim.world import World
from tnr_air.values import Pose

SCENARIO_DIR = Path(__file__).parent / "scenarios"


@dataclass(frozen=True)
class StartConfig:
    """Where the teach flight starts: on the ground below (x, y), taking off to `altitude_m`."""

    x_m: float = 0.0
    y_m: float = 0.0
    altitude_m: float = 1.5
    yaw_deg: float = 0.0

    def validate(self, key: str) -> None:
        if not 0 < self.altitude_m <= 100:
            raise ConfigError(f"{key}.altitude_m: must be in (0, 100]")

    def pose(self) -> Pose:
        return Pose(self.x_m, self.y_m, -self.altitude_m, math.radians(self.yaw_deg))


@dataclass(frozen=True)
class RepeatStartConfig:
    """Where the repeat flight starts, relative to the taught path."""

    along_fraction: float = 0.5  # of the taught path's length
    lateral_m: float = 0.3  # to the right of the path
    yaw_offset_deg: float = 0.0  # positive = turned right
    altitude_offset_m: float = 0.0  # positive = higher

    def validate(self, key: str) -> None:
        if not 0 <= self.along_fraction <= 1:
            raise ConfigError(f"{key}.along_fraction: must be in [0, 1]")


@dataclass(frozen=True)
class VehicleConfig:
    """`preset` gives the platform's response and limits; any other key given overrides the preset's."""

    preset: Literal["tello", "px4", "ardupilot", "ground"] = "tello"
    time_constant_s: Optional[float] = None
    vertical_time_constant_s: Optional[float] = None
    yaw_time_constant_s: Optional[float] = None
    max_speed_m_s: Optional[float] = None
    max_vertical_m_s: Optional[float] = None
    max_yaw_rate_deg_s: Optional[float] = None
    velocity_noise_m_s: Optional[float] = None
    yaw_rate_noise_deg_s: Optional[float] = None
    tilt_with_acceleration: Optional[bool] = None
    battery_minutes: Optional[float] = None
    start_battery_pct: float = 100.0
    camera_height_m: Optional[float] = None
    steering: Optional[Literal["skid", "ackermann"]] = None  # ground: skid-steer (the preset's) or a car
    turn_radius_m: Optional[float] = None  # ackermann: the tightest turn (default 0.9 m)
    reports_velocity: bool = True  # telemetry carries the velocity (Tello and MAVLink do)
    reports_position: bool = False  # telemetry carries a position (MAVLink with a position source)
    seed: int = 0  # noise of the velocity response

    def validate(self, key: str) -> None:
        for name in ("time_constant_s", "vertical_time_constant_s", "yaw_time_constant_s", "max_speed_m_s",
                     "max_yaw_rate_deg_s", "battery_minutes", "camera_height_m", "turn_radius_m"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                raise ConfigError(f"{key}.{name}: must be positive")
        for name in ("max_vertical_m_s", "velocity_noise_m_s", "yaw_rate_noise_deg_s"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ConfigError(f"{key}.{name}: must be >= 0")
        if not 0 < self.start_battery_pct <= 100:
            raise ConfigError(f"{key}.start_battery_pct: must be in (0, 100]")

    def dynamics(self) -> Dynamics:
        def rad(v: Optional[float]) -> Optional[float]:
            return None if v is None else math.radians(v)

        return with_overrides(preset(self.preset), time_constant_s=self.time_constant_s,
                              vertical_time_constant_s=self.vertical_time_constant_s,
                              yaw_time_constant_s=self.yaw_time_constant_s, max_speed_m_s=self.max_speed_m_s,
                              max_vertical_m_s=self.max_vertical_m_s,
                              max_yaw_rate_rad_s=rad(self.max_yaw_rate_deg_s),
                              velocity_noise_m_s=self.velocity_noise_m_s,
                              yaw_rate_noise_rad_s=rad(self.yaw_rate_noise_deg_s),
                              tilt_with_acceleration=self.tilt_with_acceleration,
                              battery_minutes=self.battery_minutes, camera_height_m=self.camera_height_m,
                              steering=self.steering, turn_radius_m=self.turn_radius_m)


FAULT_KINDS = ("drop", "black", "freeze", "none", "link_loss")


@dataclass(frozen=True)
class FaultEvent:
    """A fault over a window of simulated time.

    drop: no new frames (latest_frame keeps returning the last one); black: frames are black;
    freeze: frames keep coming with new stamps but the same picture; none: latest_frame returns None;
    link_loss: telemetry says the link is down and velocity commands are not obeyed (the vehicle hovers).
    """

    kind: Literal["drop", "black", "freeze", "none", "link_loss"]
    start_s: float
    duration_s: float

    def validate(self, key: str) -> None:
        if self.start_s < 0:
            raise ConfigError(f"{key}.start_s: must be >= 0")
        if self.duration_s <= 0:
            raise ConfigError(f"{key}.duration_s: must be positive")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class FaultConfig:
    drop_rate: float = 0.0  # chance that a new frame is lost (the previous one is returned again)
    black_rate: float = 0.0  # chance that a new frame is black
    events: tuple[FaultEvent, ...] = ()
    seed: int = 0

    def validate(self, key: str) -> None:
        for name in ("drop_rate", "black_rate"):
            if not 0 <= getattr(self, name) < 1:
                raise ConfigError(f"{key}.{name}: must be in [0, 1)")


@dataclass(frozen=True)
class Scenario:
    name: str
    route: tuple[Segment, ...]
    description: str = ""
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    start: StartConfig = field(default_factory=StartConfig)
    repeat: RepeatStartConfig = field(default_factory=RepeatStartConfig)
    lighting: Lighting = field(default_factory=Lighting)
    wind: WindConfig = field(default_factory=WindConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    control_period_s: float = 0.05  # each send_velocity advances the simulated clock by this much
    camera_period_s: float = 1 / 30  # a new frame at most this often (simulated time)

    def validate(self, key: str) -> None:
        if not self.route:
            raise ConfigError(f"{key}.route: needs at least one segment")
        if not 0 < self.control_period_s <= 1:
            raise ConfigError(f"{key}.control_period_s: must be in (0, 1]")
        if not 0 < self.camera_period_s <= 1:
            raise ConfigError(f"{key}.camera_period_s: must be in (0, 1]")
        if self.scene.kind == "corridor" and self.vehicle.preset != "ground" and self.start.altitude_m >= \
                self.scene.corridor_height_m:
            raise ConfigError(f"{key}.start.altitude_m: above the corridor's ceiling")

    # --- derived ------------------------------------------------------------------------------------------

    def taught_path(self, step_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """The route's path with an instant response: (N, 3) NED points and (N,) headings in radians."""
        start = self.start.pose()
        if self.vehicle.preset == "ground":
            start = Pose(start.x_m, start.y_m, -self.vehicle.dynamics().camera_height_m, start.yaw_rad)
        return ideal_path(self.route, start, step_s)

    def repeat_start_pose(self) -> Pose:
        """The pose (in the air) the repeat flight starts from."""
        path, yaws = self.taught_path()
        r = self.repeat
        p = pose_along(path, yaws, r.along_fraction, r.lateral_m, math.radians(r.yaw_offset_deg))
        return Pose(p.x_m, p.y_m, p.z_m - r.altitude_offset_m, p.yaw_rad)

    def pilot(self, dt_s: Optional[float] = None):
        """The scripted pilot's commands for the teach flight, one per control period."""
        return pilot_commands(self.route, dt_s or self.control_period_s)

    def route_seconds(self) -> float:
        return route_seconds(self.route)

    def build_world(self) -> World:
        return build_world(self.scene, self.taught_path()[0])


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def scenario_from_dict(data: dict, source: str = "scenario") -> Scenario:
    try:
        return from_dict(Scenario, data)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A packaged scenario by name (see `scenario_names()`), or a YAML file by path."""
    p = Path(name_or_path)
    if not p.suffix and (SCENARIO_DIR / f"{p.name}.yaml").is_file() and not p.is_file():
        p = SCENARIO_DIR / f"{p.name}.yaml"
    if not p.is_file():
        raise ConfigError(f"{name_or_path}: no such scenario file or packaged scenario "
                          f"(packaged: {', '.join(scenario_names())})")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level")
    return scenario_from_dict(data, str(p))
