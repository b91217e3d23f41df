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


def test_ground_robot_teaches_and_repeats(ground_scenario, tmp_path):
    cfg = sim_config(ground_scenario)
    assert cfg.platform.kind == "ground"
    route_path = tmp_path / "rover.db"
    robot = DiffDriveVehicle(SimVehicle(ground_scenario, start="teach"))
    with robot:
        result = teach(robot, cfg, route_path, ScriptedPilot(ground_scenario.pilot()))
    assert result.nodes >= 6
    path, _ = ground_scenario.taught_path()
    ref = PathRef(path[:, :2])
    start = ground_scenario.repeat_start_pose()  # half-way along, 0.3 m to the side
    robot = DiffDriveVehicle(SimVehicle(ground_scenario, start=start))
    devs = []
    with RouteMap.open(route_path) as route, robot:
        out = repeat(robot, cfg, route, rng=np.random.default_rng(0), max_seconds=60,
                     on_step=lambda i: devs.append(ref.project(i.true_pose[:2])[0]) if i.mode == "tracking" else None)
    assert out.completed, out.reason
    assert np.mean(devs) < 0.25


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
