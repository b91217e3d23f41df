"""Simulated dynamics: first-order response, limits, ground robot, wind, battery, scripted pilot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.sim.pilot import Segment, ideal_path, pilot_commands, pose_along, route_seconds
from tnr_air.sim.vehicle import Battery, Dynamics, VehicleModel, WindConfig, preset
from tnr_air.values import Pose, VelocityCommand

DYN = Dynamics("uav", time_constant_s=0.4, vertical_time_constant_s=0.3, yaw_time_constant_s=0.2,
               max_speed_m_s=3.0, max_vertical_m_s=1.0, max_yaw_rate_rad_s=math.radians(90))


def lagged_integral(target: float, tau: float, t: float) -> float:
    """Integral over [0, t] of a first-order response from rest to `target`."""
    return target * (t - tau * (1 - math.exp(-t / tau)))


def fly(model: VehicleModel, cmd: VelocityCommand, seconds: float, dt: float) -> None:
    for _ in range(int(round(seconds / dt))):
        model.step(cmd, dt)


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.2])
def test_constant_forward_command_gives_lagged_distance(dt):
    m = VehicleModel(DYN, Pose(0, 0, -2.0, math.radians(90)))  # facing east
    fly(m, VelocityCommand(forward_m_s=1.5), 4.0, dt)
    p = m.pose
    assert p.y_m == pytest.approx(lagged_integral(1.5, 0.4, 4.0), abs=1e-6)
    assert p.x_m == pytest.approx(0.0, abs=1e-9)
    assert m.state.velocity_body[0] == pytest.approx(1.5 * (1 - math.exp(-4.0 / 0.4)))


def test_constant_yaw_rate_gives_lagged_heading():
    m = VehicleModel(DYN, Pose(0, 0, -2.0))
    rate = math.radians(30)
    fly(m, VelocityCommand(yaw_rate_rad_s=rate), 2.0, 0.05)
    assert math.degrees(m.pose.yaw_rad) == pytest.approx(math.degrees(lagged_integral(rate, 0.2, 2.0)), abs=1e-6)


def test_forward_while_turning_flies_an_arc():
    m = VehicleModel(DYN, Pose(0, 0, -2.0))
    v, w = 1.0, math.radians(20)
    fly(m, VelocityCommand(forward_m_s=v, yaw_rate_rad_s=w), 30.0, 0.02)  # long enough to settle
    fly(m, VelocityCommand(forward_m_s=v, yaw_rate_rad_s=w), 2 * math.pi / w, 0.02)  # one full circle
    radius = v / w
    centre_dist = [np.hypot(*(m.pose.position[:2]))]
    assert 0 < centre_dist[0] < 2 * radius + 0.5  # stays on a circle of the right size


def test_commands_are_clamped_to_the_platform_limits():
    m = VehicleModel(DYN, Pose(0, 0, -5.0))
    f, r, d, w = m.clamp(VelocityCommand(4.0, 3.0, -5.0, 10.0))
    assert math.hypot(f, r) == pytest.approx(3.0)
    assert f / r == pytest.approx(4.0 / 3.0)
    assert d == -1.0 and w == pytest.approx(math.radians(90))
    with pytest.raises(ValueError, match="non-finite"):
        m.clamp(VelocityCommand(float("nan")))


def test_descent_stops_at_the_ground():
    m = VehicleModel(DYN, Pose(0, 0, -0.5))
    fly(m, VelocityCommand(down_m_s=1.0), 3.0, 0.05)
    assert m.pose.z_m == 0.0 and m.on_ground


def test_ground_robot_is_a_unicycle_at_camera_height():
    dyn = preset("ground")
    m = VehicleModel(dyn, Pose(0, 0, -5.0))
    assert m.pose.z_m == pytest.approx(-dyn.camera_height_m)
    fly(m, VelocityCommand(forward_m_s=0.5, right_m_s=1.0, down_m_s=-1.0), 3.0, 0.05)
    assert m.pose.y_m == pytest.approx(0.0, abs=1e-9)  # no sideways motion
    assert m.pose.z_m == pytest.approx(-dyn.camera_height_m)
    assert m.pose.x_m == pytest.approx(lagged_integral(0.5, dyn.time_constant_s, 3.0), abs=1e-6)


def test_wind_pushes_by_the_unrejected_share():
    wind = WindConfig(north_m_s=0.0, east_m_s=2.0, rejection=0.75)
    m = VehicleModel(DYN, Pose(0, 0, -2.0), wind=wind)
    fly(m, VelocityCommand.zero(), 10.0, 0.05)
    assert m.pose.y_m == pytest.approx(2.0 * 0.25 * 10.0, rel=1e-6)


def test_gusts_are_random_but_reproducible():
    def end(seed):
        m = VehicleModel(DYN, Pose(0, 0, -2.0), wind=WindConfig(gust_std_m_s=1.0, rejection=0.5, seed=seed))
        fly(m, VelocityCommand.zero(), 10.0, 0.05)
        return m.pose.position

    assert np.allclose(end(1), end(1))
    assert not np.allclose(end(1), end(2))
    assert np.linalg.norm(end(1)[:2]) > 0.05


def test_velocity_noise_makes_distance_wander():
    dyn = Dynamics(time_constant_s=0.3, velocity_noise_m_s=0.2)
    ends = []
    for seed in (1, 2):
        m = VehicleModel(dyn, Pose(0, 0, -2.0), seed=seed)
        fly(m, VelocityCommand(forward_m_s=1.0), 10.0, 0.05)
        ends.append(m.pose.x_m)
    assert ends[0] != pytest.approx(ends[1], abs=1e-3)
    assert all(abs(e - 10.0) < 3.0 for e in ends)


def test_battery_drains_with_time_and_faster_in_flight():
    b = Battery(minutes=10.0, idle_drain=0.1)
    b.step(60.0, active=True)
    assert b.pct == pytest.approx(90.0)
    b.step(60.0, active=False)
    assert b.pct == pytest.approx(89.0)
    b.step(1e6, active=True)
    assert b.pct == 0.0


def test_pilot_commands_follow_segments_at_dt():
    route = (Segment("straight", speed_m_s=1.0, distance_m=2.0), Segment("turn", yaw_rate_deg_s=-45.0, angle_deg=90.0),
             Segment("climb", climb_m_s=0.5, height_m=1.0), Segment("hover", duration_s=0.5))
    cmds = list(pilot_commands(route, 0.1))
    assert len(cmds) == round(route_seconds(route) / 0.1) == 65
    assert cmds[0] == VelocityCommand(1.0, 0.0, 0.0, 0.0)
    assert cmds[20].yaw_rate_rad_s == pytest.approx(math.radians(-45))
    assert cmds[40].down_m_s == pytest.approx(-0.5)
    assert cmds[-1] == VelocityCommand.zero()


def test_ideal_path_and_pose_along():
    route = (Segment("straight", speed_m_s=1.0, distance_m=10.0), Segment("turn", yaw_rate_deg_s=90.0, angle_deg=90.0),
             Segment("straight", speed_m_s=1.0, distance_m=10.0))
    path, yaws = ideal_path(route, Pose(0, 0, -1.5))
    assert path[-1] == pytest.approx([10.0, 10.0, -1.5], abs=1e-6)  # turned on the spot, then east
    mid = pose_along(path, yaws, 0.75, lateral_m=0.3)
    assert (mid.x_m, mid.y_m) == pytest.approx((9.7, 5.0), abs=1e-6)  # right of east-bound = south (-x)
    assert math.degrees(mid.yaw_rad) == pytest.approx(90.0)


def test_tilt_with_acceleration_pitches_the_nose_down():
    dyn = Dynamics(time_constant_s=0.5, tilt_with_acceleration=True)
    m = VehicleModel(dyn, Pose(0, 0, -2.0))
    m.step(VelocityCommand(forward_m_s=2.0), 0.05)
    assert m.pose.pitch_rad < -0.1  # accelerating forward: nose down
    fly(m, VelocityCommand(forward_m_s=2.0), 10.0, 0.05)
    assert abs(m.pose.pitch_rad) < 1e-3  # steady speed: level again
