"""A synthetic replica of the SSM-Nav2 evaluation dataset protocol.

For each condition (day and night outdoors, indoor) and each position along a route, nine images: lateral
offsets -0.36, 0, +0.36 m times yaw rotations -15, 0, +15 degrees. The centre image (0 m, 0 deg) is the
teach image; the other eight are queries whose true transformation relative to it is known.

Layout (documented in docs/simulator.md; a real dataset arranged the same way can be read the same way):

    DIR/camera.json                 intrinsics of every image: width, height, fx, fy, cx, cy, hfov_deg
    DIR/index.json                  conditions, positions per condition, offsets, rotations, conventions
    DIR/<condition>/<NNN>/          one folder per position, NNN = 000, 001, ...
        off+0.00_rot+00.png         the teach image
        off-0.36_rot-15.png ...     the queries
        transforms.csv              one row per image: file, lateral_m, yaw_deg, is_teach, dx_infinity_px,
                                    and the world pose x_m, y_m, z_m, yaw_world_deg
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import cv2
import numpy as np

from tnr_air.config import CameraConfig
from tnr_air.sim.geometry import PinholeCamera
from tnr_air.sim.lighting import Lighting
from tnr_air.sim.pilot import pose_along
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenario import Scenario, load_scenario
from tnr_air.values import Pose

PROTOCOL_CONDITIONS = ("day", "night", "indoor")
OFFSETS_M = (-0.36, 0.0, 0.36)
ROTATIONS_DEG = (-15.0, 0.0, 15.0)
POSITIONS = {"day": 51, "night": 51, "indoor": 31}


@dataclass(frozen=True)
class ConditionSpec:
    scenario: str  # packaged scenario whose route and scene are used
    lighting: str  # lighting condition


CONDITION_SPECS = {"day": ConditionSpec("default", "day"), "night": ConditionSpec("default", "night"),
                   "indoor": ConditionSpec("corridor", "day")}


def image_name(lateral_m: float, yaw_deg: float) -> str:
    return f"off{lateral_m:+.2f}_rot{int(round(yaw_deg)):+03d}.png"


def position_poses(scenario: Scenario, n_positions: int, margin_fraction: float = 0.05) -> list[Pose]:
    """`n_positions` teach poses spread evenly along the scenario's taught path, away from its ends."""
    path, yaws = scenario.taught_path()
    fractions = np.linspace(margin_fraction, 1 - margin_fraction, n_positions) if n_positions > 1 else [0.5]
    return [pose_along(path, yaws, float(f)) for f in fractions]


def synth_dataset(out_dir: str | Path, width: int = 1280, height: int = 720, hfov_deg: float = 82.6,
                  conditions: Sequence[str] = PROTOCOL_CONDITIONS, positions: Optional[int] = None,
                  progress: Optional[Callable[[int, int, str], None]] = None) -> Path:
    """Render the protocol dataset into `out_dir` and return it. `positions` overrides the per-condition
    count (51 outdoors, 31 indoors) for a quick, small dataset; `progress(done, total, what)` is called
    after each position."""
    out = Path(out_dir)
    for c in conditions:
        if c not in CONDITION_SPECS:
            raise ValueError(f"unknown protocol condition {c!r}; choose from {', '.join(PROTOCOL_CONDITIONS)}")
    if positions is not None and positions < 1:
        raise ValueError(f"positions must be at least 1, got {positions}")
    cam_cfg = CameraConfig(width=width, height=height, hfov_deg=hfov_deg)
    cam_cfg.validate("camera")
    camera = PinholeCamera.from_config(cam_cfg)
    out.mkdir(parents=True, exist_ok=True)
    (out / "camera.json").write_text(json.dumps(
        {"width": width, "height": height, "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
         "hfov_deg": hfov_deg, "model": "pinhole, no distortion"}, indent=2) + "\n")
    counts = {c: positions or POSITIONS[c] for c in conditions}
    index = {
        "protocol": "SSM-Nav2 style: 3 lateral offsets x 3 rotations per position; centre image = teach",
        "offsets_m": list(OFFSETS_M), "rotations_deg": list(ROTATIONS_DEG),
        "teach_image": image_name(0.0, 0.0),
        "conventions": "lateral_m positive = to the right of the teach pose; yaw_deg positive = turned right "
                       "(clockwise seen from above); dx_infinity_px = image shift of a point at infinity "
                       "near the image centre, query minus teach (= -fx * tan(yaw))",
        "conditions": {c: {"positions": counts[c], "scenario": CONDITION_SPECS[c].scenario,
                           "lighting": CONDITION_SPECS[c].lighting} for c in conditions},
    }
    (out / "index.json").write_text(json.dumps(index, indent=2) + "\n")
    total = sum(counts.values())
    done = 0
    renderers: dict[str, Renderer] = {}
    for cond in conditions:
        spec = CONDITION_SPECS[cond]
        scenario = load_scenario(spec.scenario)
        if spec.scenario not in renderers:
            renderers[spec.scenario] = Renderer(scenario.build_world(), camera)
        renderer = renderers[spec.scenario]
        lighting = Lighting(condition=spec.lighting, seed=PROTOCOL_CONDITIONS.index(cond) + 1)
        for k, teach in enumerate(position_poses(scenario, counts[cond])):
            folder = out / cond / f"{k:03d}"
            folder.mkdir(parents=True, exist_ok=True)
            rows = []
            for lateral in OFFSETS_M:
                for yaw_deg in ROTATIONS_DEG:
                    pose = teach.moved(right_m=lateral, yaw_rad=math.radians(yaw_deg))
                    img = renderer.render(pose, lighting, t_s=k + 0.01 * len(rows))
                    name = image_name(lateral, yaw_deg)
                    cv2.imwrite(str(folder / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_PNG_COMPRESSION, 1])
                    rows.append([name, f"{lateral:.3f}", f"{yaw_deg:.1f}", int(lateral == 0 and yaw_deg == 0),
                                 f"{-camera.fx * math.tan(math.radians(yaw_deg)) + 0.0:.2f}", f"{pose.x_m:.3f}",
                                 f"{pose.y_m:.3f}", f"{pose.z_m:.3f}", f"{math.degrees(pose.yaw_rad):.2f}"])
            with open(folder / "transforms.csv", "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["file", "lateral_m", "yaw_deg", "is_teach", "dx_infinity_px", "x_m", "y_m", "z_m",
                            "yaw_world_deg"])
                w.writerows(rows)
            done += 1
            if progress is not None:
                progress(done, total, f"{cond} {k + 1}/{counts[cond]}")
    return out


def read_transforms(folder: str | Path) -> list[dict]:
    """The rows of one position's transforms.csv, with numbers as floats."""
    with open(Path(folder) / "transforms.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in r:
            if k != "file":
                r[k] = float(r[k])
    return rows
