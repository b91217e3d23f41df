"""Dead-reckoning error against the simulator's ground truth (tnr_air.sim.vehicle).

A Tello-like vehicle flies a 106 m route of straights, turns, a climb and a sidestep from velocity commands at
20 Hz; dead reckoning integrates the same commands. Each row is one source of error, alone: the table gives
the error of the distance along the path (what the particle filter uses) and of the final position and
heading.

    python bench/odometry_error.py        # a few seconds
"""

from __future__ import annotations

import math
import sys

import numpy as np

from tnr_air.odometry import DeadReckoning
from tnr_air.values import VelocityCommand

LOOP_S = 0.05


def route_commands() -> list[VelocityCommand]:
    """(duration s, forward, right, down, yaw rate) segments, expanded to one command per loop period."""
    segments = [(20, 1.0, 0, 0, 0), (6, 0.6, 0, 0, math.radians(15)), (25, 1.0, 0, 0, 0),
                (8, 0.5, 0, -0.3, math.radians(-20)), (15, 1.0, 0.3, 0, 0), (10, 0.8, 0, 0.2, math.radians(30)),
                (30, 1.0, 0, 0, 0), (5, 0, 0, 0, 0)]
    out = []
    for dur, f, r, d, w in segments:
        out += [VelocityCommand(f, r, d, w)] * round(dur / LOOP_S)
    return out


def fly(dynamics, wind=None, seed=0, dr_scale=1.0, dr_tau=None):
    from tnr_air.sim.vehicle import VehicleModel
    from tnr_air.values import Pose as SimPose

    sim = VehicleModel(dynamics, SimPose(0.0, 0.0, -1.5, 0.0), wind=wind, seed=seed, ground_z_m=0.0)
    taus = (dynamics.time_constant_s, dynamics.vertical_time_constant_s, dynamics.yaw_time_constant_s)
    if dr_tau is not None:
        taus = (dr_tau, dr_tau, dr_tau)
    dr = DeadReckoning(taus[0], dr_scale, vertical_time_constant_s=taus[1], yaw_time_constant_s=taus[2],
                       start=_pose(sim))
    true_length, last = 0.0, np.array([sim.state.x_m, sim.state.y_m, sim.state.z_m])
    t = 0.0
    for cmd in route_commands():
        sent = VelocityCommand(*sim.clamp(cmd))  # dead reckoning sees what the vehicle was actually sent
        dr.update(t, sent)
        sim.step(cmd, LOOP_S)
        t += LOOP_S
        now = np.array([sim.state.x_m, sim.state.y_m, sim.state.z_m])
        true_length += float(np.linalg.norm(now - last))
        last = now
    est = dr.update(t)
    pos_err = math.dist(est.pose.as_tuple()[:3], (sim.state.x_m, sim.state.y_m, sim.state.z_m))
    yaw_err = abs((est.pose.yaw_rad - sim.state.yaw_rad + math.pi) % (2 * math.pi) - math.pi)
    return true_length, est.distance_m, pos_err, math.degrees(yaw_err)


def _pose(sim):
    from tnr_air.values import Pose

    s = sim.state
    return Pose(s.x_m, s.y_m, s.z_m, s.yaw_rad)


def main() -> None:
    try:
        from dataclasses import replace

        from tnr_air.sim.vehicle import WindConfig, preset
    except ImportError as exc:
        sys.exit(f"the simulator is not available: {exc}")
    tello = preset("tello")
    cases = [
        ("matched model (validation)", dict(dynamics=tello)),
        ("one tau 0.4 s for all axes", dict(dynamics=tello, dr_tau=0.4)),
        ("tau off by +50 %", dict(dynamics=tello, dr_tau=tello.time_constant_s * 1.5)),
        ("speed scale off by 5 %", dict(dynamics=tello, dr_scale=1.05)),
        ("velocity noise 0.05 m/s, yaw 1 deg/s", dict(dynamics=replace(
            tello, velocity_noise_m_s=0.05, yaw_rate_noise_rad_s=math.radians(1.0)))),
        ("wind 2 m/s east, 85 % rejected", dict(dynamics=tello, wind=WindConfig(east_m_s=2.0))),
        ("gusts 1 m/s, 85 % rejected", dict(dynamics=tello, wind=WindConfig(gust_std_m_s=1.0, seed=3))),
    ]
    header = f"{'case':<38} {'path m':>7} {'DR m':>7} {'dist err':>8} {'pos err m':>9} {'pos err':>8} {'yaw deg':>7}"
    print(header)
    print("-" * len(header))
    for name, kw in cases:
        true, dr, pos, yaw = fly(**kw)
        print(f"{name:<38} {true:7.2f} {dr:7.2f} {(dr - true) / true:8.2%} {pos:9.2f} {pos / true:8.2%} {yaw:7.2f}")
    print("\ndist err: dead-reckoned distance along the path vs the true path length; pos err: final position "
          "error, also as a share of the path length; yaw: final heading error.")


if __name__ == "__main__":
    main()
