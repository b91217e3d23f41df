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
"""

from __future__ import annotations

from typing import Optional

from tnr_air.config import ExperiencesConfig
from tnr_air.features.base import Features
from tnr_air.vpr.recognizer import PlaceMatch, PlaceRecognizer
from tnr_air.vpr.views import TAUGHT, ExperienceList, ExperienceSource

MATCHED, ADD, SKIP = "matched", "add", "skip"  # what a frame at a node does: note its view, become one, or neither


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


class ExperienceBook:
    """An in-memory route's learned views (`views`, an ExperienceList) with the learning rule and match counts."""

    def __init__(self, cfg: Optional[ExperiencesConfig] = None):
        self.cfg = cfg or ExperiencesConfig()
        self.views = ExperienceList()
        self.matched: dict[int, int] = {}
        self.added_at: dict[int, float] = {}

    def score(self, node: int, features: Features, match: PlaceMatch, recognizer: PlaceRecognizer) -> tuple:
        """(best score, view) of the frame against the node's views."""
        return best_view_score(node, features, match, recognizer, self.views, self.cfg.novelty_score)

    def learn(self, node: int, features: Features, match: Optional[PlaceMatch], recognizer: PlaceRecognizer,
              when: float) -> int:
        """Add the frame as a view of `node` where it is new (returns 1), else note the view that matched (0)."""
        if match is None or match.dx is None or match.dy is None:
            return 0
        if match.node != node:
            raise ValueError(f"the match is of node {match.node}, not {node}")
        score, view = self.score(node, features, match, recognizer)
        what = decide(score, self.cfg)
        if what == MATCHED:
            if view != TAUGHT:
                self.matched[view] = self.matched.get(view, 0) + 1
            return 0
        if what == SKIP or self.cfg.max_per_node <= 0:
            return 0
        exp_id = self.views.add(node, features, match.dx, match.dy)
        self.added_at[exp_id] = when
        learned = self.views.experiences(node)
        if len(learned) > self.cfg.max_per_node:
            drop = min((v for v in learned if v.id != exp_id),
                       key=lambda v: (self.matched.get(v.id, 0), self.added_at[v.id], v.id))
            self.views.remove(drop.id)
        return 1
