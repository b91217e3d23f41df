"""`tnr-air route info|verify|export|show|upgrade|experiences|forget ROUTE`: look into a taught route file, bring
an older one up to date, list or drop what repeats have learned into it."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

from tnr_air.route.errors import RouteError


def register(subparsers) -> None:
    parser = subparsers.add_parser("route", help="inspect, check, export or draw a taught route file",
                                   description="Inspect a route file written by teaching.")
    sub = parser.add_subparsers(dest="route_command", metavar="ACTION", required=True)

    p = sub.add_parser("info", help="summary: nodes, length, spacing, extractor, size per node")
    p.add_argument("route", type=Path)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_info)

    p = sub.add_parser("verify", help="check integrity; exit status 0 only when the route is sound")
    p.add_argument("route", type=Path)
    p.set_defaults(func=_verify)

    p = sub.add_parser("export", help="node images as JPEG files, nodes.csv, commands.csv, metadata.json")
    p.add_argument("route", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True, help="directory to write (created if missing)")
    p.set_defaults(func=_export)

    p = sub.add_parser("show", help="PNG of the route from above, and a contact sheet of its images")
    p.add_argument("route", type=Path)
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="map PNG (default ROUTE.map.png); the contact sheet goes beside it as *.contact.png")
    p.add_argument("--max-images", type=int, default=48, help="images on the contact sheet (default 48)")
    p.set_defaults(func=_show)

    p = sub.add_parser("upgrade", help="store the route index repeat needs (schema 1 routes, interrupted teaches)",
                       description="Makes the route index with the configured settings: every node's impostor "
                                   "level (its mean similarity to unrelated images of the route), the VLAD "
                                   "vocabulary and every node's VLAD vector, and stores it in the route in one "
                                   "transaction: a schema-1 route becomes schema 2, and a crash leaves it as it "
                                   "was. Nothing else in the route changes. `tnr-air repeat` does the same when it "
                                   "opens a route without it.")
    p.add_argument("route", type=Path)
    p.add_argument("--config", type=Path, help="platform config YAML (default: built-in defaults)")
    p.set_defaults(func=_upgrade)

    p = sub.add_parser("experiences", help="what repeats have learned: views per node, when, conditions, matches",
                       description="Lists the learned experiences of every node that has any: how many, when the "
                                   "first and last were added, the conditions they were seen in (lighting, season, "
                                   "brightness) and how often later repeats matched them. The taught view of each "
                                   "node is not listed: it is always there.")
    p.add_argument("route", type=Path)
    p.add_argument("--json", action="store_true", help="every experience as a JSON list")
    p.set_defaults(func=_experiences)

    p = sub.add_parser("forget", help="drop learned experiences: by age, or all of them (the taught views stay)")
    p.add_argument("route", type=Path)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--older-than", type=float, metavar="DAYS", help="those added more than DAYS days ago")
    which.add_argument("--all-learned", action="store_true", help="every learned experience")
    p.set_defaults(func=_forget)


def _fail(exc: Exception) -> int:
    print(f"tnr-air: error: {exc}", file=sys.stderr)
    return 2


def _info(args) -> int:
    from tnr_air.route.inspection import MIN_REPEAT_NODES, summarize
    from tnr_air.route.store import RouteMap

    try:
        with RouteMap.open(args.route) as route:
            summary = summarize(route)
    except RouteError as exc:
        return _fail(exc)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0

    def metres(v):
        return "-" if v is None else f"{v:.2f} m"

    per_node = summary["bytes_per_node"]
    lines = [
        ("route", summary["path"]),
        ("nodes", f"{summary['nodes']}" + ("" if summary["complete"] else "  (teaching was interrupted)")
         + (f"  (cannot be repeated: a repeat needs at least {MIN_REPEAT_NODES})"
            if summary["nodes"] < MIN_REPEAT_NODES else "")),
        ("length", metres(summary["length_m"])),
        ("duration", f"{summary['duration_s']:.1f} s"),
        ("spacing min/mean/max", " / ".join(metres(summary[k]) for k in
                                             ("spacing_min_m", "spacing_mean_m", "spacing_max_m"))),
        ("commands", str(summary["commands"])),
        ("platform", summary["platform"]),
        ("camera", summary["camera"]),
        ("working resolution", summary["working_resolution"]),
        ("extractor", summary["extractor"]),
        ("descriptors stored as", summary["descriptor_encoding"]),
        ("global descriptor", summary["global_descriptor"]),
        ("created", summary["created_utc"]),
        ("schema version", str(summary["schema_version"])),
        ("route index", "impostor levels " + ("stored" if summary["impostor_levels"] else "missing") + ", VLAD "
         + ("stored" if summary["vlad"] else "missing")
         + ("" if summary["impostor_levels"] and summary["vlad"] else
            " (`tnr-air route upgrade` stores them; repeat makes them before flying)")),
        ("experiences", f"{summary['experiences']} learned (`tnr-air route experiences` lists them)"),
        ("size on disk", f"{summary['size_bytes'] / 1e6:.2f} MB"
         + ("" if per_node is None else f" ({per_node / 1024:.1f} KiB per node)")),
    ]
    width = max(len(k) for k, _ in lines)
    for k, v in lines:
        print(f"{k:<{width}}  {v}")
    return 0


def _verify(args) -> int:
    from tnr_air.route.inspection import verify

    report = verify(args.route)
    for note in report.notes:
        print(f"note: {note}")
    for problem in report.problems:
        print(f"problem: {problem}")
    if report.ok:
        print(f"{args.route}: sound ({report.nodes_checked} nodes checked)")
        return 0
    print(f"{args.route}: DAMAGED ({len(report.problems)} problem(s))", file=sys.stderr)
    return 1


def _export(args) -> int:
    import dataclasses

    from tnr_air.route.store import RouteMap

    out: Path = args.out
    try:
        with RouteMap.open(args.route) as route:
            images = out / "images"
            images.mkdir(parents=True, exist_ok=True)
            with (out / "nodes.csv").open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["index", "distance_m", "time_s", "x_m", "y_m", "z_m", "yaw_rad", "cmd_forward_m_s",
                            "cmd_right_m_s", "cmd_down_m_s", "cmd_yaw_rate_rad_s", "shift_dx_px", "shift_dy_px",
                            "shift_similarity", "keypoints", "image"])
                for node in route.nodes():
                    name = f"node_{node.index:06d}.jpg"
                    # the stored JPEG as it is: no second lossy encoding
                    (images / name).write_bytes(route.image_jpeg(node.index))
                    s = node.shift_to_next
                    w.writerow([node.index, node.distance_m, node.time_s, *node.pose.as_tuple(),
                                *node.command.as_array().tolist(),
                                *(("", "", "") if s is None else (s.dx_px, s.dy_px, s.similarity)),
                                len(route.features(node.index)), f"images/{name}"])
            c = route.commands()
            with (out / "commands.csv").open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(["time_s", "distance_m", "forward_m_s", "right_m_s", "down_m_s", "yaw_rate_rad_s"])
                for row in zip(c.time_s, c.distance_m, *c.velocity.T):
                    w.writerow([float(v) for v in row])
            meta = dataclasses.asdict(route.metadata)
            meta.update(route.info)
            (out / "metadata.json").write_text(json.dumps(meta, indent=2))
            print(f"exported {len(route)} nodes and {len(c)} commands to {out}")
    except RouteError as exc:
        return _fail(exc)
    except OSError as exc:
        return _fail(f"{out}: cannot write: {exc}")
    return 0


def _show(args) -> int:
    from tnr_air.route.plot import contact_sheet, plot_route
    from tnr_air.route.store import RouteMap

    map_png = args.out or args.route.with_name(args.route.name + ".map.png")
    sheet_png = map_png.with_name(map_png.name.removesuffix(".png").removesuffix(".map") + ".contact.png")
    try:
        with RouteMap.open(args.route) as route:
            plot_route(route, map_png)
            contact_sheet(route, sheet_png, max_images=max(1, args.max_images))
    except RouteError as exc:
        return _fail(exc)
    print(f"wrote {map_png} and {sheet_png}")
    return 0


def _upgrade(args) -> int:
    from tnr_air.config import load_config
    from tnr_air.progress import bar
    from tnr_air.route.metadata import SCHEMA_VERSION
    from tnr_air.route.upgrade import ensure_route_index

    try:
        done = ensure_route_index(args.route, load_config(args.config), progress=bar)
    except RouteError as exc:
        return _fail(exc)
    print(done or f"{args.route}: up to date (schema {SCHEMA_VERSION}, route index stored)")
    return 0


def _experiences(args) -> int:
    import dataclasses

    from tnr_air.route.store import RouteMap
    from tnr_air.table import format_table

    try:
        with RouteMap.open(args.route) as route:
            learned, distances, version = route.experiences(), route.distances, route.version
    except RouteError as exc:
        return _fail(exc)
    if args.json:
        print(json.dumps([dataclasses.asdict(e) | {"distance_m": float(distances[e.node])} for e in learned],
                         indent=2))
        return 0
    if not learned:
        print(f"{args.route}: no learned experiences"
              + (f" (schema {version}: a repeat that learns, or `tnr-air route upgrade`, adds the table)"
                 if version < 3 else " (only the taught views)"))
        return 0
    rows = []
    for node in sorted({e.node for e in learned}):
        views = [e for e in learned if e.node == node]
        labels = sorted({str(e.conditions[k]) for e in views for k in ("season", "lighting") if k in e.conditions})
        rows.append({"node": node, "distance": float(distances[node]), "count": len(views),
                     "first": min(e.added_utc for e in views)[:16].replace("T", " "),
                     "last": max(e.added_utc for e in views)[:16].replace("T", " "),
                     "conditions": ", ".join(labels) or "-",
                     "brightness": " / ".join(f"{e.brightness:.0f}" for e in views),
                     "matched": sum(e.matched for e in views),
                     "ids": " ".join(str(e.id) for e in views)})
    print(format_table(rows, [("node", "node", None), ("distance", "at m", ".1f"), ("count", "learned", None),
                              ("first", "first added (UTC)", None), ("last", "last added (UTC)", None),
                              ("conditions", "conditions", None), ("brightness", "brightness", None),
                              ("matched", "matched", None), ("ids", "ids", None)]))
    print(f"{len(learned)} learned experience(s) at {len(rows)} of {len(distances)} nodes; "
          f"{len({e.flight for e in learned})} flight(s)")
    return 0


def _forget(args) -> int:
    import math

    from tnr_air.route.experiences import ExperienceWriter

    if args.older_than is not None and not (math.isfinite(args.older_than) and args.older_than >= 0):
        print(f"tnr-air: error: --older-than must be a number of days >= 0, got {args.older_than:g}", file=sys.stderr)
        return 2
    try:
        with ExperienceWriter.open(args.route) as writer:
            dropped = writer.forget(older_than_days=args.older_than, all_learned=args.all_learned)
    except RouteError as exc:
        return _fail(exc)
    which = "every learned experience" if args.all_learned else f"experiences added over {args.older_than:g} days ago"
    print(f"{args.route}: dropped {dropped} ({which}); the taught views stay")
    return 0

