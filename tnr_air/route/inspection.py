"""Summaries and integrity checks of route files (what `tnr-air route info` and `route verify` print)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tnr_air.route.errors import RouteError
from tnr_air.route.store import RouteMap


MIN_REPEAT_NODES = 2  # a repeat localises between nodes and steers towards the next one


def repeat_problem(route: RouteMap) -> str:
    """Why `route` cannot be repeated ("" when it can): a teach that stopped before its second node."""
    n = len(route)
    if n >= MIN_REPEAT_NODES:
        return ""
    why = " (its teach stopped before the first node was recorded)" if n == 0 else ""
    return (f"{route.path}: the route holds {n} node{'' if n == 1 else 's'}{why}; a route needs at least "
            f"{MIN_REPEAT_NODES} to be repeated: teach it again")


def require_repeatable(route: RouteMap) -> None:
    problem = repeat_problem(route)
    if problem:
        raise RouteError(problem)


def summarize(route: RouteMap) -> dict:
    """Counts, length, spacing and sizes of an open route, as plain values."""
    d = route.distances
    spacing = np.diff(d) if d.size > 1 else np.zeros(0)
    m = route.metadata
    size = route.size_bytes()
    times = route.times()
    storage = route.info.get("storage", {})
    return {
        "path": str(route.path),
        "nodes": len(route),
        "complete": route.complete,
        "length_m": float(d[-1] - d[0]) if d.size else 0.0,
        "duration_s": float(times[-1] - times[0]) if times.size else 0.0,
        "spacing_min_m": float(spacing.min()) if spacing.size else None,
        "spacing_mean_m": float(spacing.mean()) if spacing.size else None,
        "spacing_max_m": float(spacing.max()) if spacing.size else None,
        "commands": len(route.commands()),
        "platform": f"{m.platform} ({m.platform_kind})",
        "camera": f"{m.camera.width}x{m.camera.height} fx={m.camera.fx:.1f} fy={m.camera.fy:.1f}",
        "working_resolution": f"{m.working_width}x{m.working_height}",
        "extractor": f"{m.extractor} {m.extractor_version} (weights {m.weights_hash}, {m.descriptor_dim}-D)",
        "descriptor_encoding": storage.get("descriptor_encoding", "?"),
        "global_descriptor": m.global_descriptor,
        "created_utc": m.created_utc,
        "schema_version": route.version,
        "impostor_levels": route.impostor_levels() is not None,
        "vlad": route.vlad() is not None,
        "experiences": len(route.experiences()),
        "size_bytes": size,
        "bytes_per_node": size / len(route) if len(route) else None,
    }


@dataclass
class VerifyReport:
    path: str
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    nodes_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def verify(path: str | os.PathLike, max_problems: int = 20) -> VerifyReport:
    """Check a route file end to end: SQLite integrity, every node decodes with consistent shapes and finite
    values, distances never decrease, commands are finite and in time order."""
    report = VerifyReport(str(path))
    try:
        route = RouteMap.open(Path(path))
    except RouteError as exc:
        report.problems.append(str(exc))
        return report
    with route:
        try:
            report.problems += [f"sqlite integrity check: {p}" for p in route.integrity_check()[:max_problems]]
        except RouteError as exc:
            report.problems.append(str(exc))
        if not route.complete:
            report.notes.append("teaching was interrupted (a crash or an error); the nodes it holds are intact")
        if repeat_problem(route):
            report.notes.append(f"cannot be repeated: it holds {len(route)} node(s), a repeat needs at least "
                                f"{MIN_REPEAT_NODES}")
        m = route.metadata
        previous = -np.inf
        global_dim = None
        for i in range(len(route)):
            if len(report.problems) >= max_problems:
                report.notes.append("stopped after too many problems")
                break
            try:
                node = route.node(i)
                if node.index != i:
                    report.problems.append(f"node {i}: stored with index {node.index}")
                if node.distance_m < previous:
                    report.problems.append(f"node {i}: distance {node.distance_m:.3f} m is before the previous "
                                           f"node's {previous:.3f} m")
                previous = node.distance_m
                f = route.features(i)
                if f.dim != m.descriptor_dim:
                    report.problems.append(f"node {i}: {f.dim}-D descriptors, the route says {m.descriptor_dim}")
                image = route.image(i)
                if image.shape[:2] != (m.working_height, m.working_width):
                    report.problems.append(f"node {i}: image is {image.shape[1]}x{image.shape[0]}")
                g = route.global_descriptor(i)
                if global_dim is not None and g.size != global_dim:
                    report.problems.append(f"node {i}: global descriptor has {g.size} values, node 0 {global_dim}")
                global_dim = global_dim or g.size
            except RouteError as exc:
                report.problems.append(str(exc))
            report.nodes_checked += 1
        try:
            # damaged values raise; a missing part is only a note (teaching or `route upgrade` makes it)
            parts = {"impostor levels": ("impostor", route.impostor_levels()), "VLAD": ("vlad", route.vlad())}
            for what, (key, part) in parts.items():
                if part is None and key in route.info:
                    report.problems.append(f"route index: {what} settings are stored but not one value per node")
            missing = [what for what, (key, part) in parts.items() if part is None and key not in route.info]
            if missing:
                report.notes.append(f"no route index ({', '.join(missing)}; schema 1 or an interrupted teach): "
                                    "`tnr-air route upgrade` stores it")
        except RouteError as exc:
            report.problems.append(str(exc))
        try:  # every learned experience decodes, against an existing node, with the route's descriptors
            for e in route.experiences():
                if not 0 <= e.node < len(route):
                    report.problems.append(f"experience {e.id}: of node {e.node}, which the route lacks")
                elif route.experience_features(e.id).dim != m.descriptor_dim:
                    report.problems.append(f"experience {e.id}: descriptors are not {m.descriptor_dim}-D")
            route.experience_globals()
        except RouteError as exc:
            report.problems.append(str(exc))
        try:
            c = route.commands()
            if not (np.isfinite(c.time_s).all() and np.isfinite(c.distance_m).all() and np.isfinite(c.velocity).all()):
                report.problems.append("commands hold non-finite values")
            if np.any(np.diff(c.time_s) < 0):
                report.problems.append("commands are not in time order")
        except RouteError as exc:
            report.problems.append(str(exc))
    return report
