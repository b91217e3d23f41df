"""Time per stage of one repeat step (extraction, recognition, filter, lateral offset, control) in a simulated
repeat, and of a step while not yet tracking (stage 1 over the whole route).

    python bench/repeat_step.py [--threads N] [--load N]
Runs the short demo route at the default working resolution and at the paper's 336 x 336. `--threads`: the
network's and torch's CPU threads (1: a proxy for a small board's core); `--load N`: N busy processes beside it
(started and ended by the bench). `total` is the loop's own time per frame: the lateral fit runs beside it in a
worker thread (`lateral` is the wait for it, `lateral fit (beside)` its own time, not in the total).
"""

import argparse
import dataclasses
import tempfile
from pathlib import Path

import _common  # noqa: F401
import numpy as np

from tnr_air.config import replace
from tnr_air.demo import RepeatCase, repeat_case, sim_config, teach_route
from tnr_air.features import create_extractor
from tnr_air.repeat import repeat
from tnr_air.route import RouteMap
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.scenario import load_scenario
from tnr_air.table import format_table
from tnr_air.values import Pose
from tnr_air.vehicles.sim import SimVehicle


def collector(stages: dict):
    def collect(info):
        if "extract" in info.stage_ms:  # steps that processed a new frame
            for k, v in info.stage_ms.items():
                stages.setdefault(k, []).append(v)
            for k, v in info.beside_ms.items():
                stages.setdefault(f"{k} (beside)", []).append(v)
            stages.setdefault("total", []).append(sum(info.stage_ms.values()))
    return collect


def never_tracking(sc, cfg, route_path: Path, seconds: float) -> list:
    """Step totals of a repeat whose filter never reaches TRACKING: stage 1 and stage 2 over its top K every
    frame, as at the start of a repeat or when lost."""
    cfg = replace(cfg, localize=replace(cfg.localize, tracking_after_updates=10 ** 9))
    start = pose_along(*sc.taught_path(), 0.3)
    totals = []
    with RouteMap.open(route_path) as route, SimVehicle(sc, start=Pose(start.x_m, start.y_m, start.z_m,
                                                                       start.yaw_rad)) as vehicle:
        repeat(vehicle, cfg, route, max_seconds=seconds, on_step=lambda i: totals.append(sum(i.stage_ms.values()))
               if "extract" in i.stage_ms and i.global_search else None)
    return totals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside it")
    ap.add_argument("--stage1-seconds", type=float, default=8.0, help="simulated seconds of never-tracking repeat")
    args = ap.parse_args()
    _common.set_threads(args.threads)
    sc = load_scenario(args.scenario)
    sc = dataclasses.replace(sc, route=sc.route[:3], control_period_s=0.1)
    base = sim_config(sc)
    base = replace(base, features=replace(base.features, threads=args.threads))
    rows = []
    runtime = create_extractor(base.features).runtime if base.features.extractor == "xfeat" else "-"
    load_before = _common.load_average()
    with _common.BusyLoad(args.load):
        for label, feats in (("default (352x288)", base.features),
                             ("336x336", replace(base.features, keep_aspect=False, working_width=336,
                                                 working_height=336))):
            cfg = replace(base, features=feats)
            with tempfile.TemporaryDirectory() as d:
                route = Path(d) / "route.db"
                xy, _ = teach_route(sc, cfg, route)
                stages: dict[str, list] = {}
                repeat_case(sc, cfg, route, xy, RepeatCase("normal start"), on_step=collector(stages))
                if label.startswith("default"):
                    stages["total, stage 1 (not tracking)"] = never_tracking(sc, cfg, route, args.stage1_seconds)
            for k, v in stages.items():
                a = np.array(v[5:] if len(v) > 10 else v)  # skip warm-up
                rows.append({"config": label, "stage": k, "median_ms": float(np.median(a)),
                             "p95_ms": float(np.percentile(a, 95)), "frames": len(a)})
    print(f"Repeat step, ms per frame (stage 1 runs only while not tracking); {args.threads} threads, xfeat on "
          f"{runtime}, {args.load} busy processes beside it; load average before: {load_before}; "
          f"{_common.machine()}")
    print(format_table(rows, [("config", "working size", None), ("stage", "stage", None),
                              ("median_ms", "median ms", ".1f"), ("p95_ms", "p95 ms", ".1f"),
                              ("frames", "frames", None)]))


if __name__ == "__main__":
    main()
