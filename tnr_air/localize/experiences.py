"""The learning rule (`best_view_score`, `decide`; the thresholds are the config's `experiences:` keys), which the
repeat's Learner (tnr_air/route/learning.py) learns into the route by, and ExperienceBook, which learns views of an
in-memory route by it for `tnr-air eval experiences`.

At a node where the localiser has its confirmed fix, the frame's best score against the node's views
(similarity / the node's impostor level; the localiser compares one or two views, the others are scored when that
is below the novelty score) decides: at or above `novelty_score` the view that matched is noted; below it, but at
least `min_score`, the frame is a new view of the node, added with the shift the system estimated against the
taught view (the match's composed dx, dy); a weaker match's shift is not trusted. A node keeps at most
`max_per_node` learned views; when one more comes, the one matched least (then the oldest) goes, never the newest.
The taught view always stays.

A flight (for `tnr-air eval experiences`, a session) is also judged as a whole (`flight_is_new`): where the median
of its nodes' best scores is below `flight_novelty_score`, the route is seen in a new light everywhere (dusk, snow),
and every node it decided is learned, also those whose frame matched above the novelty score. A single frame's
score cannot tell that: in the simulator a winter dusk scores a median of 3.7-5.3 against a summer teach, an
autumn day 7.6-10.8, and a second flight in the light of the first one far above both (docs/measured.md).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from tnr_air.config import ExperiencesConfig
from tnr_air.features.base import Features
from tnr_air.vpr.recognizer import PlaceMatch, PlaceRecognizer
from tnr_air.vpr.views import TAUGHT, ExperienceList, ExperienceSource

MATCHED, ADD, SKIP = "matched", "add", "skip"  # what a frame at a node does: note its view, become one, or neither
MIN_FLIGHT_NODES = 3  # a flight that decided fewer nodes is judged frame by frame only


def best_view_score(node: int, features: Features, match: PlaceMatch, recognizer: PlaceRecognizer,
                    views: ExperienceSource, novelty_score: float) -> tuple[float, int]:
    """(best score, view id) of the frame against the node's views (the taught one and those `views` holds,
    a route or an ExperienceList). The match's own score stands where it reaches `novelty_score`; below it the
    node's other views are scored too, as the localiser compares only one or two of them."""
    best = (float(match.score), int(match.experience))
    if best[0] >= novelty_score:
        return best
    others = [int(v.id) for v in views.experiences(node) if v.id != match.experience]
    if match.experience != TAUGHT:
        others.append(TAUGHT)
    if not others or not len(features):
        return best
    refs = [recognizer.db.features(node) if i == TAUGHT else views.experience_features(i) for i in others]
    level = recognizer.impostor_level(node)
    return max([best, *((r.similarity / level, i) for r, i in zip(recognizer.hos.compare(features, refs), others))])


def decide(score: float, cfg: ExperiencesConfig) -> str:
    """MATCHED at or above the novelty score; ADD below it but at least min_score (a weaker match's shift is not
    trusted); SKIP below that."""
    if score >= cfg.novelty_score:
        return MATCHED
    return ADD if score >= cfg.min_score else SKIP


def tentative(what: str, cfg: ExperiencesConfig) -> bool:
    """Whether a frame decided `what` is a tentative view, waiting for its flight's verdict: a MATCHED frame is
    learned after all where the flight as a whole turns out new (flight_is_new)."""
    return what == MATCHED and cfg.flight_novelty_score > 0


def flight_is_new(scores: Sequence[float], cfg: ExperiencesConfig) -> tuple[bool, Optional[float]]:
    """(new, median) of a flight's decided nodes' best scores: new where the median is below
    `flight_novelty_score`, judged over at least MIN_FLIGHT_NODES nodes (median None: no node decided)."""
    if not len(scores):
        return False, None
    median = float(np.median(scores))
    return (cfg.flight_novelty_score > 0 and len(scores) >= MIN_FLIGHT_NODES
            and median < cfg.flight_novelty_score), median


def may_be_new(scores: Sequence[float], n_nodes: int, cfg: ExperiencesConfig) -> bool:
    """Whether a flight that has decided `scores` so far, on a route of `n_nodes`, can still turn out new as a
    whole: not once more than half of the route's nodes scored at or above `flight_novelty_score` (the median of
    whatever it decides is then at or above it too), so its later tentative views need not be written."""
    return cfg.flight_novelty_score > 0 and 2 * sum(s >= cfg.flight_novelty_score for s in scores) <= n_nodes


class ExperienceBook:
    """An in-memory route's learned views (`views`, an ExperienceList) with the learning rule and match counts."""

    def __init__(self, cfg: Optional[ExperiencesConfig] = None):
        self.cfg = cfg or ExperiencesConfig()
        self.views = ExperienceList()
        self.matched: dict[int, int] = {}
        self.added_at: dict[int, float] = {}
        self.last_median: Optional[float] = None  # the last session's median score (learn_session)

    def score(self, node: int, features: Features, match: PlaceMatch, recognizer: PlaceRecognizer) -> tuple:
        """(best score, view) of the frame against the node's views."""
        return best_view_score(node, features, match, recognizer, self.views, self.cfg.novelty_score)

    def learn(self, node: int, features: Features, match: Optional[PlaceMatch], recognizer: PlaceRecognizer,
              when: float) -> int:
        """One frame alone, judged by its own score: added as a view of `node` where it is new (returns 1), else
        the view that matched is noted (0)."""
        return self.learn_session([(node, features, match)], recognizer, when)

    def learn_session(self, frames: Sequence[tuple], recognizer: PlaceRecognizer, when: float) -> int:
        """A session's frames, (node, features, match) each at its own node: a frame becomes a view where it is
        new, or where the session as a whole is (`flight_is_new`); otherwise the view that matched is noted.
        Returns how many were added; `last_median` is the session's median score."""
        decided = []
        for node, features, match in frames:
            if match is None or match.dx is None or match.dy is None:
                continue
            if match.node != node:
                raise ValueError(f"the match is of node {match.node}, not {node}")
            score, view = self.score(node, features, match, recognizer)
            what = decide(score, self.cfg)
            if what != SKIP:
                decided.append((node, features, match, score, view, what))
        new, self.last_median = flight_is_new([d[3] for d in decided], self.cfg)
        added = 0
        for node, features, match, _, view, what in decided:
            if what == MATCHED and view != TAUGHT:
                self.matched[view] = self.matched.get(view, 0) + 1
            if (what == ADD or (new and tentative(what, self.cfg))) and self.cfg.max_per_node > 0:
                self._add(node, features, match, when)
                added += 1
        return added

    def _add(self, node: int, features: Features, match: PlaceMatch, when: float) -> None:
        """`features` as a new view of `node`, the least useful one beyond the bound dropped (never the new one)."""
        exp_id = self.views.add(node, features, match.dx, match.dy)
        self.added_at[exp_id] = when
        learned = self.views.experiences(node)
        if len(learned) > self.cfg.max_per_node:
            drop = min((v for v in learned if v.id != exp_id),
                       key=lambda v: (self.matched.get(v.id, 0), self.added_at[v.id], v.id))
            self.views.remove(drop.id)
