"""Render speed of the simulator: frames per second per scene x lighting condition x resolution.

Poses follow the taught path of the `default` (outdoor) and `corridor` scenarios, with a slow yaw sway, so
every frame sees a different part of the world. fps = 1 / median frame time. One Python thread; OpenCV may
use both cores.

    python bench/sim_render.py              # about a minute on a 2-core CPU
    python bench/sim_render.py --frames 20  # quicker
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine  # noqa: E402

from tnr_air.sim.geometry import PinholeCamera  # noqa: E402
from tnr_air.sim.lighting import Lighting  # noqa: E402
from tnr_air.sim.pilot import pose_along  # noqa: E402
from tnr_air.sim.render import Renderer  # noqa: E402
from tnr_air.sim.scenario import load_scenario  # noqa: E402

RESOLUTIONS = ((336, 336), (960, 720))
CONDITIONS = (("day", Lighting(condition="day")), ("dusk", Lighting(condition="dusk")),
              ("night", Lighting(condition="night")),
              ("day + motion blur", Lighting(condition="day", motion_blur=True, shutter_s=0.02)))
SCENES = (("outdoor", "default"), ("corridor", "corridor"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per cell (default 60)")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"{'scene':10s} {'condition':18s} {'resolution':>10s} {'fps':>7s} {'ms/frame':>9s}")
    for scene_name, scenario_name in SCENES:
        sc = load_scenario(scenario_name)
        t0 = time.perf_counter()
        world = sc.build_world()
        build_s = time.perf_counter() - t0
        path, yaws = sc.taught_path()
        poses = [pose_along(path, yaws, (k + 0.5) / args.frames,
                            yaw_offset_rad=math.radians(10) * math.sin(k / 5)) for k in range(args.frames)]
        for w, h in RESOLUTIONS:
            r = Renderer(world, PinholeCamera.from_fov(w, h, sc.camera.hfov_deg))
            for cond_name, lighting in CONDITIONS:
                r.render(poses[0], lighting)  # the first frame of a condition builds its sky
                times = []
                for k, p in enumerate(poses):
                    t0 = time.perf_counter()
                    r.render(p, lighting, t_s=k * 0.05, body_velocity=(1.0, 0.0, 0.0, 0.5))
                    times.append(time.perf_counter() - t0)
                dt = sorted(times)[len(times) // 2]  # the median resists other processes' bursts
                print(f"{scene_name:10s} {cond_name:18s} {f'{w}x{h}':>10s} {1 / dt:7.1f} {dt * 1000:9.1f}",
                      flush=True)
        print(f"{scene_name:10s} world: {len(world.quads)} quads, built in {build_s:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
