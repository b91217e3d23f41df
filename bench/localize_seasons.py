"""The repeat loop's localisation on real seasonal images: grief-seasons flown as a sequence with
`tnr-air eval localize` (tnr_air/eval/localize_eval.py).

The summer images are the taught route (one node per place, `--spacing-m` apart: the set has no distances); the
winter images, in order, are the repeat's camera frames, with odometry of one spacing per frame and 10% noise.
Runs start knowing nothing at places 0, 30 and 60, three seeds each. A second row flies the winter frames
against a route where they do not belong (the summer places 0-49 against winter frames 51-100, renamed so that
no frame has a place): a localisation that can be trusted never reaches TRACKING there.

    python bench/localize_seasons.py [--data ../shared/data/grief-seasons] [--seeds 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import _common

from tnr_air.config import load_config
from tnr_air.eval.localize_eval import LOCALIZE_COLUMNS, evaluate_localize
from tnr_air.progress import bar
from tnr_air.table import format_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=_common.SHARED_DATA / "grief-seasons")
    ap.add_argument("--spacing-m", type=float, default=1.0, help="distance between places along the route")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = ap.parse_args()
    _common.set_threads(2)
    summer, winter = args.data / "season_00", args.data / "season_01"
    if not summer.is_dir():
        raise SystemExit(f"{args.data}: grief-seasons not found (season_00/, season_01/)")
    cfg = load_config()
    rows = []
    row = evaluate_localize(cfg, summer, winter, [cfg.features.extractor], spacing_m=args.spacing_m,
                            starts=(0, 30, 60), seeds=args.seeds, progress=bar)[0]
    rows.append({"set": "winter along the summer route", **row})
    with tempfile.TemporaryDirectory() as tmp:
        route, frames = Path(tmp) / "route", Path(tmp) / "frames"
        route.mkdir()
        frames.mkdir()
        for p in sorted(summer.glob("*.jpg"))[:50]:
            shutil.copy(p, route / p.name)
        for p in sorted(winter.glob("*.jpg"))[51:]:
            shutil.copy(p, frames / f"elsewhere_{p.name}")
        row = evaluate_localize(cfg, route, frames, [cfg.features.extractor], spacing_m=args.spacing_m,
                                starts=(0, 20), seeds=args.seeds, off_route=True, progress=bar)[0]
        rows.append({"set": "winter 51-100 along summer 0-49 (off the route)", **row})
    print(f"Localisation on grief-seasons as a sequence ({args.spacing_m:g} m between places, 10% odometry noise, "
          f"{args.seeds} seeds per start); {_common.machine()}")
    print(format_table(rows, [("set", "set", None)] + LOCALIZE_COLUMNS[1:]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
