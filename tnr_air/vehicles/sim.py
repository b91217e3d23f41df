"""The `sim` backend: a simulated vehicle flying in a rendered world, on a simulated clock.

Clock: every `send_velocity` advances simulated time by the scenario's `control_period_s` (default 0.05 s),
as if the caller's loop ran at exactly that rate; `step(dt)` advances it explicitly (set
`auto_step=False` to drive the clock only with `step`). Nothing sleeps, so a closed loop runs as fast as
the renderer and the caller allow. Frame stamps and telemetry stamps are simulated seconds (`clock()`), not
time.monotonic().

Frames are rendered on demand, at the current true pose and lighting, at most once per `camera_period_s`
of simulated time. Faults from the scenario (frame drops, black frames, frozen frames, no frames, link
loss) are applied by simulated time. The true pose is always available as `true_pose` for tests and
benchmarks; telemetry reports only what the real platform would (see VehicleConfig.reports_*).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from tnr_air.config import CameraConfig
from tnr_air.sim.geometry import PinholeCamera
from tnr_air.sim.lighting import Lighting
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenario import Scenario, load_scenario
from tnr_air.sim.vehicle import Battery, VehicleModel
from tnr_air.sim.world import World
from tnr_air.values import Frame, Pose, Telemetry, VelocityCommand
from tnr_air.vehicles.base import Vehicle, VehicleError

log = logging.getLogger(__name__)

TAKEOFF_CLIMB_M_S = 0.8
LAND_DESCENT_M_S = 0.6


class SimVehicle(Vehicle):
    name = "sim"

    def __init__(self, scenario: Scenario | str | Path = "default", start: str | Pose = "teach",
                 world: Optional[World] = None, camera: Optional[CameraConfig] = None,
                 lighting: Optional[Lighting] = None, auto_step: bool = True) -> None:
        """`start` is "teach" (the scenario's start), "repeat" (its repeat start) or a Pose; the vehicle
        begins on the ground below it and `takeoff()` climbs to its altitude. `world` reuses a built world
        (building one takes a second or two)."""
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.dynamics = self.scenario.vehicle.dynamics()
        self.kind = self.dynamics.kind
        if isinstance(start, Pose):
            self.start_pose = start
        elif start == "teach":
            self.start_pose = self.scenario.start.pose()
        elif start == "repeat":
            self.start_pose = self.scenario.repeat_start_pose()
        else:
            raise ValueError(f"start must be 'teach', 'repeat' or a Pose, got {start!r}")
        self.camera_config = camera or self.scenario.camera
        self.camera = PinholeCamera.from_config(self.camera_config)
        self.lighting = lighting or self.scenario.lighting
        self.auto_step = auto_step
        self._world = world
        self._renderer: Optional[Renderer] = None
        ground = Pose(self.start_pose.x_m, self.start_pose.y_m, 0.0, self.start_pose.yaw_rad)
        self.model = VehicleModel(self.dynamics, ground, self.scenario.wind, self.scenario.vehicle.seed)
        self.battery = Battery(self.dynamics.battery_minutes, self.dynamics.idle_drain,
                               self.scenario.vehicle.start_battery_pct)
        self._origin = ground.position  # telemetry positions are relative to the takeoff point
        self._t = 0.0
        self._cmd = VelocityCommand.zero()
        self._connected = False
        self._armed = False
        self._flying = False
        self._frame: Optional[Frame] = None
        self._frame_t = -math.inf
        self._seq = 0
        self._fault_rng = np.random.default_rng(self.scenario.faults.seed)

    # --- Vehicle interface ------------------------------------------------------------------------------

    def connect(self) -> None:
        if self._world is None:
            self._world = self.scenario.build_world()
        self._renderer = Renderer(self._world, self.camera)
        self._connected = True
        log.info("sim: connected (scenario %s, %s world)", self.scenario.name, self._world.name)

    def close(self) -> None:
        self._connected = False

    def arm(self) -> None:
        self._require_connected()
        self._armed = True

    def takeoff(self, height_m: float | None = None) -> None:
        """Climb to `height_m` (default: the start pose's altitude) in simulated time."""
        self._require_connected()
        if self.kind == "ground":
            self._armed = True
            return
        target_m = height_m if height_m is not None else self.start_pose.altitude_m
        if target_m <= 0:
            raise VehicleError(f"takeoff height must be positive, got {target_m}")
        if self.battery.pct <= 0:
            raise VehicleError("battery empty: takeoff refused")
        self._armed = True
        self._flying = True
        dt = self.scenario.control_period_s
        deadline = self._t + 2.0 * target_m / TAKEOFF_CLIMB_M_S + 5.0
        # climb under a P-loop on altitude until level and still, as an autopilot's takeoff does
        while self._t < deadline:
            err = target_m - self.model.pose.altitude_m
            if abs(err) < 0.01 and np.linalg.norm(self.model.state.velocity_body) < 0.02:
                break
            climb = min(max(1.5 * err, -TAKEOFF_CLIMB_M_S), TAKEOFF_CLIMB_M_S)
            self._advance(VelocityCommand(down_m_s=-climb), dt)
        self._cmd = VelocityCommand.zero()

    def land(self) -> None:
        """Descend to the ground in simulated time; ground robots stop."""
        if self.kind == "ground":
            self._cmd = VelocityCommand.zero()
            self._advance(self._cmd, self.scenario.control_period_s)
            return
        if not self._flying:
            return
        dt = self.scenario.control_period_s
        deadline = self._t + 2.0 * self.model.pose.altitude_m / LAND_DESCENT_M_S + 10.0
        while not self.model.on_ground and self._t < deadline:
            self._advance(VelocityCommand(down_m_s=LAND_DESCENT_M_S), dt)
        self.model.place(Pose(*self.model.pose.position[:2], 0.0, self.model.pose.yaw_rad))
        self._flying = False
        self._armed = False
        self._cmd = VelocityCommand.zero()

    def emergency_stop(self) -> None:
        """Motors off: the vehicle drops where it is."""
        if self.kind == "uav":
            p = self.model.pose
            self.model.place(Pose(p.x_m, p.y_m, 0.0, p.yaw_rad))
        self._flying = False
        self._armed = False
        self._cmd = VelocityCommand.zero()

    def send_velocity(self, cmd: VelocityCommand) -> None:
        self._require_connected()
        self._cmd = cmd
        if self.auto_step:
            self.step(self.scenario.control_period_s)

    def latest_frame(self) -> Optional[Frame]:
        self._require_connected()
        t = self._t
        events = [e.kind for e in self.scenario.faults.events if e.active(t)]
        if "none" in events:
            return None
        due = t - self._frame_t >= self.scenario.camera_period_s - 1e-9
        if not due or "drop" in events:
            return self._frame
        f = self.scenario.faults
        if f.drop_rate > 0 and self._fault_rng.random() < f.drop_rate:
            self._frame_t = t  # that frame is lost; the caller sees the previous one again
            return self._frame
        if "freeze" in events and self._frame is not None:
            image = self._frame.image
        elif "black" in events or (f.black_rate > 0 and self._fault_rng.random() < f.black_rate):
            image = np.zeros((self.camera.height, self.camera.width, 3), np.uint8)
        else:
            image = self.render()
        self._seq += 1
        self._frame = Frame(image, t, self._seq)
        self._frame_t = t
        return self._frame

    def telemetry(self) -> Telemetry:
        p = self.model.pose
        s = self.model.state
        link_ok = not self._link_lost()
        cfg = self.scenario.vehicle
        rel = p.position - self._origin
        return Telemetry(
            stamp=self._t,
            battery_pct=self.battery.pct,
            altitude_m=-rel[2] if self.kind == "uav" else 0.0,
            roll_rad=p.roll_rad, pitch_rad=p.pitch_rad, yaw_rad=p.yaw_rad,
            velocity_ned_m_s=tuple(float(v) for v in s.velocity_ned) if cfg.reports_velocity else None,
            position_ned_m=tuple(float(v) for v in rel) if cfg.reports_position else None,
            armed=self._armed, flying=self._flying, link_ok=link_ok, mode="sim",
            extra={"sim_time_s": self._t})

    # --- simulation -----------------------------------------------------------------------------------------

    def step(self, dt_s: float) -> None:
        """Advance simulated time by dt, flying the last velocity command."""
        if dt_s <= 0:
            raise ValueError(f"dt must be positive, got {dt_s}")
        moving = self._flying or (self.kind == "ground" and self._connected)
        cmd = self._cmd if moving and not self._link_lost() else VelocityCommand.zero()
        if self.battery.pct <= 0 and self._flying:
            log.warning("sim: battery empty, forced landing")
            cmd = VelocityCommand(down_m_s=LAND_DESCENT_M_S)
        self._advance(cmd, dt_s)

    def clock(self) -> float:
        """Simulated seconds since the vehicle was made."""
        return self._t

    @property
    def true_pose(self) -> Pose:
        """Ground truth: the body pose in the world frame (NED, radians)."""
        return self.model.pose

    @property
    def world(self) -> World:
        if self._world is None:
            raise VehicleError("sim: not connected yet (the world is built on connect)")
        return self._world

    def render(self, pose: Optional[Pose] = None) -> np.ndarray:
        """The camera image at `pose` (default: the true pose) with the current lighting."""
        self._require_connected()
        v = self.model.state.velocity_body
        return self._renderer.render(pose or self.model.pose, self.lighting, self._t,
                                     (v[0], v[1], v[2], self.model.state.yaw_rate_rad_s))

    # --- internals ------------------------------------------------------------------------------------------

    def _advance(self, cmd: VelocityCommand, dt_s: float) -> None:
        self.model.step(cmd, dt_s)
        self._t += dt_s
        self.battery.step(dt_s, active=self._flying or (self.kind == "ground" and cmd != VelocityCommand.zero()))
        if self._flying and self.model.on_ground and self.battery.pct <= 0:
            self._flying = False
            self._armed = False

    def _link_lost(self) -> bool:
        return any(e.kind == "link_loss" and e.active(self._t) for e in self.scenario.faults.events)

    def _require_connected(self) -> None:
        if not self._connected:
            raise VehicleError("sim: not connected (use the vehicle as a context manager or call connect())")


def sim_frame_source(scenario: str = "default") -> Callable[[object], np.ndarray]:
    """The simulator's world seen from a pose (any object with x_m, y_m, z_m, yaw_rad, pitch_rad, roll_rad in
    local NED from the takeoff point), placed at the scenario's start. Building the world takes a few seconds."""
    sim = SimVehicle(scenario)
    sim.connect()
    origin = sim.start_pose

    def render(pose) -> np.ndarray:
        return sim.render(Pose(origin.x_m + pose.x_m, origin.y_m + pose.y_m, pose.z_m, pose.yaw_rad,
                               pose.pitch_rad, pose.roll_rad))

    return render
