"""Time per stage of one repeat step (extraction, recognition, filter, lateral offset, control) in a simulated
repeat, and of a step while not yet tracking (stage 1 over the whole route).

    python bench/repeat_step.py [--threads N] [--load N] [--experiences N] [--before-rounds N]
Runs the short demo route at the default working resolution and at the paper's 336 x 336. `--experiences N`:
instead, the default resolution twice in one run, on the taught route and on the same route with N learned
experiences per node (the node's own features moved 8 px and their descriptors perturbed: as many keypoints as
a real view, so the cost is a real one; the shift to the taught view is known). `--threads`: the
network's and torch's CPU threads (1: a proxy for a small board's core); `--load N`: N busy processes beside it
(started and ended by the bench). `total` is the loop's own time per frame: the lateral fit runs beside it in a
worker thread (`lateral` is the wait for it, `lateral fit (beside)` its own time, not in the total).
`--before-rounds N`: then N rounds of the default size and of the same with the recognition before the finalists
and ONNX Runtime's histogram of shifts (`BEFORE`), one after the other, pooled: both see the same load.
"""

import argparse
import dataclasses
import tempfile
from pathlib import Path

import _common  # noqa: F401
import cv2
import numpy as np

from tnr_air.config import load_config, replace
from tnr_air.demo import RepeatCase, repeat_case, sim_config, teach_route
from tnr_air.features import create_extractor
from tnr_air.repeat import repeat
from tnr_air.route import RouteMap
from tnr_air.route.experiences import ExperienceWriter
from tnr_air.features.base import Features
from tnr_air.vpr.global_descriptor import pooled_descriptor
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


def add_experiences(route_path: Path, per_node: int, seed: int = 0) -> int:
    """`per_node` learned experiences for every node of the route: its features moved by (8, 0) px with noisy
    descriptors, as the store writes a learned view. Returns how many were added."""
    rng = np.random.default_rng(seed)
    with RouteMap.open(route_path) as route:
        views = [(i, route.features(i), cv2.cvtColor(route.image(i), cv2.COLOR_RGB2BGR)) for i in range(len(route))]
    added = 0
    with ExperienceWriter.open(route_path, max_per_node=per_node) as writer:
        for node, f, image in views:
            for _ in range(per_node):
                d = f.descriptors + rng.normal(0.0, 0.05, f.descriptors.shape).astype(np.float32)
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                moved = Features(f.keypoints + np.float32([8.0, 0.0]), d, f.scores, f.image_size, f.scale)
                writer.add(node, moved, pooled_descriptor(moved), image, 8.0, 0.0, None, 5.0, 100.0, {},
                           "bench")
                added += 1
    return added


# the recognition before the camera-rate work's second round: torch's histogram of shifts, every candidate of a
# global search with every keypoint
BEFORE = {"hos": {"runtime": "torch"}, "vpr": {"finalists": 0}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--load", type=int, default=0, help="busy processes beside it")
    ap.add_argument("--stage1-seconds", type=float, default=8.0, help="simulated seconds of never-tracking repeat")
    ap.add_argument("--experiences", type=int, default=0, metavar="N",
                    help="compare the taught route with the route holding N learned experiences per node")
    ap.add_argument("--before-rounds", type=int, default=0, metavar="N",
                    help="then N rounds of the default size against BEFORE, in turn")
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
        runs = [("default (352x288)", base.features, 0),
                ("336x336", replace(base.features, keep_aspect=False, working_width=336, working_height=336), 0)]
        if args.experiences:  # in the order 0, N, N, 0 and pooled: a load that drifts over the run cancels
            order = (0, args.experiences, args.experiences, 0)
            runs = [(f"default, {n} experiences/node", base.features, n) for n in order]
        runs = [(label, replace(base, features=feats), n) for label, feats, n in runs]
        old = load_config(overrides=BEFORE)
        old = replace(base, hos=old.hos, vpr=old.vpr)
        runs += [("default, rounds", base, 0), ("default, rounds, before", old, 0)] * args.before_rounds
        pooled: dict[str, dict[str, list]] = {}
        for label, cfg, per_node in runs:
            with tempfile.TemporaryDirectory() as d:
                route = Path(d) / "route.db"
                xy, _ = teach_route(sc, cfg, route)
                if per_node:
                    add_experiences(route, per_node)
                stages = pooled.setdefault(label, {})
                before = {k: len(v) for k, v in stages.items()}
                repeat_case(sc, cfg, route, xy, RepeatCase("normal start"), on_step=collector(stages))
                if label.startswith("default"):
                    stages.setdefault("total, stage 1 (not tracking)", []).extend(
                        never_tracking(sc, cfg, route, args.stage1_seconds))
                for k, v in stages.items():  # skip this flight's warm-up
                    start = before.get(k, 0)
                    if len(v) - start > 10:
                        del v[start:start + 5]
    for label, stages in pooled.items():
        for k, v in stages.items():
            a = np.array(v)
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
