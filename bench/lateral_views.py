"""The lateral offset through a learned view, one frame at a time, against ground truth.

Each route is taught in the simulator in summer by day (the nodes' true poses recorded). Then, per season, a
learning flight at dusk leaves a view at every node, off the taught path by a known, slowly varying amount
(8-22 cm right, 0.1 m ahead, a few degrees turned), with its image shift to the taught view, as a repeat learns
them (one flight: each view has its neighbours as partners). Beside every second node, night frames of the same
season are rendered at random offsets (sideways +-0.3 m, along +-0.25 m, heading +-5 degrees), matched to the
node's learned view (the shift composed to the taught view, as the loop does) and measured four ways:

- `taught`: against the taught node directly (what a route that never learned has);
- `chain`: the taught node's 3-D points found in the learned view, the frame matched to those (before the views
  had depth of their own);
- `own`: the view's own 3-D points (triangulated with its flight's neighbouring views, placed by the view's pose
  measured against the taught node): what the repeat does;
- `own, true pose`: the same with the view's true pose, which shows what the view's measured pose costs.

The table gives the share of frames measured and used (std within lateral.max_measurement_std_m), the error of
the used ones (median, p90), the correspondences, z RMS (error / reported std), and the error of the views'
measured poses (median, and the slope a of measured = a * true + b: 1 is unbiased, less is shrunk towards the
taught path).

    python bench/lateral_views.py [--routes default curved] [--seasons summer autumn winter] [--json FILE]
"""

import argparse
import dataclasses
import json
import math
import tempfile
from pathlib import Path

import _common  # noqa: F401
import numpy as np
from lateral import scenario_setup, teach_with_truth

from tnr_air.localize.lateral import LateralEstimator, OffsetMeasurement, measure_offset
from tnr_air.route import RouteMap
from tnr_air.table import format_table
from tnr_air.vehicles.sim import SimVehicle
from tnr_air.vpr.views import ExperienceList, ViewCache

VIEW_AHEAD_M = 0.1
METHODS = ("taught", "chain", "own", "own, true pose")


class TruePoses(LateralEstimator):
    """The estimator with every learned view's pose against its node given, not measured."""

    def __init__(self, *args, poses: dict, **kwargs):
        super().__init__(*args, **kwargs)
        self.true_poses = poses

    def view_pose(self, node, exp_id, feats, shift_px):
        right, yaw = self.true_poses[exp_id]
        return OffsetMeasurement(right, 0.01, VIEW_AHEAD_M, yaw, 100, node)


