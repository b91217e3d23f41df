"""`tnr-air route info|verify|export|show|upgrade ROUTE`: look into a taught route file, or bring an older one up
to date."""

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
