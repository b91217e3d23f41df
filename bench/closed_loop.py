"""Closed-loop teach and repeat in the simulator: tnr-air against two baselines, side by side.

Routes: `default` (basic) and `curved`. Scenarios: normal start, 0.3 m shifted start, start in the middle,
night, each in a light wind (0.3 m/s, 0.4 m/s gusts, 85% rejected by the vehicle) with a noisy velocity
response; and `return`: from where the normal-start flight ended, the route flown back to its start (tail
first), in the same wind. Methods: `tnr-air` (the default: on a multirotor the lateral offset from the images is
flown out sideways); `tnr-air-heading-only` (SSM-Nav2's control: heading and height only,
control.lateral_mode: off); `replay` (the taught commands played back, dead reckoning only); `bearnav` (replay
plus SIFT shift yaw correction against the node at the odometry distance, no localisation). Every method flies
the same routes with the same wind and noise seeds. The baselines have no return flight.

`--calm`: the same flights without wind or response noise (the teach flight's conditions), to check that the
lateral correction costs nothing where heading-only control is already good.

`--repeats K` flies every case K times, with wind, noise and filter seeds i, i + 10, ..., i + 10 (K - 1) for case
i (one flight: seed i): a closed loop amplifies the smallest difference (another CPU, another thread count), so a
single flight's max deviation varies by several cm; compare settings over several seeds. `--cases` picks cases by
name (`night`, `return`, ...; a return flies from where its repeat's normal start ended).

    python bench/closed_loop.py [--routes default curved] [--methods ...] [--cases ...] [--repeats K] [--calm]
                                [--json FILE]
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from tnr_air.baselines import replay
from tnr_air.config import replace
from tnr_air.demo import CASES, repeat_case, sim_config, teach_route
from tnr_air.eval.path import PathRef
from tnr_air.route import RouteMap
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table
from tnr_air.values import Pose
from tnr_air.vehicles.sim import SimVehicle

METHODS = ("tnr-air", "tnr-air-heading-only", "replay", "bearnav")


def disturbed(scenario, seed: int):
    """The repeat flights fly in wind with gusts and a noisy velocity response (the teach flight was calm):
    without disturbances a replay of the taught commands would be exact in a simulator, as it never is outdoors."""
    wind = dataclasses.replace(scenario.wind, east_m_s=0.3, gust_std_m_s=0.4, seed=100 + seed)
    vehicle = dataclasses.replace(scenario.vehicle, velocity_noise_m_s=0.05, yaw_rate_noise_deg_s=2.0, seed=200 + seed)
    return dataclasses.replace(scenario, wind=wind, vehicle=vehicle)


def method_config(cfg, method: str):
    """The platform config a tnr-air method flies with."""
    if method == "tnr-air-heading-only":
        return replace(cfg, control=replace(cfg.control, lateral_mode="off"))
    return cfg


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
            "final_error_cm": end_err * 100, "converge_m": None, "loop_hz": out["steps"] / max(wall, 1e-9)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--out", type=Path, default=Path("out/closed_loop"))
    ap.add_argument("--calm", action="store_true", help="no wind, no response noise")
    ap.add_argument("--cases", nargs="+", choices=[c.name for c in CASES], metavar="CASE",
                    help=f"cases to fly (default all): {', '.join(repr(c.name) for c in CASES)}")
    ap.add_argument("--repeats", type=int, default=1, help="fly each case with this many seeds (default 1)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    wanted = set(args.cases or [c.name for c in CASES])
    if "return" in wanted:
        wanted.add("normal start")  # the return starts where the normal start ended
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
        ended = {}  # (method, repeat) -> where its normal-start flight ended (the return starts there)
        for i, case in enumerate(CASES):
            if case.name not in wanted:
                continue
            for k in range(args.repeats):
                seed = i + 10 * k
                windy = scenario if args.calm else disturbed(scenario, seed)
                done = len(rows)
                for method in args.methods:
                    if method in ("replay", "bearnav"):
                        if not case.reverse:
                            rows.append({**run_baseline(windy, cfg, route_path, taught_xy, case, method, world),
                                         "seed": seed})
                        continue
                    start = None
                    if case.reverse:
                        if (method, k) not in ended:
                            continue
                        end = ended[method, k]
                        start = Pose(end.x_m, end.y_m, float(scenario.taught_path()[0][-1, 2]), end.yaw_rad)
                    r = repeat_case(windy, method_config(cfg, method), route_path, taught_xy, case, world=world,
                                    seed=seed, start=start)
                    if i == 0:
                        ended[method, k] = r["final_pose"]
                    for key in ("series", "reason", "final_pose"):
                        r.pop(key)
                    rows.append({"route": name, **r, "method": method, "seed": seed})
                for r in rows[done:]:
                    conv = f" converged within {r['converge_m']:.1f} m" if r.get("converge_m") is not None else ""
                    print(f"  {case.name:20s} {r['method']:20s} seed {seed:2d} completed={r['completed']} mean "
                          f"{r['mean_dev_cm']:.0f} cm max {r['max_dev_cm']:.0f} cm final {r['final_error_cm']:.0f} cm"
                          f"{conv}", flush=True)
            if args.json:  # after every scenario: a long run cut short keeps what it measured
                args.json.write_text(json.dumps(rows, indent=2))
    air = "calm air" if args.calm else "light wind, noisy response"
    print(f"\nClosed loop in the simulator ({air}), deviation from the taught path (ground truth); {_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("scenario", "scenario", None), ("method", "method", None),
                              ("seed", "seed", None),
                              ("completed", "completed", None), ("mean_dev_cm", "mean dev cm", ".0f"),
                              ("max_dev_cm", "max dev cm", ".0f"), ("final_error_cm", "final err cm", ".0f"),
                              ("converge_m", "to 10 cm m", ".1f"), ("loop_hz", "loop Hz", ".1f")]))
    if args.repeats > 1:
        print(f"\nOver {args.repeats} seeds per case (mean dev: mean over the completed flights; max dev: median and "
              "worst over the flights that tracked)")
        print(format_table(seed_summary(rows), [
            ("route", "route", None), ("scenario", "scenario", None), ("method", "method", None),
            ("completed", "completed", None), ("tracked", "tracked", None), ("mean_dev_cm", "mean dev cm", ".0f"),
            ("median_max_dev_cm", "median max cm", ".0f"), ("worst_max_dev_cm", "worst max cm", ".0f")]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


def seed_summary(rows: list[dict]) -> list[dict]:
    """One row per route, scenario and method over its seeds."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["route"], r["scenario"], r["method"]), []).append(r)
    out = []
    for (route, scenario, method), rs in groups.items():
        done = [r for r in rs if r["completed"]]
        maxes = [r["max_dev_cm"] for r in rs if np.isfinite(r["max_dev_cm"])]  # NaN: never tracked, never followed
        out.append({"route": route, "scenario": scenario, "method": method, "completed": f"{len(done)}/{len(rs)}",
                    "tracked": f"{len(maxes)}/{len(rs)}",
                    "mean_dev_cm": float(np.mean([r["mean_dev_cm"] for r in done])) if done else None,
                    "median_max_dev_cm": float(np.median(maxes)) if maxes else None,
                    "worst_max_dev_cm": float(np.max(maxes)) if maxes else None})
    return out


if __name__ == "__main__":
    main()
