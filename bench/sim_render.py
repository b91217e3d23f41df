"""Render speed of the simulator: frames per second per scene x season x lighting condition x resolution.

Poses follow the taught path of the `default` (outdoor, in each season) and `corridor` scenarios, with a slow yaw
sway, so every frame sees a different part of the world. fps = 1 / median frame time. One Python thread; OpenCV
may use both cores.

    python bench/sim_render.py                                # about two minutes on a 2-core CPU
    python bench/sim_render.py --frames 20 --seasons summer   # quicker
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _common import machine  # noqa: E402

from tnr_air.sim.geometry import PinholeCamera  # noqa: E402
from tnr_air.sim.lighting import Lighting  # noqa: E402
from tnr_air.sim.pilot import pose_along  # noqa: E402
from tnr_air.sim.render import Renderer  # noqa: E402
from tnr_air.sim.scenario import load_scenario  # noqa: E402
from tnr_air.sim.seasons import SEASONS  # noqa: E402

RESOLUTIONS = ((336, 336), (960, 720))
CONDITIONS = (("day", Lighting(condition="day")), ("dusk", Lighting(condition="dusk")),
              ("night", Lighting(condition="night")),
              ("day + motion blur", Lighting(condition="day", motion_blur=True, shutter_s=0.02)))
SCENES = (("outdoor", "default"), ("corridor", "corridor"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per cell (default 60)")
    ap.add_argument("--seasons", nargs="+", default=list(SEASONS), choices=SEASONS, help="outdoor seasons")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"{'scene':10s} {'season':7s} {'condition':18s} {'resolution':>10s} {'fps':>7s} {'ms/frame':>9s} "
          f"{'x first':>8s}")
    for scene_name, scenario_name in SCENES:
        base = load_scenario(scenario_name)
        # the seasons of a scene render the same poses in turn, frame by frame, so that other processes' load
        # falls on all of them alike; "x first" is the median per-frame ratio to the first season's time
        seasons = args.seasons if scene_name == "outdoor" else ["-"]
        worlds = {}
        for season in seasons:
            sc = base if season == "-" else dataclasses.replace(base, scene=dataclasses.replace(base.scene, season=season))
            t0 = time.perf_counter()
            worlds[season] = sc.build_world()
            print(f"{scene_name:10s} {season:7s} world: {len(worlds[season].quads)} quads, built in "
                  f"{time.perf_counter() - t0:.1f} s")
        path, yaws = base.taught_path()
        poses = [pose_along(path, yaws, (k + 0.5) / args.frames,
                            yaw_offset_rad=math.radians(10) * math.sin(k / 5)) for k in range(args.frames)]
        for w, h in RESOLUTIONS:
            cam = PinholeCamera.from_fov(w, h, base.camera.hfov_deg)
            renderers = {season: Renderer(world, cam) for season, world in worlds.items()}
            for cond_name, lighting in CONDITIONS:
                times = {season: [] for season in seasons}
                for r in renderers.values():
                    r.render(poses[0], lighting)  # the first frame of a condition builds its sky
                for k, p in enumerate(poses):
                    for season, r in renderers.items():
                        t0 = time.perf_counter()
                        r.render(p, lighting, t_s=k * 0.05, body_velocity=(1.0, 0.0, 0.0, 0.5))
                        times[season].append(time.perf_counter() - t0)
                first = np.asarray(times[seasons[0]])
                for season in seasons:
                    dt = float(np.median(times[season]))  # the median resists other processes' bursts
                    ratio = float(np.median(np.asarray(times[season]) / first))
                    print(f"{scene_name:10s} {season:7s} {cond_name:18s} {f'{w}x{h}':>10s} {1 / dt:7.1f} "
                          f"{dt * 1000:9.1f} {ratio:8.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
