"""Odometry sources: first-order dead reckoning, vehicle telemetry, wheel odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.config import OdometryConfig
from tnr_air.odometry import (WHEEL_SPEED_KEY, WHEEL_YAW_RATE_KEY, AutoOdometry, DeadReckoning, OdometryError,
                              TelemetryOdometry, WheelOdometry, create_odometry, first_order_distance_m)
from tnr_air.values import Pose, Telemetry, VelocityCommand


@pytest.mark.parametrize("tau", [0.0, 0.2, 0.8])
def test_constant_command_matches_analytic_first_order_distance(tau):
    odo = DeadReckoning(time_constant_s=tau)
    odo.update(0.0, VelocityCommand(forward_m_s=2.0))
    t = 0.0
    rng = np.random.default_rng(0)
    while t < 5.0:
        t += float(rng.uniform(0.01, 0.15))  # irregular loop periods
        est = odo.update(t)
        assert est.distance_m == pytest.approx(first_order_distance_m(2.0, tau, t), rel=1e-9, abs=1e-12)
        assert est.pose.x_m == pytest.approx(est.distance_m, rel=1e-9)
        assert est.pose.y_m == pytest.approx(0.0, abs=1e-12)
    assert odo.velocity_body[0] == pytest.approx(2.0 * (1 - math.exp(-t / tau)) if tau else 2.0)


def test_one_long_step_equals_many_short_ones():
    a, b = DeadReckoning(0.5), DeadReckoning(0.5)
    cmd = VelocityCommand(1.0, 0.5, -0.2, 0.3)
    a.update(0.0, cmd)
    b.update(0.0, cmd)
    a.update(3.0)
    for t in np.linspace(0.01, 3.0, 300):
        b.update(float(t))
    ea, eb = a.estimate(), b.estimate()
    assert ea.distance_m == pytest.approx(eb.distance_m, rel=1e-6)
    assert np.allclose(ea.pose.as_tuple(), eb.pose.as_tuple(), atol=1e-6)


def test_circle_closes():
    # forward 1 m/s, yaw rate 0.5 rad/s (right turn): after 4 pi s a full circle of radius 2 m
    odo = DeadReckoning(time_constant_s=0.0)
    odo.update(0.0, VelocityCommand(forward_m_s=1.0, yaw_rate_rad_s=0.5))
    odo.update(2 * math.pi)  # half circle: 4 m to the right (east, +y)
    half = odo.estimate().pose
    assert half.x_m == pytest.approx(0.0, abs=1e-3) and half.y_m == pytest.approx(4.0, abs=1e-3)
    est = odo.update(4 * math.pi)
    assert est.distance_m == pytest.approx(4 * math.pi, rel=1e-9)
    assert math.hypot(est.pose.x_m, est.pose.y_m) < 1e-3


def test_speed_scale_and_stop():
    odo = DeadReckoning(time_constant_s=0.3, speed_scale=0.8)
    odo.update(0.0, VelocityCommand(forward_m_s=1.0))
    odo.update(2.0, VelocityCommand.zero())
    moving = odo.estimate().distance_m
    assert moving == pytest.approx(first_order_distance_m(0.8, 0.3, 2.0))
    odo.update(10.0)
    # coasting after the stop command: the decaying velocity still covers v(2 s) * tau
    v2 = 0.8 * (1 - math.exp(-2 / 0.3))
    assert odo.estimate().distance_m == pytest.approx(moving + v2 * 0.3, rel=1e-6)


def test_time_backwards_refused():
    odo = DeadReckoning(0.2)
    odo.update(1.0)
    with pytest.raises(OdometryError, match="time went backwards"):
        odo.update(0.5)


def test_telemetry_velocity_integration():
    odo = TelemetryOdometry()
    for k in range(101):
        t = k * 0.1
        odo.update(t, telemetry=Telemetry(stamp=t, velocity_ned_m_s=(3.0, 4.0, 0.0), yaw_rad=0.9))
    est = odo.estimate()
    assert est.distance_m == pytest.approx(50.0)
    assert (est.pose.x_m, est.pose.y_m, est.pose.yaw_rad) == pytest.approx((30.0, 40.0, 0.9))


def test_telemetry_positions_take_the_reported_position():
    odo = TelemetryOdometry()
    odo.update(0.0, telemetry=Telemetry(velocity_ned_m_s=(1.0, 0, 0), position_ned_m=(5.0, 1.0, -2.0)))
    est = odo.update(1.0, telemetry=Telemetry(velocity_ned_m_s=(1.0, 0, 0), position_ned_m=(6.0, 1.0, -2.0)))
    assert est.distance_m == pytest.approx(1.0)
    assert est.pose.as_tuple()[:3] == (6.0, 1.0, -2.0)


def test_telemetry_positions_only_ignores_noise():
    rng = np.random.default_rng(1)
    odo = TelemetryOdometry(position_deadband_m=0.1)
    for k in range(1000):  # hovering with 2 cm position noise
        odo.update(k * 0.05, telemetry=Telemetry(position_ned_m=tuple(rng.normal(0, 0.02, 3))))
    assert odo.estimate().distance_m < 0.3
    for k in range(1, 101):  # then 10 m north
        odo.update(50 + k * 0.1, telemetry=Telemetry(position_ned_m=(0.1 * k, 0.0, 0.0)))
    assert odo.estimate().distance_m == pytest.approx(10.0, abs=0.4)


def test_telemetry_without_motion_data_is_an_error():
    with pytest.raises(OdometryError, match="neither velocity_ned_m_s nor position_ned_m"):
        TelemetryOdometry().update(0.0, telemetry=Telemetry(yaw_rad=0.1))


def test_wheel_semicircle():
    odo = WheelOdometry()
    n = 200
    for k in range(n + 1):
        t = k * math.pi / n / 0.5  # pi rad at 0.5 rad/s
        odo.update(t, telemetry=Telemetry(extra={WHEEL_SPEED_KEY: 1.0, WHEEL_YAW_RATE_KEY: 0.5}))
    est = odo.estimate()
    assert est.distance_m == pytest.approx(2 * math.pi)
    assert (est.pose.x_m, est.pose.y_m) == pytest.approx((0.0, 4.0), abs=1e-9)
    assert abs(est.pose.yaw_rad) == pytest.approx(math.pi)


def test_wheel_needs_wheel_readings():
    with pytest.raises(OdometryError, match="wheel_speed_m_s"):
        WheelOdometry().update(0.0, telemetry=Telemetry())


def test_factory_and_auto_choice():
    assert isinstance(create_odometry(OdometryConfig(source="dead_reckoning")), DeadReckoning)
    assert isinstance(create_odometry(OdometryConfig(source="telemetry")), TelemetryOdometry)
    assert isinstance(create_odometry(OdometryConfig(source="wheel")), WheelOdometry)
    tello = create_odometry(OdometryConfig())
    assert isinstance(tello, AutoOdometry)
    tello.update(0.0, VelocityCommand(1.0), Telemetry(battery_pct=80))  # reports no motion: dead reckoning
    assert isinstance(tello.source, DeadReckoning)
    px4 = create_odometry(OdometryConfig())
    px4.update(0.0, VelocityCommand(1.0), Telemetry(velocity_ned_m_s=(0.0, 0.0, 0.0)))
    assert isinstance(px4.source, TelemetryOdometry)


def test_dead_reckoning_matches_the_simulated_vehicle():
    """Against the simulator's ground truth: with the vehicle's own time constants and no disturbance dead
    reckoning is exact; wind it cannot see moves the vehicle away from it."""
    sim_vehicle = pytest.importorskip("tnr_air.sim.vehicle")
    from tnr_air.values import Pose as SimPose

    def fly(wind):
        dyn = sim_vehicle.preset("tello")
        sim = sim_vehicle.VehicleModel(dyn, SimPose(0.0, 0.0, -1.5, 0.0), wind=wind)
        odo = DeadReckoning(dyn.time_constant_s, vertical_time_constant_s=dyn.vertical_time_constant_s,
                            yaw_time_constant_s=dyn.yaw_time_constant_s, start=Pose(0.0, 0.0, -1.5, 0.0))
        length, last, t = 0.0, np.array([0.0, 0.0, -1.5]), 0.0
        plan = [VelocityCommand(1.0)] * 200 + [VelocityCommand(0.6, 0.0, -0.2, 0.4)] * 100 + [VelocityCommand()] * 40
        for cmd in plan:
            odo.update(t, VelocityCommand(*sim.clamp(cmd)))
            sim.step(cmd, 0.05)
            t += 0.05
            now = np.array([sim.state.x_m, sim.state.y_m, sim.state.z_m])
            length += float(np.linalg.norm(now - last))
            last = now
        est = odo.update(t)
        return length, est, now, sim.state.yaw_rad

    length, est, true_xyz, true_yaw = fly(None)
    assert est.distance_m == pytest.approx(length, rel=1e-3)
    assert math.dist(est.pose.as_tuple()[:3], true_xyz) < 0.01
    assert est.pose.yaw_rad == pytest.approx(true_yaw, abs=1e-6)
    _, est, true_xyz, _ = fly(sim_vehicle.WindConfig(east_m_s=2.0, rejection=0.85))
    assert math.dist(est.pose.as_tuple()[:3], true_xyz) > 1.0  # drift with the unrejected wind


def test_telemetry_gaps_are_integrated():
    odo = TelemetryOdometry()
    odo.update(0.0, telemetry=Telemetry(velocity_ned_m_s=(2.0, 0.0, 0.0)))
    odo.update(0.5)  # a cycle without telemetry
    est = odo.update(1.0, telemetry=Telemetry(velocity_ned_m_s=(2.0, 0.0, 0.0)))
    assert est.distance_m == pytest.approx(2.0)
