"""The particle filter on real seasonal images: grief-seasons flown as a sequence.

The summer images are the taught route (one node per place, `--spacing-m` apart: the set has no distances, so
the places are taken as evenly spaced); the winter images, in order, are the repeat's camera frames, one per
place, with odometry of one spacing per frame and 10% noise. Each frame runs what the repeat loop runs:
stage 1 + 2 while the filter is not tracking, its candidate window while it is, then `update()`. The filter
starts knowing nothing (particles over the whole route), from place 0 and from later places. Unlike the repeat
loop, whose safety layer hovers until the filter is TRACKING, the frames here move on one place each from the
start.

Reported per variant (over all seeds and starts): the share of frames whose estimate is the true place or
within +-1 place, the same counted from the frame the filter first reaches TRACKING, the frames it needs to
get there, and ms per frame (recognition + filter). For comparison, the single-image two-stage recogniser on
the same data is the first row.

Variants: `raw` feeds the filter the HoS similarity (what the repeat loop does); `normalised` feeds it
similarity / the node's impostor level.

    python bench/localize_seasons.py [--data ../shared/data/grief-seasons] [--seeds 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import _common
import numpy as np

from tnr_air.config import load_config
from tnr_air.eval.datasets import read_place_sets, read_rgb
from tnr_air.features import create_extractor
from tnr_air.localize import LocalizationMode, ParticleFilter
from tnr_air.progress import bar
from tnr_air.table import format_table
from tnr_air.vpr.recognizer import FeatureList, PlaceRecognizer

STARTS = (0, 30, 60)  # first winter frame of each run
ODOMETRY_NOISE = 0.1  # 1 sigma, as a share of each step


def fly(rec: PlaceRecognizer, queries: list, truth: list[int], start: int, cfg, spacing_m: float,
        normalised: bool, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    n_nodes = len(rec.db)
    pf = ParticleFilter(np.arange(n_nodes) * spacing_m, cfg.localize, np.random.default_rng(seed + 1))
    err, first_tracking, elapsed = [], None, 0.0
    for k, i in enumerate(range(start, len(queries))):
        if k:
            pf.predict(spacing_m * (1 + rng.normal(0, ODOMETRY_NOISE)))
        t0 = time.perf_counter()
        matches = rec.recognize(queries[i], pf.candidate_nodes())
        scores = {m.node: m.similarity / (rec.impostor_level(m.node) if normalised else 1.0)
                  for m in matches if m.similarity > 0}
        est = pf.update(scores)
        elapsed += time.perf_counter() - t0
        if first_tracking is None and est.mode is LocalizationMode.TRACKING:
            first_tracking = k
        err.append(abs(est.node_index - truth[i]))
    err = np.array(err)
    return {"err": err, "first_tracking": first_tracking, "ms": 1000 * elapsed / len(err)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=_common.SHARED_DATA / "grief-seasons")
    ap.add_argument("--spacing-m", type=float, default=1.0, help="distance between places along the route")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    _common.set_threads(2)
    if not (args.data / "season_00").is_dir():
        raise SystemExit(f"{args.data}: grief-seasons not found (season_00/, season_01/)")
    cfg = load_config()
    extractor = create_extractor(cfg.features)
    teach, repeat, truth = read_place_sets(args.data / "season_00", args.data / "season_01")
    db = FeatureList([extractor.extract(read_rgb(p)) for p in bar(teach, "map", len(teach))])
    queries = [extractor.extract(read_rgb(p)) for p in bar(repeat, "frames", len(repeat))]
    hos = cfg.hos.for_extractor(cfg.features.extractor)
    rec = PlaceRecognizer(db, cfg.vpr, hos)
    for node in bar(range(len(db)), "impostor levels", len(db)):
        rec.impostor_level(node)

    single = [rec.recognize(q)[0].node for q in queries]
    single_err = np.abs(np.array(single) - np.array(truth))
    rows = [{"variant": "single image (two-stage, no filter)", "exact": np.mean(single_err == 0),
             "pm1": np.mean(single_err <= 1), "exact_tracking": None, "pm1_tracking": None, "frames_to_track": None,
             "ms": None}]
    runs = [(normalised, start, seed) for normalised in (False, True) for start in STARTS for seed in range(args.seeds)]
    results: dict[bool, list[dict]] = {False: [], True: []}
    for normalised, start, seed in bar(runs, "flights", len(runs)):
        results[normalised].append(fly(rec, queries, truth, start, cfg, args.spacing_m, normalised, seed))
    for normalised, res in results.items():
        err = np.concatenate([r["err"] for r in res])
        tracked = [r["err"][r["first_tracking"]:] for r in res if r["first_tracking"] is not None]
        tracked_err = np.concatenate(tracked) if tracked else np.zeros(0)
        frames = [r["first_tracking"] for r in res if r["first_tracking"] is not None]
        rows.append({"variant": "filter, normalised scores" if normalised else "filter, raw similarity (default)",
                     "exact": np.mean(err == 0), "pm1": np.mean(err <= 1),
                     "exact_tracking": np.mean(tracked_err == 0) if tracked_err.size else float("nan"),
                     "pm1_tracking": np.mean(tracked_err <= 1) if tracked_err.size else float("nan"),
                     "frames_to_track": f"{np.median(frames):.0f} ({len(frames)}/{len(res)} runs)" if frames
                     else f"never (0/{len(res)})",
                     "ms": float(np.mean([r["ms"] for r in res]))})
    print(f"Localisation on grief-seasons as a sequence (101 winter frames against the 101 summer places, "
          f"{args.spacing_m:g} m apart; starts {', '.join(map(str, STARTS))}; {args.seeds} seeds); {_common.machine()}")
    print(format_table(rows, [("variant", "variant", None), ("exact", "true place", ".1%"),
                              ("pm1", "within +-1", ".1%"), ("exact_tracking", "true place once tracking", ".1%"),
                              ("pm1_tracking", "+-1 once tracking", ".1%"),
                              ("frames_to_track", "frames to TRACKING", None), ("ms", "ms/frame", ".1f")]))


if __name__ == "__main__":
    main()
