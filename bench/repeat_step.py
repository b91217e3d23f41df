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
The simulator renders a frame in the loop's thread (about 45 ms here), and work beside the loop gets that time
on the other core for free, which a real camera does not give it. The simulated flights therefore extract in the
loop (`features.extract_ahead: off`): their rows are each stage's work, one after the other. `--replay-rounds N`
replays one recorded flight's frames in real time, as a camera delivers them (30 fps, stamped on arrival), through
the same repeat loop on a vehicle that costs nothing: N rounds of the default, of extracting ahead always and of
extracting in the loop, in turn, tracking and never tracking. Its rows: the loop's stages as above (extracting
ahead, `extract` is the wait for it and `extract (beside)` its own time), `frame age at command` (from the frame's
arrival to its command, wall ms) and `period` (between frames acted on); the lines after the table give the share
of the camera's frames acted on.
`--before-rounds N`: then N rounds of the default size and of the same with the recognition before the finalists
and ONNX Runtime's histogram of shifts (`BEFORE`), one after the other, pooled: both see the same load.
"""

import argparse
import dataclasses
import tempfile
import time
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
from tnr_air.values import Frame, Telemetry
from tnr_air.vehicles.base import Vehicle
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


class ReplayVehicle(Vehicle):
    """A recorded flight's frames as a camera delivers them, in real time: frame i arrives `times[i]` seconds
    after the first command and is stamped on arrival; the telemetry is the recorded true pose and its velocity;
    commands go nowhere. Until the first command (the loop's warm-up) frame 0 is the newest."""

    name = "replay"

    def __init__(self, times: np.ndarray, images: list, poses: np.ndarray):
        self.times, self.images, self.poses = times, images, poses  # poses (N, 4): x, y, z (down), yaw
        self.velocities = np.gradient(poses[:, :3], times, axis=0) if len(times) > 1 else np.zeros((1, 3))
        self._t0: float | None = None

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def takeoff(self, height_m=None) -> None:
        pass

    def land(self) -> None:
        pass

    def send_velocity(self, cmd) -> None:
        if self._t0 is None:
            self._t0 = time.monotonic()

    def index(self) -> int:
        """The newest frame delivered by now."""
        if self._t0 is None:
            return 0
        return max(0, int(np.searchsorted(self.times, time.monotonic() - self._t0, side="right")) - 1)

    def latest_frame(self):
        i = self.index()
        return Frame(self.images[i], (self._t0 or time.monotonic()) + float(self.times[i]), i)

    def telemetry(self) -> Telemetry:
        i = self.index()
        x, y, z, yaw = (float(v) for v in self.poses[i])
        return Telemetry(stamp=time.monotonic(), altitude_m=-z, yaw_rad=yaw,
                         velocity_ned_m_s=tuple(float(v) for v in self.velocities[i]), position_ned_m=(x, y, z),
                         armed=True, flying=True)


def record_flight(sc, cfg, route_path: Path, xy) -> ReplayVehicle:
    """The frames, sim times and true poses of one simulated repeat flown with a frame every camera period."""
    times, images, poses = [], [], []

    def keep(info):
        if info.frame is not None and info.true_pose is not None:
            times.append(info.t_s)
            images.append(info.frame)
            poses.append(info.true_pose)

    sc = dataclasses.replace(sc, control_period_s=sc.camera_period_s)
    repeat_case(sc, replace(cfg, features=replace(cfg.features, extract_ahead="off")), route_path, xy,
                RepeatCase("normal start"), on_step=keep)
    t = np.asarray(times) - times[0]
    return ReplayVehicle(t, images, np.asarray(poses, np.float64))


def replay(recorded: ReplayVehicle, cfg, route_path: Path, stages: dict, prefix: str = "") -> tuple[int, int]:
    """The recorded flight replayed in real time through the repeat loop; per-stage times (`prefix`ed) into
    `stages`, with the frame's age at its command and the period between frames acted on. Returns (frames acted
    on, frames the camera delivered meanwhile)."""
    vehicle = ReplayVehicle(recorded.times, recorded.images, recorded.poses)
    acted = []

    def on_step(info):
        if "extract" not in info.stage_ms:
            return
        work = sum(info.stage_ms.values())
        acted.append((time.monotonic(), vehicle.index()))
        for k, v in info.stage_ms.items():
            stages.setdefault(f"{prefix}{k}", []).append(v)
        for k, v in info.beside_ms.items():
            stages.setdefault(f"{prefix}{k} (beside)", []).append(v)
        stages.setdefault(f"{prefix}total", []).append(work)
        stages.setdefault(f"{prefix}frame age at command", []).append(1e3 * info.frame_age_s + work)

    with RouteMap.open(route_path) as route:
        repeat(vehicle, cfg, route, takeoff=False, max_seconds=float(recorded.times[-1]),
               period_s=float(np.median(np.diff(recorded.times))), on_step=on_step)
    stages.setdefault(f"{prefix}period", []).extend(1e3 * np.diff([a[0] for a in acted[5:]]))
    return len(acted) - 5, acted[-1][1] - acted[5][1] + 1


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
    ap.add_argument("--replay-rounds", type=int, default=0, metavar="N",
                    help="then N rounds of a recorded flight replayed in real time, extracting ahead and in the loop")
    ap.add_argument("--replay-only", action="store_true", help="only the replay (with --replay-rounds)")
    args = ap.parse_args()
    _common.set_threads(args.threads)
    sc = load_scenario(args.scenario)
    sc = dataclasses.replace(sc, route=sc.route[:3], control_period_s=0.1)
    base = sim_config(sc)
    base = replace(base, features=replace(base.features, threads=args.threads))
    in_loop = replace(base, features=replace(base.features, extract_ahead="off"))
    rows = []
    runtime = create_extractor(base.features).runtime if base.features.extractor == "xfeat" else "-"
    load_before = _common.load_average()
    with _common.BusyLoad(args.load):
        runs = [("default (352x288)", base.features, 0),
                ("336x336", replace(base.features, keep_aspect=False, working_width=336, working_height=336), 0)]
        if args.experiences:  # in the order 0, N, N, 0 and pooled: a load that drifts over the run cancels
            order = (0, args.experiences, args.experiences, 0)
            runs = [(f"default, {n} experiences/node", base.features, n) for n in order]
        runs = [(label, replace(base, features=replace(feats, extract_ahead="off")), n) for label, feats, n in runs]
        old = load_config(overrides=BEFORE)
        old = replace(in_loop, hos=old.hos, vpr=old.vpr)
        runs += [("default, rounds", in_loop, 0), ("default, rounds, before", old, 0)] * args.before_rounds
        if args.replay_only:
            runs = []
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
    replays = {}
    if args.replay_rounds:
        with tempfile.TemporaryDirectory() as d:
            route = Path(d) / "route.db"
            xy, _ = teach_route(sc, base, route)
            recorded = record_flight(sc, base, route, xy)
            modes = [("replay, default (extract ahead while not tracking)", "auto"),
                     ("replay, extract ahead always", "always"), ("replay, extract in the loop", "off")]
            if base.features.threads < 2:
                modes = modes[::2]  # on one core auto is off
            never = replace(base.localize, tracking_after_updates=10 ** 9)
            for _ in range(args.replay_rounds):
                for label, setting in modes:
                    cfg = replace(base, features=replace(base.features, extract_ahead=setting))
                    stages = pooled.setdefault(label, {})
                    got = replay(recorded, cfg, route, stages)
                    got1 = replay(recorded, replace(cfg, localize=never), route, stages, "stage 1: ")
                    n = replays.setdefault(label, [0, 0, 0, 0])
                    for j, v in enumerate(got + got1):
                        n[j] += v
    for label, stages in pooled.items():
        for k, v in stages.items():
            a = np.array(v)
            rows.append({"config": label, "stage": k, "median_ms": float(np.median(a)),
                         "p95_ms": float(np.percentile(a, 95)), "frames": len(a)})
    print(f"Repeat step, ms per frame (stage 1 runs only while not tracking); {args.threads} threads, xfeat on "
          f"{runtime}, replays with features.extract_ahead {base.features.extract_ahead}, {args.load} busy processes "
          f"beside it; load average before: {load_before}; "
          f"{_common.machine()}")
    print(format_table(rows, [("config", "working size", None), ("stage", "stage", None),
                              ("median_ms", "median ms", ".1f"), ("p95_ms", "p95 ms", ".1f"),
                              ("frames", "frames", None)]))
    for label, (acted, delivered, acted1, delivered1) in replays.items():
        print(f"{label}: acted on {acted} of {delivered} frames delivered ({100 * acted / delivered:.0f}%) "
              f"tracking, {acted1} of {delivered1} ({100 * acted1 / delivered1:.0f}%) never tracking "
              f"({1 / float(np.median(np.diff(recorded.times))):.0f} fps)")


if __name__ == "__main__":
    main()
