"""`tnr-air eval shift|vpr|localize|experiences`: shift accuracy, place recognition and localisation on teach/repeat
image sets, and a route that learns on sessions of the same places."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SHIFT_COLUMNS = [("extractor", "extractor", None), ("n_pairs", "pairs", None),
                 ("dx_within_20", "dx<=20px", ".1%"), ("dx_within_35", "dx<=35px", ".1%"),
                 ("dx_median_err", "dx med err px", ".1f"), ("dy_within_20", "dy<=20px", ".1%"),
                 ("dy_within_35", "dy<=35px", ".1%"), ("dy_median_err", "dy med err px", ".1f"),
                 ("ms_per_image", "ms/image", ".1f")]
VPR_COLUMNS = [("extractor", "extractor", None), ("n_queries", "queries", None),
               ("recall_at_1", "recall@1", ".1%"), ("recall_pm1", "recall +-1", ".1%"),
               ("recall_at_5", "recall@5", ".1%"), ("stage1_recall", "kept by stage 1", ".1%"),
               ("ms_per_query", "ms/query", ".1f")]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="platform config YAML (default: built-in defaults)")
    p.add_argument("--extractor", action="append", metavar="NAME",
                   help="extractor to evaluate: xfeat, aliked, aliked-t16, aliked-n16, d2net, sift, orb "
                        "(repeatable; default: the config's)")
    p.add_argument("--width", type=int, help="exact working width in pixels (with --height; overrides the config)")
    p.add_argument("--height", type=int, help="exact working height in pixels (with --width)")
    p.add_argument("--pixels", type=int, help="working pixel budget at the input's aspect ratio (overrides the config)")
    p.add_argument("--keypoints", type=int, help="maximum keypoints per image (overrides the config)")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--plot", type=Path, metavar="PNG", help="also draw the curves (one line per extractor) to PNG")


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate shift estimation and place recognition on image sets",
                       description="Evaluate the vision core on real or synthetic teach/repeat image sets.")
    esub = p.add_subparsers(dest="eval_command", metavar="WHAT", required=True)

    ps = esub.add_parser("shift", help="shift accuracy against ground truth",
                         description="Pairs images by file name and compares the estimated shift with "
                                     "REPEAT/displacements.txt (line k = 'dx dy' for the k-th image).")
    ps.add_argument("--teach", type=Path, help="directory of taught images")
    ps.add_argument("--repeat", type=Path, help="directory of repeat images with displacements.txt")
    ps.add_argument("--protocol", type=Path, metavar="DIR",
                    help="a protocol dataset (tnr-air dataset synth, or the paper's layout) "
                         "instead of --teach/--repeat")
    _common(ps)
    ps.set_defaults(func=run_shift)

    pv = esub.add_parser("vpr", help="place recognition recall",
                         description="For each repeat image, the rank of its own place (same file name) "
                                     "among all teach images.")
    pv.add_argument("--teach", type=Path, required=True, help="directory of taught images")
    pv.add_argument("--repeat", type=Path, required=True, help="directory of repeat images")
    pv.add_argument("--top-k", type=int, help="stage-1 candidates re-ranked by stage 2 (overrides the config)")
    _common(pv)
    pv.set_defaults(func=run_vpr)

    pl = esub.add_parser(
        "localize", help="the repeat loop's localisation on a recorded sequence",
        description="Flies the repeat images, in order, through the localisation the repeat loop runs (stage 1 "
                    "and 2, the candidate window while tracking, the particle filter and its modes) against the "
                    "route made of the teach images, with odometry from the places' spacing plus noise. Truth: "
                    "each repeat image's own place (same file name).")
    pl.add_argument("--teach", type=Path, required=True, help="directory of taught images (the route, in order)")
    pl.add_argument("--repeat", type=Path, required=True, help="directory of repeat images (the frames, in order)")
    where = pl.add_mutually_exclusive_group()
    where.add_argument("--spacing-m", type=float, default=1.0, help="distance between places (default 1.0)")
    where.add_argument("--positions", type=Path, metavar="FILE",
                       help="CSV of name,distance_m for the teach images (instead of --spacing-m)")
    pl.add_argument("--odometry-noise", type=float, default=0.1,
                    help="odometry error, 1 sigma as a share of each step (default 0.1)")
    pl.add_argument("--starts", default="0,30,60",
                    help="comma-separated first frames of the runs (default 0,30,60; those past the end are skipped)")
    pl.add_argument("--seeds", type=int, default=3, help="runs per start (default 3)")
    pl.add_argument("--off-route", action="store_true",
                    help="the repeat images are not of the route: no truth, and every TRACKING frame is false")
    _common(pl)
    pl.set_defaults(func=run_localize)

    pe = esub.add_parser(
        "experiences", help="a route that learns, on image sessions of the same places in time order",
        description="Teaches the first session; evaluates each later one (dx error against the truth relative to "
                    "the first, place recognition with 10 places or more) and then learns from it, as the repeat "
                    "does (new views added with the shift the system estimated), side by side with the "
                    "taught-only route. Sessions are index-aligned (same file name = same place), each later one "
                    "with displacements.txt relative to the first.")
    pe.add_argument("--sessions", type=Path, nargs="+", required=True, metavar="DIR",
                    help="session directories in time order (at least 2; the first is taught)")
    pe.add_argument("--max-per-node", type=int, metavar="N",
                    help="learned views kept per node (default: the config's experiences.max_per_node, else 3)")
    _common(pe)
    pe.set_defaults(func=run_experiences)


def _config(args):
    from tnr_air.config import ConfigError, load_config

    over: dict = {"features": {}, "vpr": {}}
    if args.width or args.height:
        if not (args.width and args.height):
            raise ConfigError("--width and --height go together (or use --pixels)")
        over["features"].update(working_width=args.width, working_height=args.height, keep_aspect=False)
    if args.pixels:
        over["features"].update(working_pixels=args.pixels, keep_aspect=True)
    if args.keypoints:
        over["features"]["max_keypoints"] = args.keypoints
    if getattr(args, "top_k", None):
        over["vpr"]["top_k"] = args.top_k
    return load_config(args.config, over)


def _emit(rows, columns, args) -> None:
    from tnr_air.table import format_table

    print(format_table(rows, columns))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
        print(f"wrote {args.json}")


def run_shift(args) -> int:
    from tnr_air.config import ConfigError
    from tnr_air.progress import bar

    cfg = _config(args)
    extractors = args.extractor or [cfg.features.extractor]
    if args.protocol:
        from tnr_air.eval.protocol import PROTOCOL_COLUMNS, evaluate_protocol

        if args.plot:
            raise ConfigError("--plot draws --teach/--repeat evaluations; the protocol's rows are its tables")
        rows = evaluate_protocol(cfg, args.protocol, extractors, progress=bar)
        _emit(rows, PROTOCOL_COLUMNS, args)
        return 0
    if not (args.teach and args.repeat):
        raise ConfigError("eval shift needs --teach DIR and --repeat DIR (or --protocol DIR)")
    from tnr_air.eval.shift_eval import evaluate_shift

    errors: dict = {}
    _emit(evaluate_shift(cfg, args.teach, args.repeat, extractors, progress=bar, errors=errors), SHIFT_COLUMNS, args)
    if args.plot:
        from tnr_air.eval.plots import plot_shift_errors

        title = f"Shift error: {args.teach.name} -> {args.repeat.name}"
        print(f"wrote {plot_shift_errors(errors, args.plot, title)}")
    return 0


def run_vpr(args) -> int:
    from tnr_air.eval.shift_eval import evaluate_vpr
    from tnr_air.progress import bar

    cfg = _config(args)
    extractors = args.extractor or [cfg.features.extractor]
    ranks: dict = {}
    _emit(evaluate_vpr(cfg, args.teach, args.repeat, extractors, progress=bar, ranks=ranks), VPR_COLUMNS, args)
    if args.plot:
        from tnr_air.eval.plots import plot_vpr_recall

        title = f"Place recognition: {args.repeat.name} in {args.teach.name}"
        print(f"wrote {plot_vpr_recall(ranks, args.plot, title)}")
    return 0


def run_localize(args) -> int:
    from tnr_air.config import ConfigError
    from tnr_air.eval.datasets import list_images
    from tnr_air.eval.localize_eval import LOCALIZE_COLUMNS, evaluate_localize
    from tnr_air.progress import bar

    cfg = _config(args)
    extractors = args.extractor or [cfg.features.extractor]
    try:
        starts = sorted({int(s) for s in args.starts.split(",") if s.strip()})
    except ValueError:
        raise ConfigError(f"--starts: expected comma-separated frame numbers, got {args.starts!r}") from None
    n_frames = len(list_images(args.repeat))
    starts = [s for s in starts if s < n_frames] or [0]  # a short sequence keeps the starts that fit
    runs: dict = {}
    rows = evaluate_localize(cfg, args.teach, args.repeat, extractors, spacing_m=args.spacing_m,
                             positions=args.positions, odometry_noise=args.odometry_noise, starts=starts,
                             seeds=args.seeds, off_route=args.off_route, progress=bar, runs=runs)
    _emit(rows, LOCALIZE_COLUMNS, args)
    if args.plot:
        from tnr_air.eval.plots import plot_localize

        for name, extractor_runs in runs.items():
            path = args.plot if len(runs) == 1 else args.plot.with_name(f"{args.plot.stem}_{name}{args.plot.suffix}")
            title = f"Localisation: {args.repeat.name} along {args.teach.name} ({name})"
            print(f"wrote {plot_localize(extractor_runs, path, title)}")
    return 0


def run_experiences(args) -> int:
    from tnr_air.config import ConfigError
    from tnr_air.eval.experiences_eval import EXPERIENCES_COLUMNS, evaluate_experiences
    from tnr_air.progress import bar

    cfg = _config(args)
    if args.extractor and len(args.extractor) > 1:
        raise ConfigError("eval experiences evaluates one extractor at a time (one --extractor)")
    if args.extractor:
        from tnr_air.eval.shift_eval import _config_for

        cfg = _config_for(cfg, args.extractor[0])
    if args.max_per_node is not None and args.max_per_node < 0:
        raise ConfigError(f"--max-per-node must be >= 0, got {args.max_per_node}")
    results: list = []
    rows = evaluate_experiences(cfg, args.sessions, progress=bar, results=results, max_per_node=args.max_per_node)
    _emit(rows, EXPERIENCES_COLUMNS, args)
    if args.plot:
        from tnr_air.eval.plots import plot_experiences

        title = f"Shift error per session: {args.sessions[0].name} taught, learning vs taught only"
        print(f"wrote {plot_experiences(results, args.plot, title)}")
    return 0
