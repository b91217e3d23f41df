"""The lateral offset from the images, one frame at a time, against ground truth.

Each route is taught in the simulator (its own pilot and wind; the nodes' true poses are recorded). Then, beside
every second node, views are rendered at random offsets: sideways up to +-0.4 m, along +-0.6 m, heading +-6
degrees, height +-0.1 m, by day and at night (the route was taught in summer by day), and with `--seasons` in
other seasons of the same world (autumn, winter: snow on the ground). Each view is measured against the node as
the repeat loop does (its depth from the node and a neighbour, the robust pose fit), both ways the loop matches:
`guided` (pairs that move by about the image shift, as a repeat step, whose shift comes from place recognition)
and `mutual` (mutual nearest neighbours, without a shift). The table gives the share of views measured and used
(std within lateral.max_measurement_std_m), the error of the used ones (also apart on straights and in turns),
their reported standard deviation and how well it matches the error (z = error / std), the slope a of
measured = a * true + b (1: the offset is measured at its full size; less: shrunk towards the taught path, which
the reported std does not show) and the cost. `--max-offset-m` widens the sideways offsets (the slope shows best
over a wide range).

    python bench/lateral.py [--routes default curved] [--conditions day night] [--seasons summer winter]
                            [--max-offset-m 0.4] [--views 4] [--json FILE]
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
from tnr_air.localize.lateral import LateralEstimator
from tnr_air.route import RouteMap
from tnr_air.sim.scenario import load_scenario
from tnr_air.sim.seasons import SEASONS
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


MATCHING = ("guided", "mutual")


def summary(name: str, season: str, condition: str, matching: str, views: int, found: list, max_std: float,
            with_depth: float, structure_ms: float) -> dict:
    """One row: `found` holds (true offset, measured offset, std, in a turn, ms) of the measured views; those with
    std within `max_std` are used."""
    measured = len(found)
    used = [f for f in found if f[2] <= max_std]
    t, m, s, turn = (np.array([u[i] for u in used]) for i in range(4)) if used else (np.zeros(0),) * 4
    turn = turn.astype(bool)
    e = m - t
    rms = (lambda x: 100 * float(np.sqrt(np.mean(x ** 2))) if len(x) else None)
    return {"route": name, "season": season, "condition": condition, "matching": matching, "views": views,
            "nodes_with_depth": 100 * with_depth, "measured": 100 * measured / max(views, 1),
            "used": 100 * len(e) / max(views, 1), "rms_cm": rms(e),
            "median_cm": 100 * float(np.median(np.abs(e))) if len(e) else None,
            "p90_cm": 100 * float(np.quantile(np.abs(e), 0.9)) if len(e) else None,
            "max_cm": 100 * float(np.abs(e).max()) if len(e) else None,
            "std_cm": 100 * float(np.median(s)) if len(e) else None,
            "z_rms": float(np.sqrt(np.mean((e / s) ** 2))) if len(e) else None,
            "slope": float(np.polyfit(t, m, 1)[0]) if len(e) > 2 else None,
            "turn_rms_cm": rms(e[turn]), "straight_rms_cm": rms(e[~turn]),
            "measure_ms": float(np.median([f[4] for f in found])) if found else None, "structure_ms": structure_ms}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--conditions", nargs="+", default=["day", "night"])
    ap.add_argument("--seasons", nargs="+", default=["summer"], choices=SEASONS,
                    help="seasons of the world the views are rendered in (the route is taught in summer)")
    ap.add_argument("--max-offset-m", type=float, default=0.4, help="sideways offsets up to this (default 0.4)")
    ap.add_argument("--views", type=int, default=4, help="views per node")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if not 0 < args.max_offset_m <= 3:
        ap.error("--max-offset-m must be in (0, 3]")
    _common.set_threads(2)
    rows = []
    for name in args.routes:
        scenario, cfg, extractor, hos = scenario_setup(name)
        with tempfile.TemporaryDirectory() as tmp:
            route_path = Path(tmp) / "route.db"
            truth = teach_with_truth(scenario, cfg, route_path)
            with RouteMap.open(route_path) as route:
                lateral = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
                t0 = time.perf_counter()
                nodes = [k for k in range(0, len(route) - 2, 2) if lateral.structure(k) is not None]
                structure_ms = 1e3 * (time.perf_counter() - t0) / max(1, len(range(0, len(route) - 2, 2)))
                with_depth = len(nodes) / max(1, len(range(0, len(route) - 2, 2)))
                yaw = route.poses()[:, 3]
                for season in args.seasons:
                    world = dataclasses.replace(scenario, scene=dataclasses.replace(scenario.scene,
                                                                                    season=season)).build_world()
                    for condition in args.conditions:
                        lighting = dataclasses.replace(scenario.lighting, condition=condition)
                        rng = np.random.default_rng(7)  # the same views in every season and light
                        found = {m: [] for m in MATCHING}
                        views = 0
                        with SimVehicle(scenario, world=world, lighting=lighting) as sim:
                            for k in range(0, len(route) - 2, 2):
                                for _ in range(args.views):
                                    offset = rng.uniform(-args.max_offset_m, args.max_offset_m)
                                    pose = truth[k].moved(forward_m=rng.uniform(-0.6, 0.6), right_m=offset,
                                                          down_m=rng.uniform(-0.1, 0.1),
                                                          yaw_rad=math.radians(rng.uniform(-6, 6)))
                                    views += 1
                                    if lateral.structure(k) is None:
                                        continue
                                    query = extractor.extract(sim.render(pose))
                                    turn = abs(math.remainder(yaw[k + 1] - yaw[k], 2 * math.pi)) > TURN_RAD
                                    shift = hos.compare(query, [route.features(k)])[0]
                                    for matching in MATCHING:
                                        if matching == "guided" and shift.dx is None:
                                            continue  # no shift: the loop has no place match either
                                        t1 = time.perf_counter()
                                        # as a repeat step measures (the fit starts at the shift's heading)
                                        m, _ = lateral.measure(query, k, (shift.dx, shift.dy)
                                                               if matching == "guided" else None)
                                        ms = 1e3 * (time.perf_counter() - t1)
                                        if m is not None:
                                            found[matching].append((offset, m.lateral_m, m.std_m, turn, ms))
                        for matching in MATCHING:
                            rows.append(summary(name, season, condition, matching, views, found[matching],
                                                cfg.lateral.max_measurement_std_m, with_depth, structure_ms))
                            r = rows[-1]
                            print(f"  {name} {season} {condition} {matching}: used {r['used']:.0f}% of {views}, "
                                  f"RMS {r['rms_cm'] or float('nan'):.1f} cm, slope {r['slope'] or float('nan'):.2f}",
                                  flush=True)
    print(f"\nLateral offset per frame against ground truth (offsets up to +-{args.max_offset_m:g} m; the route taught "
          f"in summer by day); {_common.machine()}")
    print(format_table(rows, [
        ("route", "route", None), ("season", "season", None), ("condition", "condition", None),
        ("matching", "matching", None), ("views", "views", None), ("measured", "measured %", ".0f"),
        ("used", "used %", ".0f"), ("rms_cm", "RMS cm", ".1f"), ("median_cm", "median cm", ".1f"),
        ("p90_cm", "p90 cm", ".1f"), ("max_cm", "max cm", ".1f"), ("std_cm", "median std cm", ".1f"),
        ("z_rms", "z RMS", ".2f"), ("slope", "slope", ".2f"), ("straight_rms_cm", "straight RMS cm", ".1f"),
        ("turn_rms_cm", "turn RMS cm", ".1f"), ("measure_ms", "ms/frame", ".1f")]))
    per_route = {r["route"]: r for r in rows}
    print("nodes with depth: " + ", ".join(f"{n} {r['nodes_with_depth']:.0f}%" for n, r in per_route.items())
          + "; depth per node (once, cached): "
          + ", ".join(f"{n} {r['structure_ms']:.0f} ms" for n, r in per_route.items()))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
