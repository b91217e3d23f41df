"""Learning views of a route's nodes: which view is new, and which learned views to keep.

The rule the repeat learns by (and `tnr-air eval experiences` with it): at a node where the localiser has its
confirmed fix, the frame's best match against the node's views scores `score` = similarity / the node's impostor
level. A frame that scores below `novelty_score` is a new view of the node: it is added with the shift the system
estimated against the taught view (the match's composed dx, dy), if it scores at least `min_score`: below it the
shift itself is not to be trusted (on grief-michigan every shift more than 30 px off scored 3 or less), and a
view learned with a wrong shift passes its error on to every later match of it. Otherwise the view that matched
is noted. A node
keeps at most `max_per_node` learned views; when one more comes, the one matched least (then the oldest) goes.
The taught view always stays.
"""

from __future__ import annotations

from typing import Optional

from tnr_air.features.base import Features
from tnr_air.vpr.recognizer import PlaceMatch
from tnr_air.vpr.views import TAUGHT, ExperienceList

NOVELTY_SCORE = 8.0  # below this many impostor levels against the node's views, a view is new
MIN_SCORE = 4.0  # a view scoring less has a shift too uncertain to learn from
MAX_PER_NODE = 3


def is_new_view(match: Optional[PlaceMatch], novelty_score: float = NOVELTY_SCORE,
                min_score: float = MIN_SCORE) -> bool:
    """Whether a frame at its node's confirmed fix is a view worth learning: it has a shift against the node (so
    its shift to the taught view is known), matches the node's views weakly, but not so weakly that the shift is
    in doubt."""
    return (match is not None and match.dx is not None and match.dy is not None
            and min_score <= match.score < novelty_score)


class ExperienceBook:
    """An in-memory route's learned views (`views`, an ExperienceList) with the keep rule and match counts."""

    def __init__(self, max_per_node: Optional[int] = None, novelty_score: float = NOVELTY_SCORE,
                 min_score: float = MIN_SCORE):
        self.max_per_node = MAX_PER_NODE if max_per_node is None else max_per_node
        self.novelty_score = novelty_score
        self.min_score = min_score
        self.views = ExperienceList()
        self.matched: dict[int, int] = {}
        self.added_at: dict[int, float] = {}

    def learn(self, node: int, features: Features, match: Optional[PlaceMatch], when: float) -> int:
        """Add the frame as a view of `node` where it is new (returns 1), else note the view that matched (0)."""
        if match is not None and match.node != node:
            raise ValueError(f"the match is of node {match.node}, not {node}")
        if not is_new_view(match, self.novelty_score, self.min_score):
            if match is not None and match.experience != TAUGHT:
                self.matched[match.experience] = self.matched.get(match.experience, 0) + 1
            return 0
        if self.max_per_node <= 0:
            return 0
        exp_id = self.views.add(node, features, match.dx, match.dy)
        self.added_at[exp_id] = when
        learned = self.views.experiences(node)
        if len(learned) > self.max_per_node:
            drop = min((v for v in learned if v.id != exp_id),
                       key=lambda v: (self.matched.get(v.id, 0), self.added_at[v.id], v.id))
            self.views.remove(drop.id)
        return 1
