"""Image sequences along a scenario's route: a teach or repeat traversal for `tnr-air eval vpr` and `eval localize`.

One image every `spacing_m` metres along the route's horizontal path (file NNNNNN.png, the same name for the
same place in every traversal of the route), `lateral_m` to the right of it, in the given light, and
`positions.csv` (name, distance_m along the route, true pose) for `eval localize --positions`. Two traversals
of one scenario (say one on the path by day, one 0.3 m aside at night) are a teach/repeat pair; a traversal of
another scenario, or of the same layout built from another seed, is a repeat where the route does not exist.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from tnr_air.config import CameraConfig
from tnr_air.sim.geometry import PinholeCamera
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenario import Scenario


def render_traversal(scenario: Scenario, out_dir: str | Path, *, width: int, height: int, spacing_m: float = 1.0,
                     lateral_m: float = 0.0, lighting: str = "day", world_seed: Optional[int] = None,
                     noise_seed: int = 0, progress: Optional[Callable[[int, int], None]] = None) -> Path:
    """Render the traversal into `out_dir` (created; an existing image there is an error, nothing is
    overwritten) and return it. `world_seed` builds the scenario's layout from another seed."""
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be positive, got {spacing_m}")
    out = Path(out_dir)
    if out.is_dir() and any(out.glob("*.png")):
        raise ValueError(f"{out}: already holds images; choose an empty directory")
    cam_cfg = CameraConfig(width=width, height=height, hfov_deg=scenario.camera.hfov_deg)
    cam_cfg.validate("camera")
    if world_seed is not None:
        scenario = dataclasses.replace(scenario, scene=dataclasses.replace(scenario.scene, seed=world_seed))
    path, yaws = scenario.taught_path()
    length = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum())
    places = np.arange(0.0, length + 1e-9, spacing_m)
    renderer = Renderer(scenario.build_world(), PinholeCamera.from_config(cam_cfg))
    light = dataclasses.replace(scenario.lighting, condition=lighting, seed=noise_seed)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, s in enumerate(places):
        pose = pose_along(path, yaws, s / length, lateral_m)
        image = renderer.render(pose, light, t_s=float(k))
        name = f"{k:06d}.png"
        cv2.imwrite(str(out / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        rows.append([name, f"{s:.3f}", f"{pose.x_m:.3f}", f"{pose.y_m:.3f}", f"{pose.z_m:.3f}",
                     f"{math.degrees(pose.yaw_rad):.2f}"])
        if progress is not None:
            progress(k + 1, len(places))
    with open(out / "positions.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "distance_m", "x_m", "y_m", "z_m", "yaw_deg"])
        w.writerows(rows)
    return out
