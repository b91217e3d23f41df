"""The ground-robot adapter on the simulator's differential-drive robot: teach and repeat a route."""

import dataclasses

import numpy as np
import pytest

from ground.adapter import DiffDriveVehicle
from ground.ros2 import Ros2Vehicle, rclpy_available
from tnr_air.demo import sim_config
from tnr_air.eval.path import PathRef
from tnr_air.repeat import repeat
from tnr_air.route import RouteMap
from tnr_air.sim.scenario import load_scenario
from tnr_air.teach import ScriptedPilot, teach
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import VehicleError
from tnr_air.vehicles.sim import SimVehicle


@pytest.fixture(scope="module")
def ground_scenario():
    sc = load_scenario("default")
    return dataclasses.replace(sc, route=sc.route[:3], control_period_s=0.1,
                               vehicle=dataclasses.replace(sc.vehicle, preset="ground"))


def test_adapter_strips_what_a_differential_drive_cannot_do(ground_scenario):
    robot = DiffDriveVehicle(SimVehicle(ground_scenario), max_speed_m_s=0.8, max_turn_rate_rad_s=0.5)
    with robot:
        robot.takeoff()
        for _ in range(30):
            robot.send_velocity(VelocityCommand(forward_m_s=5.0, right_m_s=2.0, down_m_s=-1.0, yaw_rate_rad_s=-3.0))
        p = robot.true_pose
        assert p.z_m == pytest.approx(ground_scenario.taught_path()[0][0, 2], abs=0.05)  # stayed on the ground
        assert p.yaw_rad < -0.5  # turned left at the clamped rate
        for _ in range(20):
            robot.send_velocity(VelocityCommand(forward_m_s=-1.0))
        before = robot.true_pose.position.copy()
        for _ in range(20):
            robot.send_velocity(VelocityCommand(forward_m_s=-1.0))
        assert np.linalg.norm(robot.true_pose.position - before) < 0.02  # no reverse unless allowed


@pytest.mark.parametrize("steering", ["skid", "ackermann"])
def test_ground_robot_teaches_and_repeats(ground_scenario, tmp_path, steering):
    """A skid-steer robot and a car (turning radius 0.9 m: it turns only while moving) teach the route, repeat it
    from half-way and 0.3 m to the side, and drive it back to the start backwards."""
    radius = 0.9 if steering == "ackermann" else None
    scenario = dataclasses.replace(ground_scenario, vehicle=dataclasses.replace(
        ground_scenario.vehicle, steering=steering, turn_radius_m=radius))
    cfg = sim_config(scenario)
    assert cfg.platform.kind == "ground"
    robot_of = lambda start, **kw: DiffDriveVehicle(SimVehicle(scenario, start=start), steering=steering,  # noqa
                                                    min_turn_radius_m=radius, **kw)
    route_path = tmp_path / "rover.db"
    with robot_of("teach") as robot:
        result = teach(robot, cfg, route_path, ScriptedPilot(scenario.pilot()))
    assert result.nodes >= 6
    path, _ = scenario.taught_path()
    ref = PathRef(path[:, :2])
    devs, commands = [], []

    def step(i):
        commands.append(i.command)
        if i.mode == "tracking":
            devs.append(ref.project(i.true_pose[:2])[0])

    with RouteMap.open(route_path) as route, robot_of(scenario.repeat_start_pose()) as robot:  # half-way, 0.3 m off
        out = repeat(robot, cfg, route, rng=np.random.default_rng(0), max_seconds=60, on_step=step)
    assert out.completed, out.reason
    assert np.mean(devs) < 0.25
    # and back to the start, driving backwards with the camera facing the taught way
    back = []
    with RouteMap.open(route_path) as route, robot_of(robot.true_pose, allow_reverse=True) as robot:
        out = repeat(robot, cfg, route, rng=np.random.default_rng(1), max_seconds=90, reverse=True,
                     on_step=lambda i: (commands.append(i.command), back.append(
                         (ref.project(i.true_pose[:2])[0], i.command.forward_m_s)) if i.mode == "tracking" else None))
        home = np.linalg.norm(robot.true_pose.position[:2] - path[0, :2])
    assert out.completed and out.reverse, out.reason
    assert home < 1.0 and np.mean([d for d, _ in back]) < 0.25
    assert np.mean([v < 0 for _, v in back]) > 0.8  # backwards
    if radius:  # a car is never asked for a turn tighter than its radius, forwards or backwards
        assert all(abs(c.yaw_rate_rad_s) <= abs(c.forward_m_s) / radius + 1e-9 for c in commands)


