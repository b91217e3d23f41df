"""`tnr-air dataset synth --out DIR`: render the synthetic replica of the paper's evaluation dataset."""

from __future__ import annotations

import sys
import time
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("dataset", help="make evaluation datasets",
                                   description="Make evaluation datasets.")
    sub = parser.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    p = sub.add_parser(
        "synth", help="render the protocol dataset (day, night, indoor; 9 images per position)",
        description="Render, for each condition, positions along a simulated route with 9 images each "
                    "(lateral offsets -0.36/0/+0.36 m x rotations -15/0/+15 deg), their ground-truth "
                    "transformations (transforms.csv) and the camera intrinsics (camera.json).")
    p.add_argument("--out", type=Path, required=True, help="directory to write (created if missing)")
    p.add_argument("--width", type=int, default=1280, help="image width in pixels (default 1280)")
    p.add_argument("--height", type=int, default=720, help="image height in pixels (default 720)")
    p.add_argument("--hfov-deg", type=float, default=82.6, help="horizontal field of view (default 82.6)")
    p.add_argument("--positions", type=int, default=None,
                   help="positions per condition (default: 51 outdoors, 31 indoors)")
    p.add_argument("--conditions", default="day,night,indoor",
                   help="comma-separated subset of day,night,indoor (default: all three)")
    p.set_defaults(func=_synth)


def _synth(args) -> int:
    from tnr_air.sim.protocol import synth_dataset

    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    t0 = time.monotonic()

    def progress(done: int, total: int, what: str) -> None:
        print(f"\r[{done}/{total}] {what} ({time.monotonic() - t0:.0f} s)", end="", file=sys.stderr, flush=True)

    try:
        out = synth_dataset(args.out, width=args.width, height=args.height, hfov_deg=args.hfov_deg,
                            conditions=conditions, positions=args.positions, progress=progress)
    except ValueError as exc:
        print(f"\ntnr-air: error: {exc}", file=sys.stderr)
        return 2
    print(file=sys.stderr)
    print(f"dataset written to {out} ({time.monotonic() - t0:.0f} s)")
    return 0
