"""Particle filter over the distance along the taught route (metres).

Each particle is one guess of how far along the route the vehicle is. Per camera frame the repeat loop calls
`predict(delta_m)` with the odometry's distance increment and `update(scores)` with the place-recognition
scores `{node_index: similarity}` of the nodes it compared; `estimate()` then gives the position, a confidence
and the mode, and `candidate_nodes()` says which nodes to compare next frame (None: all of them, i.e. run
stage 1 over the whole route).

Models (parameters in `LocalizeConfig`, documented in docs/repeat.md):
- Start: particles uniform over the whole route (the vehicle may start anywhere on it).
- Motion: x += delta + N(0, sigma), sigma = motion_noise_fraction * |delta| + motion_noise_m; a particle
  moved past either end of the route is drawn again uniformly over it (a guess that has left the route).
- Measurement: the scores are HoS similarities, and each node's impostor level (what unrelated images score
  against it) is known. A score is interpolated linearly between the two places around each particle, a place
  without a score, or scoring below its level, counting as scoring its level. The particle's weight is
  multiplied by likelihood ** score_exponent (relative to the cloud's best, in (0, 1], for the numbers' sake),
  where the likelihood is the score divided by the interpolated impostor level while not TRACKING (places far
  apart compete: generic texture that matches everything a little must not outweigh the true place), and while
  TRACKING the score itself (the candidate window's neighbours compete: the similarity falls off smoothly away
  from a node, while the neighbours' levels differ by their texture), where a place outside the window counts
  as the window's weakest, never as its own level: particles re-seeded on textured places far away must not
  gain on a weak frame for their high levels. A frame with no usable score (black frame, no matches) carries no
  information and leaves the weights alone.
- Resampling (filterpy) when the effective sample size drops below resample_ess_fraction * particles.
- Recovery: while confidence is below reseed_below_confidence, each informative update re-seeds a share of the
  particles (reseed_fraction); on becoming LOST a larger share (lost_reseed_fraction). Of the re-seeded
  particles, reseed_at_scores go to the nodes this frame scored above the impostor level (drawn in proportion
  to their likelihood, within +-mode_window_m), the rest uniformly over the route; while TRACKING all of them
  uniformly (the frame scored only the window, where the cloud already is). Seeding at the scores makes
  a global fix as quick on a 100 km route as on a 100 m one, where uniform particles alone would lie 100 m
  apart.
- Estimate: the weighted mean of the particles within +-mode_window_m of the densest spot of the cloud (the
  window holding the most weight), so a second mode does not pull the estimate into the gap between them.
- Confidence = concentration * agreement. Concentration: the share of weight within +-confidence_window_m of
  the estimate. Agreement: a running mean over informative frames of the evidence at the cloud before the
  update, weighing the newest frame by agreement_smoothing while it rises and by agreement_fall_smoothing while
  it falls (quick to trust a place that stands out, slow to drop on a weak stretch between nodes). The evidence of a place is its score divided by its impostor level, mapped from
  evidence_score_none (no evidence) to evidence_score_full (full evidence) and clipped to [0, 1]: how far the
  place the filter believes in stands out against unrelated images. It is absolute: where the route does not
  exist, no place stands out, and the filter never becomes confident however compact its cloud; a compact cloud
  in the wrong place (the vehicle was moved) loses confidence and goes LOST. Frames without information leave
  the weights alone and shrink the agreement by blind_decay, so confidence cannot rise on them and a long blind
  stretch ends in LOST.
- Confirmation: a fix (TRACKING entered from INITIALISING or LOST) is provisional until the particles have moved
  confirm_distance_m along the route in TRACKING. A hovering vehicle sees one view, frame after frame, and one
  view can match a place that is not there about as well as a dark view matches its own place; flying on a
  wrong fix breaks the match within a metre, flying on a true one keeps it. While provisional, a confidence
  below lost_confidence is LOST at once (no lost_after_updates grace) and the agreement is forgotten, so the
  next fix has to be earned again from scratch.

Cost per frame is O(P log P + P log N) (sort of the particles, binary searches on the node distances): it
never builds an array as long as the route, so tracking costs the same on any route length.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import operator
from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np
from filterpy.monte_carlo import stratified_resample, systematic_resample

from tnr_air.config import LocalizeConfig

# filterpy walks the cumulative sum until it passes each sample position and does not clamp its last value to 1;
# a sum that rounds to just below 1 would run past the end, so weights are scaled up by this before resampling.
_RESAMPLE_ROUNDING_MARGIN = 1e-9
_MAX_SCORE = 1e6  # scores above this count as this (a score of 10 is already certain)


class LocalizationMode(enum.Enum):
    INITIALISING = "initialising"  # not localised yet: compare the whole route (stage 1 over all nodes)
    TRACKING = "tracking"  # confident: compare only the nodes near the estimate (stage 1 skipped)
    LOST = "lost"  # was tracking, confidence stayed low: re-seeded, comparing the whole route again


@dataclass(frozen=True)
class Estimate:
    distance_m: float  # along the route
    confidence: float  # [0, 1]: concentration of the weight near distance_m times agreement of recent frames
    mode: LocalizationMode
    node_index: int  # the node nearest distance_m (the one to steer by)
    spread_m: float  # RMS distance of the particles from distance_m
    confirmed: bool = False  # TRACKING, and the fix has held over confirm_distance_m of flight


class ParticleFilter:
    """Particle filter along a route. `distances_m` are the nodes' distances along the route (RouteMap.distances:
    non-decreasing; nodes captured on the spot share a distance). `impostor_levels`: each node's impostor level
    (what unrelated images score against it); the scores given to `update` are then HoS similarities. Without
    it the scores are taken as already divided by the levels (a level of 1 everywhere). `rng` makes runs
    reproducible (filterpy's resampling too, seeded from it)."""

    def __init__(self, distances_m, cfg: Optional[LocalizeConfig] = None,
                 rng: Optional[np.random.Generator] = None, impostor_levels=None):
        self.cfg = cfg if cfg is not None else LocalizeConfig()
        self._rng = rng if rng is not None else np.random.default_rng()
        d = np.asarray(distances_m, dtype=float)
        if d.ndim != 1:
            raise ValueError(f"distances_m must be one-dimensional, got shape {d.shape}")
        if d.size < 2:
            raise ValueError(f"the route needs at least 2 nodes, got {d.size}")
        if not np.isfinite(d).all():
            raise ValueError(f"distances_m: node {int(np.flatnonzero(~np.isfinite(d))[0])} has a non-finite distance")
        if (np.diff(d) < 0).any():
            bad = int(np.flatnonzero(np.diff(d) < 0)[0]) + 1
            raise ValueError(f"distances_m must not decrease: node {bad} is at {d[bad]:.3f} m, "
                             f"node {bad - 1} at {d[bad - 1]:.3f} m")
        if d[-1] <= d[0]:
            raise ValueError(f"the route has zero length (all nodes at {d[0]:.3f} m)")
        self._distances = d
        # Nodes captured on the spot share one distance: the filter sees them as one place and takes the best of
        # their scores. Built once, O(N); nothing per frame is O(N).
        self._places_m, self._place_of_node = np.unique(d, return_inverse=True)
        # each place's impostor level (the mean of its nodes'): what an unrelated image scores there
        if impostor_levels is None:
            self._place_level = np.ones(self._places_m.size)
        else:
            levels = np.asarray(impostor_levels, dtype=float)
            if levels.shape != d.shape or not (np.isfinite(levels).all() and (levels > 0).all()):
                raise ValueError(f"impostor_levels must be {d.size} positive finite values, one per node")
            self._place_level = (np.bincount(self._place_of_node, levels)
                                 / np.bincount(self._place_of_node).astype(float))
        self._start_m = float(d[0])
        self._end_m = float(d[-1])
        self._last_scores: dict[int, float] = {}
        self.restart()

    # -- public API --------------------------------------------------------------------------------------------
    @property
    def node_distances(self) -> np.ndarray:
        """(N,) the nodes' distances along the route, metres (read-only view)."""
        view = self._distances.view()
        view.flags.writeable = False
        return view

    @property
    def route_length_m(self) -> float:
        return self._end_m - self._start_m

    @property
    def particles(self) -> np.ndarray:
        """(P,) particle positions, metres along the route (read-only view, for plots and the console)."""
        view = self._positions.view()
        view.flags.writeable = False
        return view

    @property
    def weights(self) -> np.ndarray:
        """(P,) normalised particle weights (read-only view)."""
        view = self._weights.view()
        view.flags.writeable = False
        return view

    @property
    def mode(self) -> LocalizationMode:
        return self._mode

    def restart(self) -> None:
        """Forget everything: particles uniform over the route, INITIALISING."""
        n = self.cfg.particles
        self._positions = self._rng.uniform(self._start_m, self._end_m, n)
        self._weights = np.full(n, 1.0 / n)
        self._mode = LocalizationMode.INITIALISING
        self._streak = 0  # consecutive updates meeting the condition of the next mode change
        self._last_scores = {}
        self._agreement = 0.0  # running mean of how well frames match the cloud
        self._to_confirm_m = 0.0  # TRACKING: distance still to fly before the fix is confirmed
        self._lost_at_m: Optional[float] = None  # LOST: where the lost fix was, moved on by odometry since
        self._lost_flown_m = 0.0  # LOST: distance flown since (the odometry's error grows with it)
        self._cached: Optional[Estimate] = None

    def predict(self, delta_m: float) -> None:
        """Move every particle by the odometry's distance increment since the last call, plus noise."""
        delta = float(delta_m)
        if not math.isfinite(delta):
            raise ValueError(f"delta_m is {delta_m!r}, not a finite distance")
        sigma = self.cfg.motion_noise_fraction * abs(delta) + self.cfg.motion_noise_m
        self._positions += delta
        if self._lost_at_m is not None:  # the lost fix, carried on by odometry until a new fix is confirmed
            self._lost_at_m += delta
            self._lost_flown_m += abs(delta)
        if self._mode is LocalizationMode.TRACKING:
            self._to_confirm_m = max(0.0, self._to_confirm_m - abs(delta))
            if self._to_confirm_m <= 0:
                self._lost_at_m = None
        if sigma > 0:
            self._positions += self._rng.normal(0.0, sigma, self._positions.size)
        # a particle moved past either end is a guess that has left the route: it is drawn again uniformly, with
        # an average particle's weight. Clipping would pile such guesses up on the end node, whose spike then
        # looks like the densest spot of an uncertain cloud.
        off = (self._positions < self._start_m) | (self._positions > self._end_m)
        if off.any():
            self._positions[off] = self._rng.uniform(self._start_m, self._end_m, int(off.sum()))
            self._weights[off] = 1.0 / self._weights.size
            self._weights /= self._weights.sum()
        self._cached = None

    def update(self, scores: Mapping[int, float]) -> Estimate:
        """Weigh the particles by this frame's place-recognition scores {node_index: HoS similarity >= 0} (divided
        by the node's impostor level when the filter was built without the levels).

        Nodes left out score their impostor level. Non-finite scores are ignored and negative ones count as 0; an empty
        mapping, or one whose best score is at most `min_peak_score`, carries no information (a black frame):
        the weights stay, the mode logic still runs. A node index outside the route is an error."""
        table = self._weigh(scores)
        if table is not None:
            self._resample_if_degenerate()
        else:  # nothing seen: trust in the last match fades, so a long blind stretch ends in LOST
            self._agreement *= 1.0 - self.cfg.blind_decay
        self._cached = None
        estimate = self.estimate()
        self._advance_mode(estimate, table)
        if table is not None and estimate.confidence < self.cfg.reseed_below_confidence:
            # while TRACKING only uniformly: the frame's scores are the window's, where the cloud already is
            self._reseed(self.cfg.reseed_fraction,
                         None if self._mode is LocalizationMode.TRACKING else table)
        return self.estimate()

    def estimate(self) -> Estimate:
        if self._cached is None:
            self._cached = self._compute_estimate()
        return self._cached

    def candidate_nodes(self) -> Optional[list[int]]:
        """Nodes to compare next frame: None (all: run stage 1 over the route) unless TRACKING; then the nodes
        within +-max(candidate_window_m, 2 * spread) of the estimate, always including the nearest node and its
        neighbours, at most candidate_max_nodes of them."""
        if self._mode is not LocalizationMode.TRACKING:
            return None
        est = self.estimate()
        n_nodes = self._distances.size
        half_m = max(self.cfg.candidate_window_m, 2.0 * est.spread_m)
        lo = int(np.searchsorted(self._distances, est.distance_m - half_m, side="left"))
        hi = int(np.searchsorted(self._distances, est.distance_m + half_m, side="right"))
        lo = max(0, min(lo, est.node_index - 1))
        hi = min(n_nodes, max(hi, est.node_index + 2))
        cap = self.cfg.candidate_max_nodes
        if hi - lo > cap:  # centre the capped window on the nearest node
            lo = max(0, est.node_index - cap // 2)
            hi = min(n_nodes, lo + cap)
            lo = max(0, hi - cap)
        return list(range(lo, hi))

    # -- measurement -------------------------------------------------------------------------------------------
    def _weigh(self, scores: Mapping[int, float]) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """Multiply the weights by the frame's likelihood. Returns the frame's (places, scores), or None when the
        frame carries no information."""
        table = self._place_scores(scores)
        if table is None:
            return None
        places, best = table
        x = self._positions
        m = self._places_m
        level = self._place_level
        j = np.clip(np.searchsorted(m, x, side="right") - 1, 0, m.size - 2)
        t = np.clip((x - m[j]) / (m[j + 1] - m[j]), 0.0, 1.0)
        # a place without a score, or scoring below its impostor level, counts as scoring its level
        raw_j = self._lookup(places, best, j, np.nan)  # NaN: the place was not compared
        raw_k = self._lookup(places, best, j + 1, np.nan)
        at_j = np.fmax(raw_j, level[j])  # fmax: a NaN gives the level
        at_k = np.fmax(raw_k, level[j + 1])
        s = (1.0 - t) * at_j + t * at_k
        ratio = s / ((1.0 - t) * level[j] + t * level[j + 1])  # >= 1: how far this place stands out
        cfg = self.cfg
        evidence = np.clip((ratio - cfg.evidence_score_none) / (cfg.evidence_score_full - cfg.evidence_score_none),
                           0.0, 1.0)
        # quick to rise when a place stands out, slower to fall on a weak stretch (between nodes, at night)
        seen = float(np.dot(self._weights, evidence))
        alpha = cfg.agreement_smoothing if seen >= self._agreement else cfg.agreement_fall_smoothing
        self._agreement = (1.0 - alpha) * self._agreement + alpha * seen
        # While places far apart compete (not tracking), the likelihood is the score over the impostor level:
        # generic texture that matches everything a little must not outweigh the true place. Within the tracking
        # window the competitors are neighbours, whose levels differ by their texture, not by where the vehicle
        # is: there the raw similarity, which falls off smoothly away from a node, is the better likelihood. A
        # place outside the window was not compared: it counts as the window's weakest place, not as its own
        # level, or on a weak stretch (night) particles on textured places far away gain on every frame.
        if self._mode is LocalizationMode.TRACKING:
            worst = float(np.maximum(best, level[places]).min())
            likelihood = ((1.0 - t) * np.where(np.isnan(raw_j), worst, at_j)
                          + t * np.where(np.isnan(raw_k), worst, at_k))
        else:
            likelihood = ratio
        w = self._weights * (likelihood / likelihood.max()) ** cfg.score_exponent
        total = w.sum()
        if not (total > 0 and math.isfinite(total)):  # cannot happen: every factor is positive; never divide by 0
            w = np.ones_like(w)
            total = w.sum()
        self._weights = w / total
        return table

    def _place_scores(self, scores: Mapping[int, float]) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """(sorted place indices, their scores) for the scored nodes, or None for an uninformative frame."""
        if not scores:
            return None
        n_nodes = self._distances.size
        nodes = np.empty(len(scores), dtype=np.int64)
        values = np.empty(len(scores), dtype=float)
        for k, (node, value) in enumerate(scores.items()):
            try:
                i = operator.index(node)
            except TypeError:
                raise ValueError(f"scores: node index {node!r} is not an integer") from None
            if not 0 <= i < n_nodes:
                raise ValueError(f"scores: node {i} is not on the route (nodes 0..{n_nodes - 1})")
            nodes[k] = i
            values[k] = float(value)
        # a huge score is as good as certain; capped so that its power stays finite
        values = np.where(np.isfinite(values), np.clip(values, 0.0, _MAX_SCORE), 0.0)
        peak = values.max()
        if peak <= 0 or peak <= self.cfg.min_peak_score:
            return None
        self._last_scores = {int(i): float(v) for i, v in zip(nodes, values)}
        places, slot = np.unique(self._place_of_node[nodes], return_inverse=True)
        best = np.zeros(places.size)
        np.maximum.at(best, slot, values)  # nodes sharing a place: the best one counts
        return places, best

    @staticmethod
    def _lookup(places: np.ndarray, table: np.ndarray, query: np.ndarray, default) -> np.ndarray:
        """The table's value for each queried place, `default` for a place without a score."""
        pos = np.minimum(np.searchsorted(places, query), places.size - 1)
        return np.where(places[pos] == query, table[pos], default)

    # -- resampling, recovery, mode ----------------------------------------------------------------------------
    def _resample_if_degenerate(self) -> None:
        n = self._weights.size
        ess = 1.0 / float(np.sum(self._weights ** 2))
        if ess >= self.cfg.resample_ess_fraction * n:
            return
        resample = systematic_resample if self.cfg.resampler == "systematic" else stratified_resample
        # filterpy draws its offsets from numpy's global generator: seeded from this filter's own for the call
        # (and the global state put back), so that a run is reproducible from `rng` alone
        outside = np.random.get_state()
        np.random.seed(int(self._rng.integers(2 ** 32)))
        try:
            index = resample(self._weights * (1.0 + _RESAMPLE_ROUNDING_MARGIN))
        finally:
            np.random.set_state(outside)
        self._positions = self._positions[index]
        self._weights = np.full(n, 1.0 / n)

    def _reseed(self, fraction: float, table: Optional[tuple[np.ndarray, np.ndarray]]) -> None:
        """Move a share of the particles: some to the places the frame `table` scored, the rest uniformly."""
        n = self._positions.size
        k = int(round(fraction * n))
        if k == 0:
            return
        index = self._rng.choice(n, size=k, replace=False)
        fresh = self._rng.uniform(self._start_m, self._end_m, k)
        k_scored = int(round(self.cfg.reseed_at_scores * k)) if table is not None else 0
        if k_scored:
            places, best = table
            # only places that beat an impostor, in proportion to their likelihood ratio
            p = np.maximum(best / self._place_level[places], 1.0) ** self.cfg.score_exponent - 1.0
            if p.sum() > 0:
                pick = self._rng.choice(places.size, size=k_scored, p=p / p.sum())
                win = self.cfg.mode_window_m
                fresh[:k_scored] = self._places_m[places[pick]] + self._rng.uniform(-win, win, k_scored)
        self._positions[index] = np.clip(fresh, self._start_m, self._end_m)
        self._weights[index] = 1.0 / n  # as much as an average particle: a fair chance, not a takeover
        self._weights /= self._weights.sum()
        self._cached = None

    def _advance_mode(self, estimate: Estimate, table: Optional[tuple[np.ndarray, np.ndarray]]) -> None:
        cfg = self.cfg
        confidence = estimate.confidence
        if self._mode is LocalizationMode.TRACKING:
            self._streak = self._streak + 1 if confidence < cfg.lost_confidence else 0
            provisional = self._to_confirm_m > 0
            if self._streak >= cfg.lost_after_updates or (provisional and self._streak):
                self._mode = LocalizationMode.LOST
                self._streak = 0
                if provisional:  # the fix did not hold once flown on: earn the next one from scratch; it
                    # keeps the anchor it was found by (if any): a fix that broke at once says nothing new
                    self._agreement = 0.0
                else:  # a confirmed fix says where the vehicle was: expect it back there, moved by odometry
                    self._lost_at_m, self._lost_flown_m = estimate.distance_m, 0.0
                self._reseed(cfg.lost_reseed_fraction, table)
        else:
            confident = table is not None and confidence >= self._tracking_threshold(estimate.distance_m)
            self._streak = self._streak + 1 if confident else 0
            if self._streak >= cfg.tracking_after_updates:
                self._mode = LocalizationMode.TRACKING
                self._streak = 0
                self._to_confirm_m = cfg.confirm_distance_m
        if self._cached is not None:  # a re-seed above cleared it; else only the mode changed
            self._cached = dataclasses.replace(self._cached, mode=self._mode, confirmed=self._confirmed())

    def _confirmed(self) -> bool:
        return self._mode is LocalizationMode.TRACKING and self._to_confirm_m <= 0

    def _tracking_threshold(self, distance_m: float) -> float:
        """The confidence that (re)enters TRACKING: lower while LOST where the estimate is where the lost fix has
        gone by odometry (a weak stretch, not a new place)."""
        cfg = self.cfg
        if self._mode is LocalizationMode.LOST and self._lost_at_m is not None:
            window = cfg.reacquire_window_m + cfg.motion_noise_fraction * self._lost_flown_m
            if abs(distance_m - self._lost_at_m) <= window:
                return min(cfg.reacquire_confidence, cfg.tracking_confidence)
        return cfg.tracking_confidence

    # -- estimate ----------------------------------------------------------------------------------------------
    def _compute_estimate(self) -> Estimate:
        order = np.argsort(self._positions, kind="stable")
        xs = self._positions[order]
        ws = self._weights[order]
        cum = np.concatenate(([0.0], np.cumsum(ws)))
        win = self.cfg.mode_window_m
        lo = np.searchsorted(xs, xs - win, side="left")
        hi = np.searchsorted(xs, xs + win, side="right")
        best = int(np.argmax(cum[hi] - cum[lo]))  # the window around a particle that holds the most weight
        a, b = int(lo[best]), int(hi[best])
        mass = ws[a:b].sum()
        distance = float(np.dot(ws[a:b], xs[a:b]) / mass) if mass > 0 else float(xs[best])
        distance = min(self._end_m, max(self._start_m, distance))  # a mean can round past the route's end
        cw = self.cfg.confidence_window_m
        c_lo = int(np.searchsorted(xs, distance - cw, side="left"))
        c_hi = int(np.searchsorted(xs, distance + cw, side="right"))
        concentration = min(1.0, max(0.0, float(cum[c_hi] - cum[c_lo])))
        confidence = concentration * min(1.0, max(0.0, self._agreement))
        spread = float(math.sqrt(max(0.0, float(np.dot(ws, (xs - distance) ** 2)))))
        return Estimate(distance, confidence, self._mode, self._nearest_node(distance), spread, self._confirmed())

    def _nearest_node(self, distance_m: float) -> int:
        """The node nearest `distance_m`; among nodes sharing that distance, the best-scored one of the last
        informative frame (else the first)."""
        m = self._places_m
        j = int(np.searchsorted(m, distance_m))
        if j >= m.size or (j > 0 and distance_m - m[j - 1] <= m[j] - distance_m):
            j -= 1
        place_m = m[j]
        first = int(np.searchsorted(self._distances, place_m, side="left"))
        last = int(np.searchsorted(self._distances, place_m, side="right"))
        if last - first > 1:
            tied = [(v, i) for i, v in self._last_scores.items() if first <= i < last]
            if tied:
                return max(tied)[1]
        return first
