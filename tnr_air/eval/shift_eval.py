"""Shift and place-recognition evaluation on teach/repeat image sets, and the SSM-Nav2 shift metric.

`evaluate_shift` and `evaluate_vpr` return plain rows (dicts) that the CLI prints as a table and writes as JSON;
given a dict, they also fill it with each extractor's per-pair errors or per-query ranks (for `eval.plots`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Optional

import numpy as np

from tnr_air.config import Config, replace
from tnr_air.eval.datasets import read_place_sets, read_rgb, read_shift_pairs
from tnr_air.features import create_extractor
from tnr_air.vpr.hos import HistogramOfShifts
from tnr_air.vpr.recognizer import FeatureList, PlaceRecognizer

Progress = Callable[[Iterable, str, int], Iterable]


def no_progress(items: Iterable, desc: str, total: int) -> Iterable:
    return items


def _config_for(cfg: Config, extractor: str) -> Config:
    """`cfg` for one extractor of an evaluation, its histogram-of-shifts matching resolved for it."""
    if extractor != cfg.features.extractor:
        variant = None
        name = extractor
        if extractor.startswith("aliked-"):  # e.g. aliked-t16
            name, variant = "aliked", extractor.split("-", 1)[1]
        feats = replace(cfg.features, extractor=name, variant=variant,
                        weights=cfg.features.weights if name == "d2net" else None)
        cfg = replace(cfg, features=feats)
    return replace(cfg, hos=cfg.hos.for_extractor(cfg.features.extractor))


def evaluate_shift(cfg: Config, teach_dir: Path, repeat_dir: Path, extractors: list[str],
                   progress: Progress = no_progress, errors: dict | None = None) -> list[dict]:
    """Per extractor: share of pairs with |dx error| <= 20 and <= 35 px, median |dx error|, the same for dy,
    and ms per image (extraction + HoS). A pair without a shift counts as a miss.

    `errors`, when given, receives each extractor's (pairs, 2) array of |dx|, |dy| errors (inf: no shift)."""
    pairs = read_shift_pairs(teach_dir, repeat_dir)
    rows = []
    for name in extractors:
        c = _config_for(cfg, name)
        extractor = create_extractor(c.features)
        hos = HistogramOfShifts(c.hos)
        err = np.full((len(pairs), 2), np.inf)
        elapsed = 0.0
        for i, p in enumerate(progress(pairs, f"shift {name}", len(pairs))):
            teach, repeat = read_rgb(p.teach), read_rgb(p.repeat)
            t0 = time.perf_counter()
            ft, fr = extractor.extract(teach), extractor.extract(repeat)
            r = hos.compare(fr, [ft])[0]
            elapsed += time.perf_counter() - t0
            if r.has_shift:
                err[i] = abs(r.dx - p.dx), abs(r.dy - p.dy)
        if errors is not None:
            errors[name] = err
        rows.append({
            "extractor": name,
            "n_pairs": len(pairs),
            "dx_within_20": float(np.mean(err[:, 0] <= 20)),
            "dx_within_35": float(np.mean(err[:, 0] <= 35)),
            "dx_median_err": float(np.median(err[:, 0])),
            "dy_within_20": float(np.mean(err[:, 1] <= 20)),
            "dy_within_35": float(np.mean(err[:, 1] <= 35)),
            "dy_median_err": float(np.median(err[:, 1])),
            "ms_per_image": 1000 * elapsed / (2 * len(pairs)),
        })
    return rows


@dataclass(frozen=True)
class VprRanks:
    """One extractor's place-recognition outcome per query, for plots."""

    rank: np.ndarray  # (queries,) position of the true place in the final ranking, 0 = best; -1: not ranked
    in_stage1: np.ndarray  # (queries,) bool: stage 1 kept the true place among its top-K candidates
    top_k: int  # stage-1 candidates (at most the map's places)