def test_ros2_backend_says_what_it_needs():
    if rclpy_available():
        pytest.skip("rclpy is installed here")
    with pytest.raises(VehicleError, match="rclpy"):
        Ros2Vehicle()


def test_ardupilot_rover_over_mavlink_drives_in_guided():
    """ground.adapter.mavlink_rover against the stand-in ArduPilot Rover: GUIDED, no takeoff, forward and turn."""
    import math
    import socket
    import time

    from ground.adapter import mavlink_rover
    from tnr_air.config import MavlinkConfig, load_config, replace
    from tnr_air.standins.mavlink_peer import MavlinkPeer

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    peer = MavlinkPeer("ardupilot", f"udpout:127.0.0.1:{port}", rover=True, max_lifetime_s=60.0).start()
    cfg = load_config()
    cfg = replace(cfg, mavlink=MavlinkConfig(connect=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=3.0,
                                             link_timeout_s=1.5, arm_timeout_s=5.0))
    rover = mavlink_rover(cfg)
    try:
        with rover:
            rover.takeoff()  # arm and GUIDED: no climb
            assert peer.mode == "GUIDED" and peer.armed
            start = peer.uav.pose()
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                rover.send_velocity(VelocityCommand(forward_m_s=0.8, right_m_s=1.0, down_m_s=-1.0,
                                                    yaw_rate_rad_s=0.3))
                time.sleep(0.05)
            p = peer.uav.pose()
            assert p.x_m - start.x_m > 0.5  # drove forward (north at start)
            assert p.yaw_rad - start.yaw_rad > 0.2  # positive yaw rate turns clockwise
            assert abs(p.z_m - start.z_m) < 1e-6  # a rover stays on the ground whatever it is sent
            rover.land()  # a rover stops
            time.sleep(0.6)
            assert math.hypot(*peer.uav.velocity_ned()[:2]) < 0.2
            assert peer.armed  # no copter-style auto-disarm on the ground
    finally:
        peer.stop()


def test_a_car_taught_to_turn_on_the_spot_records_the_turn_it_made(ground_scenario, tmp_path):
    """A pilot who turns a car at rest turns nothing: the route records what the car drove, not what was asked."""
    from tnr_air.sim.pilot import Segment

    scenario = dataclasses.replace(
        ground_scenario, route=(Segment("straight", speed_m_s=1.0, distance_m=3.0),
                                Segment("turn", speed_m_s=0.0, yaw_rate_deg_s=30.0, angle_deg=45.0),
                                Segment("turn", speed_m_s=0.5, yaw_rate_deg_s=60.0, duration_s=1.0)),
        vehicle=dataclasses.replace(ground_scenario.vehicle, steering="ackermann", turn_radius_m=0.9))
    robot = DiffDriveVehicle(SimVehicle(scenario, start="teach"), steering="ackermann", min_turn_radius_m=0.9)
    with robot:
        yaw0 = robot.true_pose.yaw_rad
        teach(robot, sim_config(scenario), tmp_path / "car.db", ScriptedPilot(scenario.pilot()))
        turned = robot.true_pose.yaw_rad - yaw0
    with RouteMap.open(tmp_path / "car.db") as route:
        v = route.commands().velocity
    forward, yaw = v[:, 0], v[:, 3]
    assert np.all(yaw[forward == 0] == 0)  # no turn at rest
    assert np.all(np.abs(yaw) <= np.abs(forward) / 0.9 + 1e-9)  # 60 deg/s at 0.5 m/s is more than its radius
    assert 0.2 < turned < 0.7  # the car turned only in the moving turn: ~0.5 m/s / 0.9 m for a second
