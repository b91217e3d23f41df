"""`tnr-air eval localize`: the repeat loop's localisation (tnr_air.localize.localizer.Localizer) on recorded
image sequences.

The teach images, in order, are the route: one node per image, `spacing_m` apart or at the distances of a
positions file. The repeat images, in order, are the camera frames; between two frames the odometry reports
the true distance between their places times (1 + N(0, odometry_noise)). Truth is each repeat image's own place
(the teach image of the same file name), as in `eval vpr`. Each run starts at one repeat frame knowing nothing
(particles over the whole route) and goes to the last frame; runs are repeated over starts and seeds.

`off_route=True` evaluates a route repeated where it does not exist (the repeat images show another place):
there is no truth, odometry advances `spacing_m` per frame, and every frame in TRACKING is a false one.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from tnr_air.config import Config
from tnr_air.eval.datasets import DatasetError, list_images, read_rgb
from tnr_air.eval.shift_eval import Progress, _config_for, no_progress
from tnr_air.features import create_extractor
from tnr_air.localize import LocalizationMode, ParticleFilter
from tnr_air.localize.localizer import Localizer
from tnr_air.vpr.recognizer import FeatureList, PlaceRecognizer

LOCALIZE_COLUMNS = [("extractor", "extractor", None), ("n_frames", "frames", None),
                    ("true_place", "true place", ".1%"), ("within_1", "within +-1", ".1%"),
                    ("within_2", "within +-2", ".1%"), ("tracking_share", "tracking", ".1%"),
                    ("false_tracking", "false tracking", ".1%"), ("lost_share", "lost", ".1%"),
                    ("frames_to_tracking", "frames to TRACKING", None), ("never_tracking_runs", "never tracking", None),
                    ("ms_per_frame", "ms/frame", ".1f")]
FALSE_TRACKING_PLACES = 2  # a TRACKING frame this many places or more off counts as false (more than 2 off)


@dataclass
class LocalizeRun:
    """One flight through the repeat frames: per frame its index, true place (-1: none), estimated node, mode."""

    start: int
    seed: int
    frames: list[int] = field(default_factory=list)
    truth: list[int] = field(default_factory=list)
    node: list[int] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)

    @property
    def first_tracking(self) -> Optional[int]:
        """Frames processed when TRACKING is first reported (1 = the first frame), None if never."""
        return next((k + 1 for k, m in enumerate(self.mode) if m == LocalizationMode.TRACKING.value), None)


def read_positions(path: Path, names: Sequence[str]) -> np.ndarray:
    """Distances along the route (m) of the images `names`, from a CSV file whose lines start `name,distance_m`
    (a header line and further columns are allowed: `tnr-air dataset traversal` writes one)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: positions file not found")
    table: dict[str, float] = {}
    for i, line in enumerate(path.read_text().splitlines()):
        parts = [p.strip() for p in line.replace(",", " ").split()]
        if not parts or (i == 0 and parts[1:2] == ["distance_m"]):
            continue
        try:
            table[parts[0]] = float(parts[1])
        except (IndexError, ValueError):
            raise DatasetError(f"{path}:{i + 1}: expected 'name,distance_m', got {line!r}") from None
    missing = [n for n in names if n not in table]
    if missing:
        raise DatasetError(f"{path}: no distance for {missing[0]} ({len(missing)} images missing)")
    d = np.array([table[n] for n in names], float)
    if not np.isfinite(d).all() or (np.diff(d) < 0).any():
        raise DatasetError(f"{path}: distances must be finite and never decrease in file-name order")
    return d


def route_truth(teach: list[Path], repeat: list[Path], off_route: bool) -> list[int]:
    """Each repeat image's place among the teach images (same file name); -1 for every frame when off route."""
    if off_route:
        return [-1] * len(repeat)
    index = {p.name: i for i, p in enumerate(teach)}
    missing = [p for p in repeat if p.name not in index]
    if missing:
        raise DatasetError(f"{missing[0]}: no teach image of that name ({len(missing)} of {len(repeat)} repeat "
                           "images have none); pass --off-route for a repeat where the route does not exist")
    return [index[p.name] for p in repeat]


def fly_sequence(localizer_for, queries: list, truth: list[int], frame_m: np.ndarray, start: int, seed: int,
                 odometry_noise: float) -> LocalizeRun:
    """One run from repeat frame `start` to the last, with a fresh localiser (`localizer_for(rng)`)."""
    rng = np.random.default_rng(seed)
    loc: Localizer = localizer_for(np.random.default_rng(seed + 1))
    run = LocalizeRun(start, seed)
    for i in range(start, len(queries)):
        if i > start:
            loc.predict((frame_m[i] - frame_m[i - 1]) * (1.0 + rng.normal(0.0, odometry_noise)))
        step = loc.step(queries[i])
        run.frames.append(i)
        run.truth.append(truth[i])
        run.node.append(step.estimate.node_index)
        run.mode.append(step.estimate.mode.value)
        run.ms.append(step.recognize_ms + step.filter_ms)
    return run


