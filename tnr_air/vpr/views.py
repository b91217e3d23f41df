"""A node's views: its taught view (experience 0) and the experiences a repeat learned of it.

An experience stores its shift to the taught view (dx, dy px; a feature at x in the taught image is near x + dx in
the experience's image) and its lateral offset from the taught camera (m, right positive). A query's shift against
the experience composes with it to the shift against the taught view, which is what steers:
dx_qt = dx_et + dx_qe (likewise dy). The lateral offset is not composed: it is measured through the view against the
taught node's 3-D points (tnr_air/localize/lateral.py), so it is relative to the taught camera already.

`ExperienceSource` is what the recogniser reads: a route file (RouteMap, tnr_air/route/) or `ExperienceList`, an
in-memory one (evaluation, tests).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import numpy as np

from tnr_air.features.base import Features
from tnr_air.localize.lateral import ViewOfNode

TAUGHT = 0  # the experience id of every node's taught view


class ExperienceInfo(Protocol):
    """An experience's metadata, as the recogniser reads it (tnr_air.route's Experience has these fields)."""

    id: int
    node: int
    dx_px: float
    dy_px: float
    lateral_m: Optional[float]


class ExperienceSource(Protocol):
    def experiences(self, node: Optional[int] = None) -> Sequence[ExperienceInfo]: ...

    def experience_features(self, exp_id: int) -> Features: ...

    def experience_globals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class LearnedView:
    """An in-memory experience: metadata as the route's, features and global vector beside it."""

    id: int
    node: int
    dx_px: float
    dy_px: float
    lateral_m: Optional[float]
    features: Features
    global_vector: Optional[np.ndarray] = None  # None: the recogniser describes the features itself
    flight: Optional[str] = None  # the flight that learned it: its views at neighbouring nodes give it depth


class ExperienceList:
    """An in-memory ExperienceSource that grows as views are learned (`add`)."""

    def __init__(self, views: Sequence[LearnedView] = ()):
        self._views: list[LearnedView] = []
        self._next_id = TAUGHT + 1  # ids are never reused, also after a view is removed
        for v in views:
            self._append(v)

    def _append(self, view: LearnedView) -> None:
        if view.id <= TAUGHT or any(v.id == view.id for v in self._views):
            raise ValueError(f"experience id {view.id}: ids are unique and >= 1 (0 is the taught view)")
        self._views.append(view)
        self._next_id = max(self._next_id, view.id + 1)

    def add(self, node: int, features: Features, dx_px: float, dy_px: float, lateral_m: Optional[float] = None,
            global_vector: Optional[np.ndarray] = None, flight: Optional[str] = None) -> int:
        """Learn a view of `node`; returns its id."""
        exp_id = self._next_id
        self._append(LearnedView(exp_id, int(node), float(dx_px), float(dy_px), lateral_m, features, global_vector,
                                 flight))
        return exp_id

    def remove(self, exp_id: int) -> None:
        self._views = [v for v in self._views if v.id != exp_id]

    def __len__(self) -> int:
        return len(self._views)

    def experiences(self, node: Optional[int] = None) -> list[LearnedView]:
        return [v for v in self._views if node is None or v.node == node]

    def experience_features(self, exp_id: int) -> Features:
        for v in self._views:
            if v.id == exp_id:
                return v.features
        raise KeyError(f"no experience {exp_id}")

    def experience_globals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids, nodes, vectors) of the views that carry a global vector."""
        have = [v for v in self._views if v.global_vector is not None]
        if not have:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 0), np.float32)
        return (np.array([v.id for v in have]), np.array([v.node for v in have]),
                np.stack([np.asarray(v.global_vector, np.float32) for v in have]))


class ViewCache:
    """The learned views of a route as the recogniser uses them: per node its experiences' metadata, features
    read when first compared and kept in a small cache (like RouteMap's own)."""

    def __init__(self, source: Optional[ExperienceSource], n_nodes: int, cache_views: int = 192):
        self.source = source
        infos = list(source.experiences()) if source is not None else []
        self.info = {int(e.id): e for e in infos if 0 <= int(e.node) < n_nodes}
        self.of_node: dict[int, list[int]] = {}
        for e in sorted(self.info.values(), key=lambda e: e.id):
            self.of_node.setdefault(int(e.node), []).append(int(e.id))
        self._features: OrderedDict[int, Features] = OrderedDict()
        self._cache_views = cache_views

    def __len__(self) -> int:
        return len(self.info)

    def views(self, node: int) -> list[int]:
        """The node's view ids, the taught one first."""
        return [TAUGHT] + self.of_node.get(node, [])

    def shift_to_taught(self, exp_id: int) -> tuple[float, float]:
        if exp_id == TAUGHT:
            return 0.0, 0.0
        e = self.info[exp_id]
        return float(e.dx_px), float(e.dy_px)

    def view_of_node(self, exp_id: int, with_partners: bool = True):
        """The view as the lateral fit uses it; `with_partners`: with the
        views its flight learned up to two nodes either side, nearest first, whose pairs with it give it depth."""
        partners = []
        e = self.info[exp_id]
        flight = getattr(e, "flight", None)  # None: not known which flight learned it, so no partners
        if with_partners and flight:
            for step in (1, 2):
                for node in (int(e.node) - step, int(e.node) + step):
                    partners += [(node, i, self.features(i), self.shift_to_taught(i))
                                 for i in self.of_node.get(node, []) if getattr(self.info[i], "flight", None) == flight]
        return ViewOfNode(exp_id, self.features(exp_id), self.shift_to_taught(exp_id), tuple(partners))

    def features(self, exp_id: int) -> Features:
        if exp_id in self._features:
            self._features.move_to_end(exp_id)
            return self._features[exp_id]
        feats = self.source.experience_features(exp_id)
        self._features[exp_id] = feats
        if len(self._features) > self._cache_views:
            self._features.popitem(last=False)
        return feats


def compose(view_shift: Optional[float], shift_to_taught: float) -> Optional[float]:
    """The shift against the taught view from the shift against a view and that view's shift to the taught one."""
    return None if view_shift is None else view_shift + shift_to_taught
