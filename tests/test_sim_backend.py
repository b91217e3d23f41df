"""The `sim` vehicle backend through the Vehicle interface: clock, frames, faults, landing on exit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.sim.scenario import scenario_from_dict
from tnr_air.values import VelocityCommand
from tnr_air.vehicles.base import VehicleError
from tnr_air.vehicles.sim import SimVehicle


def scenario(**changes):
    data = {
        "name": "test",
        "scene": {"kind": "corridor", "seed": 5},
        "camera": {"width": 160, "height": 120, "hfov_deg": 82.6},
        "start": {"altitude_m": 1.2},
        "route": [{"type": "straight", "speed_m_s": 0.5, "distance_m": 4.0},
                  {"type": "turn", "yaw_rate_deg_s": 30.0, "angle_deg": 90.0},
                  {"type": "straight", "speed_m_s": 0.5, "distance_m": 3.0}],
        "control_period_s": 0.05,
    }
    data.update(changes)
    return scenario_from_dict(data)


@pytest.fixture(scope="module")
def world():
    return scenario().build_world()


def test_context_manager_takes_off_and_lands_on_exception(world):
    v = SimVehicle(scenario(), world=world)
    with pytest.raises(RuntimeError, match="boom"):
        with v:
            assert v.latest_frame().image.shape == (120, 160, 3)  # on the ground, camera at floor level
            v.takeoff()
            t = v.telemetry()
            assert t.flying and t.armed
            assert t.altitude_m == pytest.approx(1.2, abs=0.02)
            v.send_velocity(VelocityCommand(forward_m_s=0.5))
            raise RuntimeError("boom")
    t = v.telemetry()
    assert not t.flying and not t.armed
    assert t.altitude_m == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(VehicleError, match="not connected"):
        v.latest_frame()


def test_send_velocity_advances_the_simulated_clock(world):
    sc = scenario()
    with SimVehicle(sc, world=world) as v:
        v.takeoff()
        t0 = v.clock()
        for _ in range(10):
            v.send_velocity(VelocityCommand(forward_m_s=0.4))
        assert v.clock() == pytest.approx(t0 + 10 * sc.control_period_s)
        f1 = v.latest_frame()
        assert f1.stamp == pytest.approx(v.clock())
        assert f1.image.shape == (120, 160, 3) and f1.image.dtype == np.uint8
        assert v.latest_frame() is f1  # no time passed: the same frame
        v.step(0.1)
        f2 = v.latest_frame()
        assert f2.seq == f1.seq + 1 and f2.stamp == pytest.approx(f1.stamp + 0.1)
        assert v.telemetry().stamp == pytest.approx(v.clock())


def test_scripted_teach_flight_follows_the_route(world):
    sc = scenario()
    with SimVehicle(sc, world=world) as v:
        v.takeoff()
        for cmd in sc.pilot():
            v.send_velocity(cmd)
            assert v.latest_frame() is not None
        for _ in range(40):  # let the lag settle
            v.hover()
        end = sc.taught_path()[0][-1]
        p = v.true_pose
        assert np.linalg.norm(p.position[:2] - end[:2]) < 0.3
        assert math.degrees(p.yaw_rad) == pytest.approx(90.0, abs=1.0)
        tel = v.telemetry()
        assert tel.velocity_ned_m_s is not None and tel.position_ned_m is None


def test_frames_show_the_world_and_change_with_pose(world):
    with SimVehicle(scenario(), world=world) as v:
        v.takeoff()
        a = v.latest_frame().image
        for _ in range(20):
            v.send_velocity(VelocityCommand(yaw_rate_rad_s=0.5))
        b = v.latest_frame().image
        assert a.std() > 10 and np.abs(a.astype(int) - b.astype(int)).mean() > 5


def test_fault_events(world):
    sc = scenario(faults={"events": [{"kind": "drop", "start_s": 10.0, "duration_s": 0.5},
                                     {"kind": "black", "start_s": 11.0, "duration_s": 0.5},
                                     {"kind": "freeze", "start_s": 12.0, "duration_s": 0.5},
                                     {"kind": "none", "start_s": 13.0, "duration_s": 0.5},
                                     {"kind": "link_loss", "start_s": 14.0, "duration_s": 1.0}]})
    with SimVehicle(sc, world=world) as v:
        v.takeoff()

        def run_to(t):
            while v.clock() < t - 1e-9:
                v.send_velocity(VelocityCommand(yaw_rate_rad_s=0.3))

        run_to(9.9)
        before = v.latest_frame()
        run_to(10.2)
        assert v.latest_frame() is before  # dropped: the old frame again
        run_to(11.2)
        assert not v.latest_frame().image.any()  # black
        run_to(11.95)
        good = v.latest_frame()
        run_to(12.2)
        frozen = v.latest_frame()
        assert frozen.stamp > good.stamp and np.array_equal(frozen.image, good.image)
        run_to(13.2)
        assert v.latest_frame() is None
        run_to(14.1)
        assert not v.telemetry().link_ok
        run_to(14.5)  # the last command's turn dies down
        yaw = v.true_pose.yaw_rad
        run_to(14.95)
        assert v.true_pose.yaw_rad == pytest.approx(yaw, abs=0.02)  # commands ignored, the vehicle holds
        run_to(15.5)
        assert v.telemetry().link_ok and v.latest_frame().image.any()


def test_random_frame_drops_repeat_the_previous_frame(world):
    with SimVehicle(scenario(faults={"drop_rate": 0.5, "seed": 3}), world=world) as v:
        v.takeoff()
        seqs = []
        for _ in range(40):
            v.send_velocity(VelocityCommand.zero())
            f = v.latest_frame()
            seqs.append(None if f is None else f.seq)  # None while no frame has come through yet
        repeats = sum(a == b for a, b in zip(seqs, seqs[1:]))
        assert 5 < repeats < 35


def test_battery_drains_and_empty_battery_forces_a_landing(world):
    sc = scenario(vehicle={"battery_minutes": 0.5, "start_battery_pct": 10.0})
    with SimVehicle(sc, world=world) as v:
        v.takeoff()
        assert v.telemetry().battery_pct < 10.0
        for _ in range(200):  # 10 s: the battery runs out after ~3 s
            v.send_velocity(VelocityCommand(forward_m_s=0.2))
        t = v.telemetry()
        assert t.battery_pct == 0.0 and not t.flying and t.altitude_m == pytest.approx(0.0)
        with pytest.raises(VehicleError, match="battery"):
            v.takeoff()


def test_emergency_stop_drops_the_vehicle(world):
    with SimVehicle(scenario(), world=world) as v:
        v.takeoff()
        v.emergency_stop()
        t = v.telemetry()
        assert not t.flying and t.altitude_m == 0.0


def test_repeat_start_and_position_telemetry(world):
    sc = scenario(vehicle={"reports_position": True})
    with SimVehicle(sc, start="repeat", world=world) as v:
        v.takeoff()
        want = sc.repeat_start_pose()
        assert v.true_pose.position == pytest.approx(want.position, abs=0.03)
        for _ in range(20):
            v.send_velocity(VelocityCommand(forward_m_s=0.5))
        pos = v.telemetry().position_ned_m
        rel = v.true_pose.position - np.array([want.x_m, want.y_m, 0.0])
        assert pos == pytest.approx(tuple(rel), abs=1e-9)


def test_ground_robot_drives_and_stops_on_exit(world):
    sc = scenario(vehicle={"preset": "ground"})
    v = SimVehicle(sc, world=world)
    with v:
        assert v.kind == "ground"
        v.takeoff()  # no-op for a ground robot
        for _ in range(40):
            v.send_velocity(VelocityCommand(forward_m_s=0.5, yaw_rate_rad_s=0.1))
        assert v.true_pose.x_m > 0.5
        assert v.true_pose.z_m == pytest.approx(-0.3)
        assert v.latest_frame() is not None
    assert np.allclose(v.model.state.velocity_body, 0.0, atol=0.5)


def test_explicit_clock_without_auto_step(world):
    with SimVehicle(scenario(), world=world, auto_step=False) as v:
        v.takeoff()
        t0, x0 = v.clock(), v.true_pose.x_m
        v.send_velocity(VelocityCommand(forward_m_s=0.5))
        assert v.clock() == t0 and v.true_pose.x_m == x0  # nothing moves until step()
        v.step(2.0)
        assert v.clock() == pytest.approx(t0 + 2.0)
        assert v.true_pose.x_m > x0 + 0.5
