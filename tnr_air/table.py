"""Plain-text tables for the CLI and the benchmarks."""

from __future__ import annotations

import math
from typing import Sequence


def _fmt(v, spec: str | None) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return format(v, spec or ".3g")
    return str(v)


def format_table(rows: Sequence[dict], columns: Sequence[tuple[str, str, str | None]]) -> str:
    """columns = (key, header, format spec); returns the table as text with a header rule."""
    cells = [[h for _, h, _ in columns]] + [[_fmt(r.get(k), f) for k, _, f in columns] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(row, widths)))
             for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
