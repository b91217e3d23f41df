"""Shift accuracy and place recognition on grief-seasons for every backend, side by side in one run.

    python bench/accuracy.py [--data ../shared/data/grief-seasons] [--skip-vpr] [--json FILE] [--plots DIR]
"""

import argparse
import json
from pathlib import Path

import _common  # noqa: F401

from tnr_air.commands.eval import SHIFT_COLUMNS, VPR_COLUMNS
from tnr_air.config import load_config
from tnr_air.eval.shift_eval import evaluate_shift, evaluate_vpr
from tnr_air.progress import bar
from tnr_air.table import format_table

EXTRACTORS = ["xfeat", "aliked-t16", "aliked-n16", "sift", "orb"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=_common.SHARED_DATA / "grief-seasons")
    ap.add_argument("--extractor", action="append", help=f"default: {' '.join(EXTRACTORS)}")
    ap.add_argument("--skip-vpr", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--plots", type=Path, metavar="DIR", help="also draw shift_errors.png and vpr_recall.png there")
    args = ap.parse_args()
    _common.set_threads(2)
    if not (args.data / "season_00").is_dir():
        raise SystemExit(f"{args.data}: grief-seasons not found (season_00/, season_01/)")
    cfg = load_config()
    names = args.extractor or EXTRACTORS
    teach, repeat = args.data / "season_00", args.data / "season_01"
    errors: dict = {}
    shift = evaluate_shift(cfg, teach, repeat, names, progress=bar, errors=errors)
    print(f"Shift accuracy, grief-seasons (summer map, winter repeat), default config; {_common.machine()}")
    print(format_table(shift, SHIFT_COLUMNS))
    out = {"shift": shift}
    if not args.skip_vpr:
        ranks: dict = {}
        vpr = evaluate_vpr(cfg, teach, repeat, names, progress=bar, ranks=ranks)
        print(f"\nPlace recognition, grief-seasons (101 winter queries against 101 summer places, single images, "
              f"top_k={cfg.vpr.top_k})")
        print(format_table(vpr, VPR_COLUMNS))
        out["vpr"] = vpr
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    if args.plots:
        from tnr_air.eval.plots import plot_shift_errors, plot_vpr_recall

        print(f"wrote {plot_shift_errors(errors, args.plots / 'shift_errors.png', 'Shift error, grief-seasons')}")
        if not args.skip_vpr:
            print(f"wrote {plot_vpr_recall(ranks, args.plots / 'vpr_recall.png', 'Place recognition, grief-seasons')}")


if __name__ == "__main__":
    main()
