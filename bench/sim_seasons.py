"""How much the simulator's seasons change what learned features see: a route taught in summer by day, its places
seen again in summer, autumn and winter by day, at dusk and at night.

Teach views every `--spacing-m` along each route's taught path (summer, day); a query at every place, moved 0.3 m
forward and turned +-5 degrees (alternately), in each season x lighting. Each query is compared (histogram of
shifts, the repeat's extractor and settings) with every taught place: `similarity` is the mean HoS similarity to
its own place, `impostor` the mean best similarity among places at least 6 m away, `ratio` their quotient
(below ~1 the right place no longer stands out), `recall@1` the share whose best place is within one spacing of
the truth, and the shift error is |dx - (-fx tan(yaw))| against its own place (the image shift of far content).

    python bench/sim_seasons.py [--routes default curved] [--spacing-m 2] [--json FILE]   # ~2 min per route
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import _common
import numpy as np

from tnr_air.demo import sim_config
from tnr_air.features import create_extractor
from tnr_air.sim.geometry import PinholeCamera
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenario import load_scenario
from tnr_air.sim.seasons import SEASONS
from tnr_air.table import format_table
from tnr_air.vpr.hos import HistogramOfShifts, PaddedFeatures

LIGHTINGS = ("day", "dusk", "night")
YAW_DEG = 5.0
FORWARD_M = 0.3
IMPOSTOR_M = 6.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--routes", nargs="+", default=["default", "curved"])
    ap.add_argument("--spacing-m", type=float, default=2.0)
    ap.add_argument("--seasons", nargs="+", default=list(SEASONS), choices=SEASONS, help="summer is always taught")
    ap.add_argument("--lightings", nargs="+", default=list(LIGHTINGS), choices=LIGHTINGS)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _common.set_threads(2)
    rows = []
    t_start = time.perf_counter()
    for name in args.routes:
        scenario = load_scenario(name)
        cfg = sim_config(scenario)
        extractor = create_extractor(cfg.features)
        hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor))
        camera = PinholeCamera.from_config(scenario.camera)
        path, yaws = scenario.taught_path()
        length = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum())
        along = np.arange(args.spacing_m / 2, length, args.spacing_m)
        places = [pose_along(path, yaws, a / length) for a in along]
        refs = None
        for season in ["summer"] + [s for s in args.seasons if s != "summer"]:
            world = dataclasses.replace(scenario, scene=dataclasses.replace(scenario.scene, season=season)).build_world()
            renderer = Renderer(world, camera)
            if refs is None:  # summer comes first: the taught views
                refs = PaddedFeatures.stack([extractor.extract(renderer.render(p, scenario.lighting)) for p in places])
            if season not in args.seasons:
                continue
            for lighting_name in args.lightings:
                lighting = dataclasses.replace(scenario.lighting, condition=lighting_name)
                sims, impostors, hits, errors = [], [], [], []
                for k, p in enumerate(places):
                    yaw = math.radians(YAW_DEG * (1 if k % 2 else -1))
                    query = extractor.extract(renderer.render(p.moved(forward_m=FORWARD_M, yaw_rad=yaw), lighting,
                                                              t_s=0.1 * k))
                    res = hos.compare(query, refs)
                    s = np.array([r.similarity for r in res])
                    far = np.abs(along - along[k]) >= IMPOSTOR_M
                    sims.append(s[k])
                    impostors.append(s[far].max())
                    hits.append(abs(along[int(np.argmax(s))] - along[k]) <= args.spacing_m + 1e-6)
                    dx = res[k].dx
                    errors.append(abs(dx + camera.fx * math.tan(yaw)) if dx is not None else math.inf)
                e = np.array(errors)
                rows.append({"route": name, "season": season, "lighting": lighting_name, "places": len(places),
                             "similarity": float(np.mean(sims)), "impostor": float(np.mean(impostors)),
                             "ratio": float(np.mean(sims) / max(np.mean(impostors), 1e-9)),
                             "recall_at_1": 100 * float(np.mean(hits)), "dx_median_err": float(np.median(e)),
                             "dx_within_20": 100 * float(np.mean(e <= 20))})
                r = rows[-1]
                print(f"  {name} summer/day -> {season}/{lighting_name}: similarity {r['similarity']:.2f}, "
                      f"ratio {r['ratio']:.2f}, recall@1 {r['recall_at_1']:.0f}%", flush=True)
    print(f"\nTaught in summer by day, seen again in each season and light ({time.perf_counter() - t_start:.0f} s); "
          f"{_common.machine()}")
    print(format_table(rows, [("route", "route", None), ("season", "season", None), ("lighting", "lighting", None),
                              ("places", "places", None), ("similarity", "similarity", ".2f"),
                              ("impostor", "impostor", ".2f"), ("ratio", "ratio", ".2f"),
                              ("recall_at_1", "recall@1 %", ".0f"), ("dx_median_err", "dx median err px", ".1f"),
                              ("dx_within_20", "dx within 20 px %", ".0f")]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
