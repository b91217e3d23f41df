"""Two-stage place recognition.

Stage 1 ranks every node of the map by its global descriptor and keeps the top K; stage 2 re-ranks those K by
the histogram-of-shifts similarity and gives each its image shift. Passing `candidates` skips stage 1 (the
particle filter does this while it is confident). The global descriptor is VLAD over a vocabulary learned from
the map (`vpr.global_descriptor: vlad`, tnr_air/vpr/vlad.py; a route stores both) or the pooled grid descriptor
(`pooled`, which needs no vocabulary).

Stage 2 ranks by `score` = similarity / the node's impostor level: the node's mean HoS similarity to a fixed
sample of other map images that are not its neighbours. It comes from the map alone: a route stores every
node's level (made at the end of teaching, see tnr_air/route/impostor.py); otherwise it is computed the first
time the node is compared, then cached. Images of generic texture (foliage, gravel) match everything a little;
this keeps them from outranking the true place (on grief-seasons recall@1 over all places goes from 0.64 to
0.70). The score is also what the particle filter takes: about 1 for an image unrelated to the node, well above
1 for the node's own place, on any route and in any light, so it is absolute evidence, not only a ranking.

Experiences (tnr_air/vpr/views.py): a node may have learned views besides its taught one. Stage 1 then searches
every view's global descriptor, and a node's stage-1 similarity is its best view's. Stage 2 compares each
candidate node against one or two of its views: the one whose global descriptor is nearest the
query's, and for the node steered by also its taught view, never all of them.
The node's match is its best view's; its `dx`, `dy` are composed to the taught view (the view's own shift plus
the view's stored shift to the taught one), `view_dx`, `view_dy` are against the view itself. A learned view is
scored against the node's impostor level (docs/repeat.md gives the measurement behind it). A route without
experiences gives exactly the matches it gave before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Protocol, Sequence

import numpy as np
import torch

from tnr_air.config import HosConfig, VprConfig
from tnr_air.features.base import Features
from tnr_air.vpr.global_descriptor import pooled_descriptor
from tnr_air.vpr.hos import HistogramOfShifts, PaddedFeatures
from tnr_air.vpr.index import GlobalIndex
from tnr_air.vpr.views import TAUGHT, ExperienceSource, ViewCache, compose
from tnr_air.vpr.vlad import learn_vocabulary, vlad_descriptor



class PlaceDatabase(Protocol):
    """What the recogniser needs from a map: a route file (RouteMap) or an in-memory list."""

    def __len__(self) -> int: ...

    def features(self, index: int) -> Features: ...

    def global_descriptors(self) -> np.ndarray: ...


class FeatureList:
    """An in-memory PlaceDatabase (evaluation, tests, a route being taught)."""

    def __init__(self, feats: Sequence[Features]):
        self._feats = list(feats)
        self._globals = np.stack([pooled_descriptor(f) for f in self._feats]) if self._feats else np.zeros((0, 1))

    def __len__(self) -> int:
        return len(self._feats)

    def features(self, index: int) -> Features:
        return self._feats[index]

    def global_descriptors(self) -> np.ndarray:
        return self._globals


@dataclass(frozen=True)
class PlaceMatch:
    node: int
    similarity: float  # HoS similarity (stage 2); 0 when the pair has too few matches
    dx: Optional[float]  # pixels: a feature at x in the node's image is at x + dx in the query
    dy: Optional[float]
    n_matches: int
    stage1_similarity: Optional[float]  # cosine of the global descriptors; None when stage 1 was skipped
    score: float = 0.0  # what stage 2 ranks by: similarity / the node's impostor level (raw similarity without levels)
    experience: int = TAUGHT  # the view matched: 0 the taught view, else the learned experience's id
    view_dx: Optional[float] = None  # pixels, against the matched view itself (= dx for the taught view)
    view_dy: Optional[float] = None


class PlaceRecognizer:
    LEARNED_MARGIN = 1.5  # a learned view is matched when it scores this many times the taught view (docs/repeat.md)
    def __init__(self, database: PlaceDatabase, vpr: VprConfig | None = None, hos: HosConfig | None = None,
                 device: str = "cpu", impostor_levels: Optional[Sequence[float]] = None,
                 vlad: Optional[tuple[np.ndarray, np.ndarray]] = None,
                 experiences: Optional[ExperienceSource] = None):
        """`impostor_levels`: every node's level, made beforehand with the same settings (a route stores them);
        without them each level is computed the first time its node is compared. `vlad`: the vocabulary and
        every node's VLAD vector, made beforehand (a route stores them); without them they are made from the
        map's features on the first global search. `experiences`: the nodes' learned views (a route's, or an
        ExperienceList); None or empty: every node has its taught view only."""
        self.db = database
        self.cfg = vpr or VprConfig()
        self.hos = HistogramOfShifts(hos or HosConfig(), device=device)
        self.device = device
        self._index: Optional[GlobalIndex] = None
        self._vlad = vlad
        self._impostor: dict[int, float] = {}
        self.views = ViewCache(experiences, len(database))
        self._view_rows: Optional[tuple[np.ndarray, np.ndarray]] = None  # stage-1 row -> (node, view id)
        self._pooled: Optional[dict[int, np.ndarray]] = None  # learned view id -> its pooled descriptor
        if impostor_levels is not None:
            if len(impostor_levels) != len(database):
                raise ValueError(f"{len(impostor_levels)} impostor levels for {len(database)} nodes")
            self._impostor = {i: float(v) for i, v in enumerate(impostor_levels)}

    @property
    def index(self) -> GlobalIndex:
        """Stage 1's index: one row per view (the nodes' taught views first, then the learned ones)."""
        if self._index is None:  # built on first global search: tracking-only use never pays for it
            nodes = self.vlad()[1] if self.cfg.global_descriptor == "vlad" else self.db.global_descriptors()
            rows_node, rows_view = np.arange(len(nodes)), np.full(len(nodes), TAUGHT)
            if len(self.views):
                ids = sorted(self.views.info)
                learned = (self._learned_pooled() if self.cfg.global_descriptor == "pooled" else
                           {i: self.describe(self.views.features(i)) for i in ids})
                nodes = np.concatenate([np.asarray(nodes, np.float32), np.stack([learned[i] for i in ids])])
                rows_node = np.concatenate([rows_node, [int(self.views.info[i].node) for i in ids]])
                rows_view = np.concatenate([rows_view, ids])
            self._view_rows = rows_node, rows_view
            self._index = GlobalIndex(nodes, self.cfg.exact_search_max)
        return self._index

    def _learned_pooled(self) -> dict[int, np.ndarray]:
        """Every learned view's pooled grid descriptor (what picks the views stage 2 compares): the stored one
        where the source has it (a route stores it, as for its nodes), else made from the view's features."""
        if self._pooled is None:
            ids, _, vectors = self.views.source.experience_globals()
            dim = self.db.global_descriptors().shape[1]
            stored = {int(i): v for i, v in zip(ids, vectors)} if len(ids) and vectors.shape[1] == dim else {}
            self._pooled = {i: np.asarray(stored[i] if i in stored else pooled_descriptor(self.views.features(i)),
                                          np.float32) for i in self.views.info}
        return self._pooled

    def vlad(self) -> tuple[np.ndarray, np.ndarray]:
        """(vocabulary (W, D), every node's VLAD vector (N, W * D)), made from the map's features if not given."""
        if self._vlad is None:
            n = len(self.db)
            vocabulary = learn_vocabulary((self.db.features(i).descriptors for i in range(n)), self.cfg.vlad_words)
            self._vlad = vocabulary, np.stack([vlad_descriptor(self.db.features(i), vocabulary) for i in range(n)])
        return self._vlad

    def describe(self, query: Features) -> np.ndarray:
        """The stage-1 vector of an image."""
        if self.cfg.global_descriptor == "vlad":
            return vlad_descriptor(query, self.vlad()[0])
        return pooled_descriptor(query)

    def recognize(self, query: Features, candidates: Sequence[int] | None = None,
                  top_k: int | None = None, steer_node: Optional[int] = None) -> list[PlaceMatch]:
        """Ranked matches, best first. `candidates` = node indices to compare (skips stage 1). `steer_node`: the
        node whose shift is to steer by (the filter's estimate): with learned views, compared against two of
        them (the taught one and the nearest learned one), every other node against its nearest view only."""
        n = len(self.db)
        if n == 0:
            return []
        stage1: dict[int, float] = {}
        nearest: dict[int, int] = {}  # node -> its view nearest the query by the global descriptor
        k = top_k or self.cfg.top_k
        if candidates is None:
            index = self.index
            if len(self.views) == 0:
                idx, sims = index.search(self.describe(query), k)
                nodes = [int(i) for i in idx]
                stage1 = dict(zip(nodes, map(float, sims)))
            else:  # rows are views: a node's stage-1 similarity is its best view's, k distinct nodes kept
                rows_node, rows_view = self._view_rows
                idx, sims = index.search(self.describe(query), k * (1 + max(map(len, self.views.of_node.values()))))
                for row, sim in zip(idx, sims):
                    node = int(rows_node[row])
                    if node not in stage1 and len(stage1) < k:
                        stage1[node], nearest[node] = float(sim), int(rows_view[row])
                nodes = list(stage1)
        else:
            nodes = sorted({int(c) for c in candidates if 0 <= int(c) < n})
        if not nodes:
            return []
        if len(self.views):
            pairs = self._views_to_compare(query, nodes, nearest, steer_node)
        else:
            pairs = [(node, TAUGHT) for node in nodes]
        refs = PaddedFeatures.stack([self.db.features(node) if view == TAUGHT else self.views.features(view)
                                     for node, view in pairs], dim=query.dim if len(query) else None,
                                    device=self.device)
        if candidates is None and 0 < self.cfg.finalists < len(pairs) and self.cfg.coarse_keypoints < len(query):
            pairs, refs = self._finalists(query, pairs, refs)
            kept = {node for node, _ in pairs}
            nodes = [node for node in nodes if node in kept]
        best: dict[int, PlaceMatch] = {}
        for (node, view), r in zip(pairs, self.hos.compare(query, refs)):
            score = r.similarity / self.impostor_level(node)
            # a learned view's shift carries its own error to the taught view too: it wins only by a margin
            if node in best and best[node].score * (self.LEARNED_MARGIN if view != TAUGHT else 1.0) >= score:
                continue
            to_dx, to_dy = self.views.shift_to_taught(view)
            best[node] = PlaceMatch(node, r.similarity, compose(r.dx, to_dx), compose(r.dy, to_dy), r.n_matches,
                                    stage1.get(node), score, view, r.dx, r.dy)
        matches = [best[node] for node in nodes]
        matches.sort(key=lambda m: (-m.score, -(m.stage1_similarity or 0.0), m.node))
        return matches

    def _views_to_compare(self, query: Features, nodes: list[int], nearest: dict[int, int],
                          steer_node: Optional[int]) -> list[tuple[int, int]]:
        """(node, view) pairs for stage 2: each node's view nearest the query (stage 1's, else by the pooled
        descriptor); the steering node's taught view and nearest learned view."""
        pooled = None
        pairs = []
        for node in nodes:
            views = self.views.views(node)
            if len(views) == 1:
                pairs.append((node, TAUGHT))
                continue
            if node in nearest and node != steer_node:
                pairs.append((node, nearest[node]))
                continue
            if pooled is None:
                pooled = pooled_descriptor(query)
                learned = self._learned_pooled()
                taught = self.db.global_descriptors()
            sims = np.array([taught[node] @ pooled] + [learned[v] @ pooled for v in views[1:]])
            if node == steer_node:
                pairs += [(node, TAUGHT), (node, views[1 + int(np.argmax(sims[1:]))])]
            else:
                pairs.append((node, views[int(np.argmax(sims))]))
        return pairs

    def _finalists(self, query: Features, pairs: list[tuple[int, int]],
                   refs: PaddedFeatures) -> tuple[list[tuple[int, int]], PaddedFeatures]:
        """The `finalists` of stage 1's (node, view) pairs that score best against the query's `coarse_keypoints`
        strongest keypoints, and their references: a global search compares only those with every keypoint (the
        similarity of a fraction of the keypoints ranks the candidates nearly as the whole does, at that fraction
        of the cost)."""
        strongest = np.argsort(-query.scores, kind="stable")[:self.cfg.coarse_keypoints]
        coarse = Features(query.keypoints[strongest], query.descriptors[strongest], query.scores[strongest],
                          query.image_size, query.scale)
        scores = [r.similarity / self.impostor_level(node)
                  for (node, _), r in zip(pairs, self.hos.compare(coarse, refs))]
        keep = sorted(sorted(range(len(pairs)), key=lambda i: (-scores[i], pairs[i]))[:self.cfg.finalists])
        idx = torch.tensor(keep, dtype=torch.long, device=refs.xy.device)
        return [pairs[i] for i in keep], PaddedFeatures(refs.xy[idx], refs.desc[idx], refs.score[idx], refs.valid[idx])

    def impostor_level(self, node: int) -> float:
        """The node's mean HoS similarity to up to `impostor_samples` map images more than `impostor_gap` nodes
        away, evenly spread along the route (deterministic); 1.0 when disabled or the map is too small."""
        if node in self._impostor:
            return self._impostor[node]
        cfg = self.cfg
        n = len(self.db)
        # the others are the nodes below node - gap and above node + gap, counted without listing the route
        below = max(0, min(n, node - cfg.impostor_gap))
        above = min(n, node + cfg.impostor_gap + 1)
        n_others = below + (n - above)
        level = 1.0
        if cfg.impostor_samples > 0 and n_others:
            ranks = {int(round(t)) for t in np.linspace(0, n_others - 1, min(cfg.impostor_samples, n_others))}
            pick = sorted(r if r < below else above + (r - below) for r in ranks)
            feats = self.db.features(node)
            refs = PaddedFeatures.stack([self.db.features(i) for i in pick] + [feats],
                                        dim=feats.dim if len(feats) else None, device=self.device)
            sims = [r.similarity for r in self.hos.compare(feats, refs)]
            # the node against itself is the scale (on real routes the level is 2-6% of it): a node that matches
            # nothing else gets a floor of 0.5% of it, not a level near 0 that would make any weak match look certain
            level = max(float(np.mean(sims[:-1])), 0.005 * sims[-1], 1e-6)
        self._impostor[node] = level
        return level

    def impostor_levels(self, progress=None) -> np.ndarray:
        """(N,) every node's impostor level (made where missing); `progress(items, desc, total)` wraps the loop."""
        nodes = range(len(self.db))
        for node in (progress(nodes, "impostor levels", len(nodes)) if progress else nodes):
            self.impostor_level(node)
        return np.array([self._impostor[i] for i in nodes], float)
