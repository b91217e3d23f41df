"""Defaults chosen across data: every candidate setting on every kind of data at once, side by side.

Sets (each must be made first; missing ones are skipped, and the table says so):
- grief-seasons (real, outdoors, summer route, winter repeat): shift within 20 / 35 px, place recognition
  (recall@1, within +-1, kept by stage 1) and, with --localize, the repeat loop's localisation as a sequence;
- the paper's shift protocol replicated in the simulator (`tnr-air dataset synth --out DIR/protocol`): the share
  of correct shifts by day, at night and indoors;
- the simulator's corridor at 160 x 120 and 320 x 240, a traversal on the route and one 0.3 m to its side
  (`tnr-air dataset traversal --scenario corridor --width 160 --height 120 --out DIR/corridor160x120/teach`,
  and `.../repeat --lateral-m 0.3 --noise-seed 1`): place recognition and, with --localize, localisation;
- the simulator's default route by day and at night the same way (`DIR/default/teach`, `DIR/default/night`
  with `--lighting night --lateral-m 0.3`): place recognition.

    python bench/defaults.py --sets DIR [--candidates default,mutual,...] [--localize] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import _common

from tnr_air.config import load_config
from tnr_air.table import format_table

# name -> config overrides; "default" is the shipped configuration
CANDIDATES = {
    "default": {},
    "pooled stage 1": {"vpr": {"global_descriptor": "pooled"}},
    "stage 1 K=25": {"vpr": {"top_k": 25}},
    "stage 1 K=50": {"vpr": {"top_k": 50}},
    "stage 1 K=75": {"vpr": {"top_k": 75}},
    "every candidate with every keypoint": {"vpr": {"finalists": 0}},
    "raw ranking (no impostor levels)": {"vpr": {"impostor_samples": 0}},
    "mutual matching": {"hos": {"neighbours": 1, "min_similarity": 0.6}},
    "working 384x144 budget": {"features": {"working_pixels": 384 * 144}},
    "working 640x240 budget": {"features": {"working_pixels": 640 * 240}},
    "bfloat16 matching": {"hos": {"precision": "bfloat16"}},
}


def sets_in(root: Path, grief: Path) -> dict:
    out = {"grief": (grief / "season_00", grief / "season_01", None)}
    for name in ("corridor160x120", "corridor320x240"):
        out[name] = (root / name / "teach", root / name / "repeat", root / name / "teach" / "positions.csv")
    out["sim day"] = (root / "default" / "teach", root / "default" / "repeat", root / "default" / "teach" / "positions.csv")
    out["sim night"] = (root / "default" / "teach", root / "default" / "night", root / "default" / "teach" / "positions.csv")
    return {k: v for k, v in out.items() if v[0].is_dir() and v[1].is_dir()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", type=Path, required=True, help="folder with protocol/, corridor160x120/, ...")
    ap.add_argument("--grief", type=Path, default=_common.SHARED_DATA / "grief-seasons")
    ap.add_argument("--candidates", help=f"comma-separated subset of: {', '.join(CANDIDATES)}")
    ap.add_argument("--localize", action="store_true", help="also fly the sequences (slow)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    _common.set_threads(2)
    from tnr_air.eval.localize_eval import evaluate_localize
    from tnr_air.eval.protocol import evaluate_protocol
    from tnr_air.eval.shift_eval import evaluate_shift, evaluate_vpr

    names = args.candidates.split(",") if args.candidates else list(CANDIDATES)
    sets = sets_in(args.sets, args.grief)
    protocol = args.sets / "protocol"
    rows = []
    for name in names:
        cfg = load_config(overrides=CANDIDATES[name])
        ex = [cfg.features.extractor]
        row = {"candidate": name}
        if "grief" in sets:
            t, r, _ = sets["grief"]
            s = evaluate_shift(cfg, t, r, ex)[0]
            row.update({"grief dx<=20": s["dx_within_20"], "grief dx<=35": s["dx_within_35"]})
        if (protocol / "camera.json").is_file():
            for p in evaluate_protocol(cfg, protocol, ex):
                row[f"protocol {p['condition']}"] = p["correct_share"]
        for set_name, (t, r, positions) in sets.items():
            v = evaluate_vpr(cfg, t, r, ex)[0]
            row.update({f"{set_name} r@1": v["recall_at_1"], f"{set_name} +-1": v["recall_pm1"],
                        f"{set_name} stage1": v["stage1_recall"]})
            if args.localize and set_name in ("grief", "corridor160x120", "corridor320x240"):
                kw = {"positions": positions} if positions else {}
                starts = (0, 30, 60) if set_name == "grief" else (0, 15, 30)
                loc = evaluate_localize(cfg, t, r, ex, starts=starts, seeds=3, **kw)[0]
                row.update({f"{set_name} seq true": loc["true_place"], f"{set_name} seq +-1": loc["within_1"],
                            f"{set_name} seq to TRACKING": loc["frames_to_tracking"]})
        rows.append(row)
        print(json.dumps(row), flush=True)
    keys = [k for k in rows[0] if k != "candidate"]
    print(f"\nDefaults across data (xfeat); {_common.machine()}")
    print(format_table(rows, [("candidate", "candidate", None)] + [(k, k, ".1%" if "TRACKING" not in k else ".0f")
                                                                   for k in keys]))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
