"""Node-to-node image shifts, stored in the route so repeat can use them (e.g. to steer between nodes).

The shift itself is computed by tnr_air.vpr (the histogram of shifts); teaching hands that in as a callable
`shift_fn(query, reference)` returning an object with `dx`, `dy` (None when there is no reliable shift) and
`similarity`, such as tnr_air.vpr.hos.ShiftResult, or a (dx, dy, similarity) tuple. The shift of node i to
node i + 1 is the shift of i + 1's keypoints against i's, in pixels of the feature keypoints.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

from tnr_air.features.base import Features
from tnr_air.route.store import NodeShift

ShiftFn = Callable[[Features, Features], Any]


def shift_to_next(shift_fn: ShiftFn, this_node: Features, next_node: Features) -> Optional[NodeShift]:
    """The stored shift from `this_node` to `next_node`, or None when the pair gives no reliable shift."""
    result = shift_fn(next_node, this_node)
    if isinstance(result, (tuple, list)):
        dx, dy, similarity = result
    else:
        dx, dy, similarity = result.dx, result.dy, result.similarity
    if dx is None or dy is None:
        return None
    values = (float(dx), float(dy), float(similarity))
    if not all(math.isfinite(v) for v in values):
        return None
    return NodeShift(*values)