def summarise(name: str, runs: list[LocalizeRun]) -> dict:
    """The row of one extractor over all its runs."""
    truth = np.concatenate([r.truth for r in runs]).astype(int)
    node = np.concatenate([r.node for r in runs]).astype(int)
    mode = np.concatenate([r.mode for r in runs])
    on_route = truth >= 0
    err = np.where(on_route, np.abs(node - truth), np.iinfo(np.int32).max)
    tracking = mode == LocalizationMode.TRACKING.value
    first = [r.first_tracking for r in runs]
    reached = [f for f in first if f is not None]
    share = (lambda a: float(np.mean(a))) if on_route.all() else (lambda a: None)
    return {"extractor": name, "n_frames": int(truth.size), "n_runs": len(runs),
            "true_place": share(err == 0), "within_1": share(err <= 1), "within_2": share(err <= 2),
            "tracking_share": float(np.mean(tracking)),
            "false_tracking": float(np.mean(err[tracking] > FALSE_TRACKING_PLACES)) if tracking.any() else 0.0,
            "lost_share": float(np.mean(mode == LocalizationMode.LOST.value)),
            "frames_to_tracking": float(statistics.median(reached)) if reached else None,
            "never_tracking_runs": len(first) - len(reached),
            "ms_per_frame": float(np.mean(np.concatenate([r.ms for r in runs])))}


def evaluate_localize(cfg: Config, teach_dir: Path, repeat_dir: Path, extractors: list[str], *,
                      spacing_m: float = 1.0, positions: Optional[Path] = None, odometry_noise: float = 0.1,
                      starts: Sequence[int] = (0, 30, 60), seeds: int = 3, off_route: bool = False,
                      progress: Progress = no_progress, runs: Optional[dict] = None) -> list[dict]:
    """One row per extractor (see LOCALIZE_COLUMNS and `summarise`); `runs`, when given, receives each extractor's
    list of LocalizeRun (for plots)."""
    if not (spacing_m > 0 and math.isfinite(spacing_m)):
        raise DatasetError(f"spacing_m must be a positive distance, got {spacing_m}")
    if not (0 <= odometry_noise < 1):
        raise DatasetError(f"odometry noise must be in [0, 1), got {odometry_noise}")
    if seeds < 1:
        raise DatasetError(f"seeds must be at least 1, got {seeds}")
    teach, repeat = list_images(teach_dir), list_images(repeat_dir)
    if len(teach) < 2:
        raise DatasetError(f"{teach_dir}: a route needs at least 2 images, found {len(teach)}")
    truth = route_truth(teach, repeat, off_route)
    bad = [s for s in starts if not 0 <= s < len(repeat)]
    if bad:
        raise DatasetError(f"start {bad[0]} is not a repeat frame (0..{len(repeat) - 1})")
    node_m = read_positions(positions, [p.name for p in teach]) if positions else np.arange(len(teach)) * spacing_m
    if node_m[-1] <= node_m[0]:
        raise DatasetError(f"{positions}: the route has zero length")
    # the frames' true distance along the route drives the odometry; off the route it advances one spacing
    frame_m = np.arange(len(repeat)) * spacing_m if off_route else node_m[truth]
    rows = []
    for name in extractors:
        c = _config_for(cfg, name)
        extractor = create_extractor(c.features)
        db = FeatureList([extractor.extract(read_rgb(p)) for p in progress(teach, f"route {name}", len(teach))])
        queries = [extractor.extract(read_rgb(p)) for p in progress(repeat, f"frames {name}", len(repeat))]
        recognizer = PlaceRecognizer(db, c.vpr, c.hos)
        levels = recognizer.impostor_levels(progress)  # made with the route, as teaching does: not in ms/frame
        if c.vpr.global_descriptor == "vlad":
            recognizer.vlad()

        def localizer_for(rng: np.random.Generator) -> Localizer:
            return Localizer(recognizer, ParticleFilter(node_m, c.localize, rng, levels))

        plan = [(s, seed) for s in starts for seed in range(seeds)]
        done = [fly_sequence(localizer_for, queries, truth, frame_m, s, seed, odometry_noise)
                for s, seed in progress(plan, f"flights {name}", len(plan))]
        if runs is not None:
            runs[name] = done
        rows.append(summarise(name, done))
    return rows