def summary(name: str, season: str, method: str, frames: int, found: list, max_std: float) -> dict:
    used = [(err, std, points) for err, std, points in found if std <= max_std]
    e = np.abs([u[0] for u in used]) if used else np.zeros(0)
    return {"route": name, "season": season, "method": method, "frames": frames,
            "measured": 100 * len(found) / frames, "used": 100 * len(used) / frames,
            "median_cm": 100 * float(np.median(e)) if used else None,
            "p90_cm": 100 * float(np.quantile(e, 0.9)) if used else None,
            "points": float(np.median([u[2] for u in used])) if used else None,
            "z_rms": float(np.sqrt(np.mean([(u[0] / u[1]) ** 2 for u in used]))) if used else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--seasons", nargs="+", default=["summer", "autumn", "winter"])
    ap.add_argument("--frames", type=int, default=2, help="night frames per second node")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _common.set_threads(2)
    rows, pose_rows = [], []
    for name in args.routes:
        scenario, cfg, extractor, hos = scenario_setup(name)
        with tempfile.TemporaryDirectory() as tmp:
            route_path = Path(tmp) / "route.db"
            print(f"{name}: teaching in summer by day", flush=True)
            truth = teach_with_truth(scenario, cfg, route_path)
            with RouteMap.open(route_path) as route:
                for season in args.seasons:
                    def lit(condition):
                        return dataclasses.replace(scenario, lighting=dataclasses.replace(
                            scenario.lighting, condition=condition), scene=dataclasses.replace(scenario.scene,
                                                                                               season=season))
                    rng = np.random.default_rng(11)
                    views, ids, true_pose = ExperienceList(), {}, {}
                    with SimVehicle(lit("dusk")) as dusk:
                        for k in range(len(route)):
                            right, yaw = 0.15 + 0.07 * math.sin(k / 4.0), math.radians(rng.uniform(-3, 3))
                            f = extractor.extract(dusk.render(truth[k].moved(forward_m=VIEW_AHEAD_M, right_m=right,
                                                                             yaw_rad=yaw)))
                            r = hos.compare(f, [route.features(k)])[0]
                            ids[k] = views.add(k, f, r.dx, r.dy, flight="dusk")
                            true_pose[ids[k]] = (right, yaw)
                    cache = ViewCache(views, len(route))
                    measured_lat = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
                    true_lat = TruePoses(route, cfg.camera, hos, cfg.lateral, poses=true_pose)
                    found = {m: [] for m in METHODS}
                    frames, placed = 0, []  # placed: (true, measured) lateral of the views with points of their own
                    with SimVehicle(lit("night")) as night:
                        for k in range(0, len(route) - 2, 2):
                            view = cache.view_of_node(ids[k])
                            structure = measured_lat.structure(k)
                            for _ in range(args.frames):
                                offset = rng.uniform(-0.3, 0.3)
                                q = extractor.extract(night.render(truth[k].moved(
                                    forward_m=rng.uniform(-0.25, 0.25), right_m=offset,
                                    yaw_rad=math.radians(rng.uniform(-5, 5)))))
                                frames += 1
                                r = hos.compare(q, [view.features])[0]
                                if r.dx is None or structure is None:
                                    continue
                                vdx, vdy = view.shift_px
                                shift = (r.dx + vdx, r.dy + vdy)
                                heading0 = -math.atan(shift[0] / measured_lat.K[0, 0])
                                got = {
                                    "taught": measure_offset(q, route.features(k), structure, measured_lat.K, hos,
                                                             cfg.lateral, heading0, shift),
                                    "chain": measure_offset(q, route.features(k), structure, measured_lat.K, hos,
                                                            cfg.lateral, heading0, shift,
                                                            view=(view.features, view.shift_px)),
                                    "own": measured_lat.measure(q, k, shift, view)[0],
                                    "own, true pose": true_lat.measure(q, k, shift, view)[0]}
                                for method, m in got.items():
                                    if m is not None:
                                        found[method].append((m.lateral_m - offset, m.std_m, m.points))
                            if measured_lat.has_view_structure(ids[k]) and measured_lat.view_structure(k, view):
                                pose = measured_lat.view_pose(k, ids[k], view.features, view.shift_px)
                                placed.append((true_pose[ids[k]][0], pose.lateral_m))
                    for method in METHODS:
                        rows.append(summary(name, season, method, frames, found[method],
                                            cfg.lateral.max_measurement_std_m))
                    t, e = np.array(placed).T if placed else (np.zeros(0), np.zeros(0))
                    pose_rows.append({"route": name, "season": season, "views": frames // args.frames,
                                      "placed": len(t),
                                      "median_cm": 100 * float(np.median(np.abs(e - t))) if len(t) else None,
                                      "p90_cm": 100 * float(np.quantile(np.abs(e - t), 0.9)) if len(t) else None,
                                      "slope": float(np.polyfit(t, e, 1)[0]) if len(t) > 2 else None})
                    own = rows[-2]
                    print(f"  {season}: {frames} night frames, through the view's own points used "
                          f"{own['used']:.0f}%, median {own['median_cm'] or float('nan'):.1f} cm", flush=True)
    print(f"\nNight frames through a dusk view, lateral offset against ground truth; {_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("season", "season", None), ("method", "method", None),
                              ("frames", "frames", None), ("measured", "measured %", ".0f"), ("used", "used %", ".0f"),
                              ("median_cm", "median cm", ".1f"), ("p90_cm", "p90 cm", ".1f"),
                              ("points", "points", ".0f"), ("z_rms", "z RMS", ".2f")]))
    print("\nThe learned views' own poses against their taught nodes (those with 3-D points of their own)")
    print(format_table(pose_rows, [("route", "route", None), ("season", "season", None),
                                   ("views", "views flown through", None), ("placed", "with own points", None),
                                   ("median_cm", "median error cm", ".1f"), ("p90_cm", "p90 cm", ".1f"),
                                   ("slope", "slope", ".2f")]))
    if args.json:
        args.json.write_text(json.dumps({"frames": rows, "view_poses": pose_rows}, indent=2))


if __name__ == "__main__":
    main()
