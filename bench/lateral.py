"""The lateral offset from the images, one frame at a time, against ground truth.

Each route is taught in the simulator (its own pilot and wind; the nodes' true poses are recorded). Then, beside
every second node, views are rendered at random offsets: sideways up to +-0.4 m, along +-0.6 m, heading +-6
degrees, height +-0.1 m, by day and at night (the route was taught by day). Each view is measured against the
node exactly as the repeat loop does (its depth from the node and a neighbour, the robust pose fit); the table
gives the share of views measured and used (std within lateral.max_measurement_std_m), the error of the used
ones (also apart on straights and in turns), their reported standard deviation and how well it matches the error
(z = error / std), and the cost.

    python bench/lateral.py [--routes default curved] [--views 4] [--json FILE]
"""

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from tnr_air.demo import sim_config
from tnr_air.features import create_extractor
from tnr_air.localize.lateral import LateralEstimator, measure_offset
from tnr_air.route import RouteMap
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table
from tnr_air.teach import ScriptedPilot, teach
from tnr_air.values import Pose
from tnr_air.vehicles.sim import SimVehicle
from tnr_air.vpr.hos import HistogramOfShifts


TURN_RAD = math.radians(5.0)  # a node whose next node is turned more than this is "in a turn"


def teach_with_truth(scenario, cfg, route_path: Path) -> dict[int, Pose]:
    """Teach the scenario's route; the true pose of the vehicle when each node was captured."""
    truth = {}
    vehicle = SimVehicle(scenario, start="teach")
    with vehicle:
        teach(vehicle, cfg, route_path, ScriptedPilot(scenario.pilot()),
              on_node=lambda index, _frame: truth.__setitem__(index, vehicle.true_pose))
    return truth


def scenario_setup(name: str):
    """The named scenario at the closed loop's 10 Hz, its configuration, extractor and histogram of shifts."""
    scenario = dataclasses.replace(load_scenario(name), control_period_s=0.1)
    cfg = sim_config(scenario)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor))
    return scenario, cfg, create_extractor(cfg.features), hos


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--conditions", nargs="+", default=["day", "night"])
    ap.add_argument("--views", type=int, default=4, help="views per node")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _common.set_threads(2)
    rows = []
    for name in args.routes:
        scenario, cfg, extractor, hos = scenario_setup(name)
        with tempfile.TemporaryDirectory() as tmp:
            route_path = Path(tmp) / "route.db"
            truth = teach_with_truth(scenario, cfg, route_path)
            world = scenario.build_world()
            with RouteMap.open(route_path) as route:
                lateral = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
                t0 = time.perf_counter()
                nodes = [k for k in range(0, len(route) - 2, 2) if lateral.structure(k) is not None]
                structure_ms = 1e3 * (time.perf_counter() - t0) / max(1, len(range(0, len(route) - 2, 2)))
                with_depth = len(nodes) / max(1, len(range(0, len(route) - 2, 2)))
                for condition in args.conditions:
                    lighting = dataclasses.replace(scenario.lighting, condition=condition)
                    rng = np.random.default_rng(7)
                    errors, stds, costs, measured, views, turning = [], [], [], 0, 0, []
                    yaw = route.poses()[:, 3]
                    with SimVehicle(scenario, world=world, lighting=lighting) as sim:
                        for k in range(0, len(route) - 2, 2):
                            for _ in range(args.views):
                                offset = rng.uniform(-0.4, 0.4)
                                pose = truth[k].moved(forward_m=rng.uniform(-0.6, 0.6), right_m=offset,
                                                      down_m=rng.uniform(-0.1, 0.1),
                                                      yaw_rad=math.radians(rng.uniform(-6, 6)))
                                views += 1
                                structure = lateral.structure(k)
                                if structure is None:
                                    continue
                                query = extractor.extract(sim.render(pose))
                                t1 = time.perf_counter()
                                m = measure_offset(query, route.features(k), structure, lateral.K, hos, cfg.lateral)
                                costs.append(time.perf_counter() - t1)
                                if m is None:
                                    continue
                                measured += 1
                                if m.std_m <= cfg.lateral.max_measurement_std_m:
                                    errors.append(m.lateral_m - offset)
                                    stds.append(m.std_m)
                                    turning.append(abs(math.remainder(yaw[k + 1] - yaw[k], 2 * math.pi)) > TURN_RAD)
                    e, s, turn = np.array(errors), np.array(stds), np.array(turning, bool)
                    rows.append({"route": name, "condition": condition, "views": views,
                                 "nodes_with_depth": 100 * with_depth, "measured": 100 * measured / views,
                                 "used": 100 * len(e) / views, "rms_cm": 100 * float(np.sqrt(np.mean(e ** 2))),
                                 "median_cm": 100 * float(np.median(np.abs(e))),
                                 "p90_cm": 100 * float(np.quantile(np.abs(e), 0.9)),
                                 "max_cm": 100 * float(np.abs(e).max()), "std_cm": 100 * float(np.median(s)),
                                 "z_rms": float(np.sqrt(np.mean((e / s) ** 2))),
                                 "turn_rms_cm": 100 * float(np.sqrt(np.mean(e[turn] ** 2))) if turn.any() else None,
                                 "straight_rms_cm": 100 * float(np.sqrt(np.mean(e[~turn] ** 2))),
                                 "measure_ms": 1e3 * float(np.median(costs)), "structure_ms": structure_ms})
                    r = rows[-1]
                    print(f"  {name} {condition}: used {r['used']:.0f}% of {views}, RMS {r['rms_cm']:.1f} cm, "
                          f"median {r['median_cm']:.1f} cm", flush=True)
    print(f"\nLateral offset per frame against ground truth; {_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("condition", "condition", None), ("views", "views", None),
                              ("nodes_with_depth", "nodes with depth %", ".0f"), ("measured", "measured %", ".0f"),
                              ("used", "used %", ".0f"), ("rms_cm", "RMS cm", ".1f"), ("median_cm", "median cm", ".1f"),
                              ("p90_cm", "p90 cm", ".1f"), ("max_cm", "max cm", ".1f"),
                              ("std_cm", "median std cm", ".1f"), ("z_rms", "z RMS", ".2f"),
                              ("straight_rms_cm", "straight RMS cm", ".1f"), ("turn_rms_cm", "turn RMS cm", ".1f"),
                              ("measure_ms", "ms/frame", ".1f"), ("structure_ms", "ms/node (depth)", ".0f")]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