def evaluate_vpr(cfg: Config, teach_dir: Path, repeat_dir: Path, extractors: list[str],
                 progress: Progress = no_progress, ranks: dict | None = None) -> list[dict]:
    """Per extractor: for each repeat image the rank of its own place among all teach images with the
    two-stage recogniser; recall@1, recall within +-1 place, recall@5, the share of queries whose place
    survives stage 1 (the ceiling of stage 2's re-ranking) and ms per query (extraction + recognition).

    `ranks`, when given, receives each extractor's VprRanks."""
    teach, repeat, truth = read_place_sets(teach_dir, repeat_dir)
    rows = []
    for name in extractors:
        c = _config_for(cfg, name)
        extractor = create_extractor(c.features)
        db = FeatureList([extractor.extract(read_rgb(p)) for p in progress(teach, f"map {name}", len(teach))])
        rec = PlaceRecognizer(db, c.vpr, c.hos)
        # the impostor levels belong to the map: made before the queries so ms/query is the steady cost
        for node in progress(range(len(db)), f"impostor levels {name}", len(db)):
            rec.impostor_level(node)
        n = len(repeat)
        best = np.full(n, -10)
        rank = np.full(n, -1)
        in_stage1 = np.zeros(n, bool)
        elapsed = 0.0
        for i, (p, true) in enumerate(zip(progress(repeat, f"vpr {name}", n), truth)):
            img = read_rgb(p)
            t0 = time.perf_counter()
            matches = rec.recognize(extractor.extract(img))
            elapsed += time.perf_counter() - t0
            # a place without a single match (similarity 0) is not recognised, whatever its position
            ranked = [m.node for m in matches if m.similarity > 0]
            if ranked:
                best[i] = ranked[0]
            rank[i] = ranked.index(true) if true in ranked else -1
            in_stage1[i] = any(m.node == true for m in matches)
        hit = lambda k: float(np.mean((rank >= 0) & (rank < k)))  # noqa: E731
        if ranks is not None:
            ranks[name] = VprRanks(rank, in_stage1, min(c.vpr.top_k, len(db)))
        rows.append({"extractor": name, "n_queries": n, "recall_at_1": hit(1),
                     "recall_pm1": float(np.mean(np.abs(best - np.array(truth)) <= 1)), "recall_at_5": hit(5),
                     "stage1_recall": float(np.mean(in_stage1)), "ms_per_query": 1000 * elapsed / n})
    return rows


# --- the SSM-Nav2 shift metric ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraTransform:
    """The repeat camera relative to the teach camera: `lateral_m` to the right, `yaw_rad` turned right
    (clockwise seen from above), both in the horizontal plane."""

    lateral_m: float
    yaw_rad: float


def expected_shift_bounds(t: CameraTransform, fx: float, near_m: float = 5.0) -> tuple[float, float]:
    """Horizontal image shifts (px) of two points on the teach camera's optical axis, at `near_m` and at
    infinity, as seen by the repeat camera. A correct shift lies between them.

    A point at depth Z on the teach axis is, in the repeat camera's frame (x right, z forward), at
    x = -lateral*cos(yaw) - Z*sin(yaw), z = Z*cos(yaw) - lateral*sin(yaw); its image offset is fx * x / z.
    At infinity this is -fx * tan(yaw): turning right moves the scene left in the image.
    """
    s, c = math.sin(t.yaw_rad), math.cos(t.yaw_rad)
    x_near = -t.lateral_m * c - near_m * s
    z_near = near_m * c - t.lateral_m * s
    near = fx * x_near / z_near
    far = -fx * math.tan(t.yaw_rad)
    return (min(near, far), max(near, far))


def shift_is_correct(dx: Optional[float], t: CameraTransform, fx: float, margin_px: float = 20.0,
                     near_m: float = 5.0) -> bool:
    """The paper's criterion: between the shifts of the 5 m and the infinitely far axis points, widened by 20 px."""
    if dx is None or not math.isfinite(dx):
        return False
    lo, hi = expected_shift_bounds(t, fx, near_m)
    return lo - margin_px <= dx <= hi + margin_px


def protocol_scores(results: list[tuple[CameraTransform, Optional[float]]], fx: float,
                    margin_px: float = 20.0) -> dict:
    """Share of correct shifts over all results, and per transformation the standard deviation of the shift
    (px) and its share correct. `results` = (transformation, estimated dx or None) pairs."""
    by_t: dict[tuple[float, float], list[Optional[float]]] = {}
    correct = 0
    for t, dx in results:
        correct += shift_is_correct(dx, t, fx, margin_px)
        by_t.setdefault((t.lateral_m, t.yaw_rad), []).append(dx)
    per = {}
    for (lat, yaw), dxs in sorted(by_t.items()):
        vals = np.array([d for d in dxs if d is not None and math.isfinite(d)], float)
        t = CameraTransform(lat, yaw)
        per[(lat, yaw)] = {
            "n": len(dxs),
            "correct_share": float(np.mean([shift_is_correct(d, t, fx, margin_px) for d in dxs])),
            "std_px": float(vals.std()) if len(vals) > 1 else float("nan"),
        }
    stds = [v["std_px"] for v in per.values() if math.isfinite(v["std_px"])]
    return {"correct_share": correct / max(len(results), 1), "std_px": float(np.mean(stds)) if stds else float("nan"),
            "per_transform": per}
