"""The SSM-Nav2 shift protocol on a dataset laid out as `tnr-air dataset synth` writes it (or the paper's
real images arranged the same way; see docs/simulator.md):

    DIR/camera.json, DIR/<condition>/<NNN>/{off+0.00_rot+00.png, ..., transforms.csv}

Per extractor and condition: the share of correct shifts (between the shifts of the 5 m and the infinitely far
points on the teach camera's axis, widened by 20 px) and the standard deviation of the shift per
transformation, averaged over the eight transformations.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from tnr_air.config import Config
from tnr_air.eval.datasets import DatasetError, read_rgb
from tnr_air.eval.shift_eval import CameraTransform, Progress, _config_for, no_progress, protocol_scores
from tnr_air.features import create_extractor
from tnr_air.vpr.hos import HistogramOfShifts

PROTOCOL_COLUMNS = [("extractor", "extractor", None), ("condition", "condition", None),
                    ("n_shifts", "shifts", None), ("correct_share", "correct shift", ".1%"),
                    ("std_px", "STD px", ".1f"), ("ms_per_image", "ms/image", ".1f")]


def _read_transforms(folder: Path) -> list[dict]:
    from tnr_air.sim.protocol import read_transforms

    try:
        return read_transforms(folder)
    except (OSError, KeyError, ValueError) as exc:
        raise DatasetError(f"{folder / 'transforms.csv'}: unreadable: {exc}") from exc


def evaluate_protocol(cfg: Config, root: Path, extractors: list[str], progress: Progress = no_progress) -> list[dict]:
    root = Path(root)
    cam_file = root / "camera.json"
    if not cam_file.is_file():
        raise DatasetError(f"{cam_file}: missing (the protocol layout needs the intrinsics: width, height, fx, ...)")
    fx = float(json.loads(cam_file.read_text())["fx"])
    conditions = sorted(p.name for p in root.iterdir() if p.is_dir())
    if not conditions:
        raise DatasetError(f"{root}: no condition folders (day/, night/, indoor/)")
    rows = []
    for name in extractors:
        c = _config_for(cfg, name)
        extractor = create_extractor(c.features)
        hos = HistogramOfShifts(c.hos)
        for cond in conditions:
            positions = sorted(p for p in (root / cond).iterdir() if p.is_dir())
            results = []
            images, elapsed = 0, 0.0
            for folder in progress(positions, f"{name} {cond}", len(positions)):
                rows_t = _read_transforms(folder)
                teach = [r for r in rows_t if r["is_teach"]]
                if len(teach) != 1:
                    raise DatasetError(f"{folder / 'transforms.csv'}: needs exactly one teach row (is_teach = 1)")
                t0 = time.perf_counter()
                ref = extractor.extract(read_rgb(folder / teach[0]["file"]))
                elapsed += time.perf_counter() - t0
                images += 1
                for r in rows_t:
                    if r["is_teach"]:
                        continue
                    img = read_rgb(folder / r["file"])
                    t0 = time.perf_counter()
                    res = hos.compare(extractor.extract(img), [ref])[0]
                    elapsed += time.perf_counter() - t0
                    images += 1
                    results.append((CameraTransform(r["lateral_m"], math.radians(r["yaw_deg"])), res.dx))
            s = protocol_scores(results, fx)
            rows.append({"extractor": name, "condition": cond, "n_shifts": len(results),
                         "correct_share": s["correct_share"], "std_px": s["std_px"],
                         "ms_per_image": 1000 * elapsed / max(images, 1)})
    return rows
