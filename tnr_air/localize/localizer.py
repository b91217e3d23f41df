"""One localisation step per camera frame: place recognition, then the particle filter.

The repeat loop (tnr_air/repeat.py) and `tnr-air eval localize` (tnr_air/eval/localize_eval.py) both run
`Localizer.step`, so what the evaluation measures on recorded sequences is what flies:

- not TRACKING: stage 1 ranks the whole route and stage 2 compares its top K; TRACKING: only the filter's
  candidate window is compared (stage 1 skipped);
- the filter takes each compared node's HoS similarity and knows every node's impostor level (what unrelated
  images score against it): similarity / level is about 1 for an image unrelated to the node, far above 1 at its
  own place;
- the shift to steer by is the one against the estimate's node, compared on its own when the search did not
  include it; with experiences it is against the node's best view, composed to the taught view
  (`PlaceMatch.dx`, `.experience` says which view; tnr_air/vpr/recognizer.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

from tnr_air.features.base import Features
from tnr_air.localize.particle_filter import Estimate, ParticleFilter
from tnr_air.vpr.recognizer import PlaceMatch, PlaceRecognizer


@dataclass(frozen=True)
class LocalizationStep:
    estimate: Estimate
    match: Optional[PlaceMatch]  # the estimate's node against this frame: similarity and shift (dx, dy)
    matches: list[PlaceMatch] = field(default_factory=list)  # every node compared, best score first
    recognize_ms: float = 0.0
    filter_ms: float = 0.0
    global_search: bool = False  # stage 1 ranked the whole route (not TRACKING before this frame)


class Localizer:
    """Place recognition feeding the particle filter. `predict(delta_m)` with each odometry increment, `step(features)`
    with each new camera frame."""

    def __init__(self, recognizer: PlaceRecognizer, pf: ParticleFilter):
        if len(recognizer.db) != len(pf.node_distances):
            raise ValueError(f"the recogniser has {len(recognizer.db)} nodes, the filter {len(pf.node_distances)}")
        self.recognizer = recognizer
        self.pf = pf

    @classmethod
    def for_route(cls, route, cfg, rng=None) -> "Localizer":
        """The repeat loop's localiser for an open RouteMap with config `cfg`. The route's index (impostor levels,
        VLAD) is used where it fits the configuration; what is missing is made here, before the flight, rather
        than at its first frames."""
        from tnr_air.route.upgrade import index_for_repeat

        levels, vlad = index_for_repeat(route, cfg)
        # a route that learned holds experiences of its nodes (tnr_air/route/); an older one holds none
        experiences = route if callable(getattr(route, "experience_globals", None)) else None
        recognizer = PlaceRecognizer(route, cfg.vpr, cfg.hos.for_extractor(cfg.features.extractor),
                                     impostor_levels=levels, vlad=vlad, experiences=experiences)
        if levels is None:
            recognizer.impostor_levels()
        if cfg.vpr.global_descriptor == "vlad" and vlad is None:
            recognizer.vlad()
        return cls(recognizer, ParticleFilter(route.distances, cfg.localize, rng, recognizer.impostor_levels()))

    def predict(self, delta_m: float) -> None:
        self.pf.predict(delta_m)

    def estimate(self) -> Estimate:
        return self.pf.estimate()

    def step(self, features: Features) -> LocalizationStep:
        t0 = time.perf_counter()
        candidates = self.pf.candidate_nodes()
        # with experiences the node steered by is compared against two of its views, the others against one
        steer = self.pf.estimate().node_index if candidates is not None else None
        matches = self.recognizer.recognize(features, candidates, steer_node=steer)
        t1 = time.perf_counter()
        est = self.pf.update({m.node: m.similarity for m in matches if m.similarity > 0})
        t2 = time.perf_counter()
        match = next((m for m in matches if m.node == est.node_index), None)
        if match is None:  # the nearest node was not compared (stage 1 did not rank it)
            found = self.recognizer.recognize(features, [est.node_index], steer_node=est.node_index)
            match = found[0] if found else None
        return LocalizationStep(est, match, matches, 1e3 * (t1 - t0 + time.perf_counter() - t2), 1e3 * (t2 - t1),
                                candidates is None)
