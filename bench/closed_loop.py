"""Closed-loop teach and repeat in the simulator: tnr-air against two baselines, side by side.

Routes: `default` (basic) and `curved`. Scenarios: normal start, 0.3 m shifted start, start in the middle,
night, each in a light wind (0.3 m/s, 0.4 m/s gusts, 85% rejected by the vehicle) with a noisy velocity response. Methods: tnr-air; `replay` (the taught commands played back, dead reckoning only); `bearnav` (replay plus
SIFT shift yaw correction against the node at the odometry distance, no localisation).

    python bench/closed_loop.py [--routes default curved] [--json FILE]
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from tnr_air.baselines import replay
from tnr_air.demo import CASES, repeat_case, sim_config, teach_route
from tnr_air.eval.path import PathRef
from tnr_air.route import RouteMap
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table
from tnr_air.values import Pose
from tnr_air.vehicles.sim import SimVehicle


def disturbed(scenario, seed: int):
    """The repeat flights fly in wind with gusts and a noisy velocity response (the teach flight was calm):
    without disturbances a replay of the taught commands would be exact in a simulator, as it never is outdoors."""
    wind = dataclasses.replace(scenario.wind, east_m_s=0.3, gust_std_m_s=0.4, seed=100 + seed)
    vehicle = dataclasses.replace(scenario.vehicle, velocity_noise_m_s=0.05, yaw_rate_noise_deg_s=2.0, seed=200 + seed)
    return dataclasses.replace(scenario, wind=wind, vehicle=vehicle)


def run_baseline(scenario, cfg, route_path, taught_xy, case, method, world):
    path, yaws = scenario.taught_path()
    start = pose_along(path, yaws, case.along_fraction, case.lateral_m)
    sc = dataclasses.replace(scenario, lighting=dataclasses.replace(scenario.lighting, condition=case.lighting))
    vehicle = SimVehicle(sc, start=Pose(start.x_m, start.y_m, start.z_m, start.yaw_rad), world=world)
    ref = PathRef(taught_xy)
    devs = []
    t0 = time.monotonic()
    with RouteMap.open(route_path) as route, vehicle:
        def record(_t, _cmd):
            devs.append(ref.project(vehicle.true_pose.position[:2])[0])

        out = replay(vehicle, cfg, route, correct_with_sift=(method == "bearnav"), on_step=record)
        end_err = float(np.linalg.norm(vehicle.true_pose.position[:2] - ref.xy[-1]))
    wall = time.monotonic() - t0
    d = np.array(devs)
    return {"route": scenario.name, "scenario": case.name, "method": method, "completed": bool(end_err < 1.5),
            "mean_dev_cm": float(d.mean() * 100), "max_dev_cm": float(d.max() * 100),
            "final_error_cm": end_err * 100, "loop_hz": out["steps"] / max(wall, 1e-9)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--out", type=Path, default=Path("out/closed_loop"))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _common.set_threads(2)
    rows = []
    for name in args.routes:
        scenario = dataclasses.replace(load_scenario(name), control_period_s=0.1)
        cfg = sim_config(scenario)
        out = args.out / name
        out.mkdir(parents=True, exist_ok=True)
        route_path = out / "route.db"
        taught_xy, info = teach_route(scenario, cfg, route_path)
        print(f"{name}: taught {info['nodes']} nodes, {info['length_m']:.1f} m", flush=True)
        world = scenario.build_world()
        for i, case in enumerate(CASES):
            windy = disturbed(scenario, i)
            r = repeat_case(windy, cfg, route_path, taught_xy, case, world=world, seed=i)
            r.pop("series")
            r.pop("reason")
            rows.append({"route": name, **r})
            for method in ("replay", "bearnav"):
                rows.append(run_baseline(windy, cfg, route_path, taught_xy, case, method, world))
            for r in rows[-3:]:
                print(f"  {case.name:20s} {r['method']:8s} completed={r['completed']} mean {r['mean_dev_cm']:.0f} cm "
                      f"max {r['max_dev_cm']:.0f} cm final {r['final_error_cm']:.0f} cm", flush=True)
    print(f"\nClosed loop in the simulator, deviation from the taught path (ground truth); {_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("scenario", "scenario", None), ("method", "method", None),
                              ("completed", "completed", None), ("mean_dev_cm", "mean dev cm", ".0f"),
                              ("max_dev_cm", "max dev cm", ".0f"), ("final_error_cm", "final err cm", ".0f"),
                              ("loop_hz", "loop Hz", ".1f")]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
