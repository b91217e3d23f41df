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

    t = sub.add_parser(
        "traversal", help="render one traversal of a scenario's route (an image every --spacing-m metres)",
        description="Renders an image every --spacing-m metres along a scenario's route, named by place "
                    "(NNNNNN.png: the same name for the same place in every traversal), and positions.csv "
                    "(name, distance_m, true pose). Two traversals of one scenario are a teach/repeat pair for "
                    "`tnr-air eval vpr` and `eval localize`; one of another scenario, or of the same layout "
                    "built from another --world-seed, is a repeat where the route does not exist.")
    t.add_argument("--scenario", default="default", help="scenario name or YAML file (default: default)")
    t.add_argument("--out", type=Path, required=True, help="directory to write (created; must hold no images)")
    t.add_argument("--width", type=int, help="image width in pixels (default: the scenario camera's)")
    t.add_argument("--height", type=int, help="image height in pixels (default: the scenario camera's)")
    t.add_argument("--spacing-m", type=float, default=1.0, help="distance between images (default 1.0)")
    t.add_argument("--lateral-m", type=float, default=0.0, help="offset to the right of the route (default 0)")
    t.add_argument("--lighting", choices=["day", "dusk", "night"], default="day", help="light (default day)")
    t.add_argument("--world-seed", type=int, help="build the scenario's layout from this seed instead of its own")
    t.add_argument("--noise-seed", type=int, default=0, help="sensor noise seed (default 0)")
    t.set_defaults(func=_traversal)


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


def _traversal(args) -> int:
    from tnr_air.sim.scenario import load_scenario
    from tnr_air.sim.traversal import render_traversal

    scenario = load_scenario(args.scenario)
    t0 = time.monotonic()

    def progress(done: int, total: int) -> None:
        print(f"\r[{done}/{total}] ({time.monotonic() - t0:.0f} s)", end="", file=sys.stderr, flush=True)

    try:
        out = render_traversal(scenario, args.out, width=args.width or scenario.camera.width,
                               height=args.height or scenario.camera.height, spacing_m=args.spacing_m,
                               lateral_m=args.lateral_m, lighting=args.lighting, world_seed=args.world_seed,
                               noise_seed=args.noise_seed, progress=progress)
    except ValueError as exc:
        print(f"\ntnr-air: error: {exc}", file=sys.stderr)
        return 2
    print(file=sys.stderr)
    print(f"traversal written to {out} ({time.monotonic() - t0:.0f} s)")
    return 0
