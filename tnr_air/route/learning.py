"""Learning in the repeat loop: when a new view of a node is added to the route, and when a flight's views are kept.

At a confirmed fix (TRACKING on a fix that has held over localize.confirm_distance_m, what repeat already steers
by), the first frame within PASS_WINDOW_M of a node decides for that node, once per flight:
- its best score against the node's views (similarity / impostor level; best_view_score and decide in
  tnr_air/localize/experiences.py, the rule `tnr-air eval experiences` learns by too) at or above
  experiences.novelty_score:
  the view that matched is noted (its match count is what the bound keeps useful views by);
- below it, but at or above experiences.min_score: the frame is added as a new experience, with the shift to the
  taught view the loop steers by (the match's dx, dy, composed through the matched view), the lateral offset,
  the brightness and what is known of the conditions; a weaker match is not trusted for its shift, and the next
  frame within the window is tried instead.
Where experiences.flight_novelty_score is on, a frame that matched well is also written (pending, *tentative*) and
waits for the flight's verdict: the flight as a whole is new where its decided nodes' median score is below it
(flight_is_new: a dusk, snow), and its tentative views are then kept too, as views of every node it passed; otherwise
they are deleted at the flight's end and the flight has learned only its frames that were new by themselves
(once more than half of the route's nodes scored at or above it, the flight cannot be new, and no more are written).
While the fix is provisional (TRACKING, not yet confirmed), each frame is held for the node it matched best among
those the localiser compared (next to the estimate's), the best-matching frame of each node, and
decided as above, one per frame, once the fix confirms (the confirmation vouches for where the vehicle was), or
forgotten when the fix breaks: a flight's first fix is earned hovering at its start, so without this the start,
the one place every later flight must find in its own light, would never be learned. Nothing is learned while
lost. The flight's experiences are pending (readers do not see them) until its end: kept when it reached the end
of the route while tracking, deleted otherwise (a wrong-place repeat never confirms a fix; a fix that is lost
mid-flight drops what the flight learned so far, as the flight was then not where it thought). A killed flight's
pending rows are deleted by the next writer.
"""

from __future__ import annotations

import datetime
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Optional, Sequence

import cv2
import numpy as np

from tnr_air.config import ExperiencesConfig
from tnr_air.features.base import Features
from tnr_air.localize.experiences import (MATCHED, SKIP, best_view_score, decide, flight_is_new, may_be_new,
                                         tentative)
from tnr_air.localize.particle_filter import Estimate, LocalizationMode
from tnr_air.route.errors import RouteError
from tnr_air.route.experiences import ExperienceWriter
from tnr_air.vpr.global_descriptor import pooled_descriptor

log = logging.getLogger(__name__)

PASS_WINDOW_M = 0.3  # a frame decides for a node when the estimate is this close to it


@dataclass(frozen=True)
class LearnEvent:
    what: str  # "added" (a new experience) or "matched" (an existing view matched well)
    node: int
    experience: int  # the id added, or the view matched (0: the taught view)
    score: float
    tentative: Optional[int] = None  # "matched": the frame's id, written to be kept where the flight turns out new


def known_conditions(vehicle, image_rgb: np.ndarray) -> dict:
    """What is known of the light and the season when a frame is learned: the image's contrast, the UTC hour,
    and the simulator's lighting and season where the vehicle is simulated."""
    grey = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    out = {"contrast": round(float(grey.std()), 1), "hour_utc": datetime.datetime.now(datetime.timezone.utc).hour}
    lighting = getattr(getattr(vehicle, "lighting", None), "condition", None)
    season = getattr(getattr(getattr(vehicle, "scenario", None), "scene", None), "season", None)
    if isinstance(lighting, str):
        out["lighting"] = lighting
    if isinstance(season, str):
        out["season"] = season
    return out


class Learner:
    """One flight's learning into its route (see the module's docstring). `open` returns None, with a warning,
    where the route cannot be written (the flight then flies without learning)."""

    def __init__(self, writer: ExperienceWriter, cfg: ExperiencesConfig, route, recognizer, flight: str):
        self.writer = writer
        self.cfg = cfg
        self.flight = flight
        self.route = route
        self.recognizer = recognizer  # its HoS and impostor levels score a frame against the node's views
        self._d = np.asarray(route.distances, float)
        self._decided: set[int] = set()
        self._held: dict[int, tuple] = {}  # node -> a frame seen there while the fix was provisional
        self.added: list[LearnEvent] = []  # of this flight, pending
        self.matched: list[LearnEvent] = []
        self.dropped = 0  # added, then dropped when the fix was lost
        self.scores: list[float] = []  # of every node decided: what judges the flight as a whole (flight_is_new)
        self.tentative: list[int] = []  # ids of the frames that matched well, written pending for the verdict
        self.verdict: tuple[bool, Optional[float]] = (False, None)  # (new as a whole, median score) at the end
        # every write goes through one worker thread, in order: the loop never waits for the disk (an add is one
        # fsync'd transaction, 5-45 ms on a busy machine)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="learn")
        self.failed = 0  # writes that failed (logged); the flight goes on

    @classmethod
    def open(cls, route, recognizer, cfg: ExperiencesConfig, flight: str) -> Optional["Learner"]:
        """For an open RouteMap and the localiser's PlaceRecognizer."""
        try:
            writer = ExperienceWriter.open(route.path, cfg.max_per_node)
        except RouteError as exc:
            log.warning("repeat: not learning on this flight: %s", exc)
            return None
        return cls(writer, cfg, route, recognizer, flight)

    def step(self, est: Estimate, match, features: Features, image_rgb: np.ndarray, lateral_m: Optional[float],
             conditions, matches: Sequence = ()) -> Optional[LearnEvent]:
        """This frame's part in learning; `conditions` is called only when a frame is added or held. `match`: the
        estimate's node against the frame; `matches`: every node the localiser compared, best score first."""
        if est.mode is not LocalizationMode.TRACKING:
            self._held.clear()  # a provisional fix that broke vouches for nothing
            if est.mode is LocalizationMode.LOST and (self.added or self.tentative):
                self._drop("the fix was lost")
            return None
        node = est.node_index
        here = not (match is None or match.dx is None or match.node != node or node in self._decided
                    or abs(est.distance_m - self._d[node]) > PASS_WINDOW_M)
        if not est.confirmed:
            # the frame is held for the node it matched best, next to the estimate's, and of each node the frame
            # that matched it best: the estimate is not yet to be trusted to PASS_WINDOW_M (hovering at the route's
            # start it lies about half a metre ahead, the cloud cut off behind the start, and its node may be the
            # second while the frames are of the first)
            best = matches[0] if matches else match
            if best is not None and best.dx is not None and abs(best.node - node) <= 1 \
                    and best.node not in self._decided \
                    and (best.node not in self._held or best.score > self._held[best.node][0].score):
                # the image copied: a vehicle may reuse its buffers
                self._held[best.node] = (best, features, np.array(image_rgb), lateral_m, conditions())
            return None
        while self._held:  # one decision per frame (the log notes one); this frame's node can wait for the next
            held_node = min(self._held)
            held_match, held_features, held_image, held_lateral, held_conditions = self._held.pop(held_node)
            if held_node not in self._decided:
                event = self._decide(held_node, held_match, held_features, held_image, held_lateral,
                                     lambda c=held_conditions: c)
                if event is not None:
                    return event
        if not here:
            return None
        return self._decide(node, match, features, image_rgb, lateral_m, conditions)

    def _decide(self, node: int, match, features: Features, image_rgb: np.ndarray, lateral_m: Optional[float],
                conditions) -> Optional[LearnEvent]:
        """The frame's decision for `node` (at a confirmed fix): note the view that matched, add it, or neither."""
        score, view = best_view_score(node, features, match, self.recognizer, self.route, self.cfg.novelty_score)
        what = decide(score, self.cfg)
        if what == SKIP:
            return None
        self._decided.add(node)
        self.scores.append(score)
        exp_id = None
        if what != MATCHED or (tentative(what, self.cfg) and may_be_new(self.scores, len(self._d), self.cfg)):
            exp_id = self.writer.reserve_id()
            # a copy of the frame: a vehicle may reuse its buffer before the worker has read it
            self._write(self._add, node, features, np.ascontiguousarray(image_rgb[:, :, ::-1]), exp_id,
                        float(match.dx), float(match.dy), lateral_m, score, conditions())
        if what == MATCHED:
            self._write(self.writer.note_match, view)
            event = LearnEvent("matched", node, view, score, tentative=exp_id)
            self.matched.append(event)
            if exp_id is not None:
                self.tentative.append(exp_id)
            return event
        event = LearnEvent("added", node, exp_id, score)
        self.added.append(event)
        return event

    def _add(self, node, features, image_bgr, exp_id, dx, dy, lateral_m, score, conditions) -> None:
        self.writer.add(node, features, pooled_descriptor(features), image_bgr, dx_px=dx, dy_px=dy,
                        lateral_m=lateral_m, similarity=score, brightness=float(image_bgr.mean()),
                        conditions=conditions, flight=self.flight, pending=True, exp_id=exp_id)

    def _write(self, fn, *args):
        """Run a write in the worker; a failure is logged and counted, and the flight goes on."""
        def run():
            try:
                return fn(*args)
            except Exception:
                self.failed += 1
                log.exception("repeat: learning: a write to the route failed")
                return None

        return self._pool.submit(run)

    def finish(self, keep: bool) -> int:
        """The flight is over: keep its experiences (it reached the end of the route while tracking) or drop them,
        and its tentative views only where the flight as a whole was new; returns how many were kept. Waits for the
        writes still queued and closes the writer."""
        self.verdict = flight_is_new(self.scores, self.cfg)
        new, median = self.verdict
        try:
            if keep and self.tentative and new:
                log.info("repeat: this flight saw the route in a new light (median score %.1f, below %.1f): "
                         "keeping its %d frame(s) that matched well too", median, self.cfg.flight_novelty_score,
                         len(self.tentative))
            drop = () if new else self.tentative
            kept = self._pool.submit(self.writer.finish_flight, self.flight, keep, drop).result()
        finally:
            self._pool.submit(self.writer.close).result()
            self._pool.shutdown(wait=True)
        if self.added:
            log.info("repeat: %s %d new experience(s) of this flight", "kept" if keep else "dropped", len(self.added))
        if not keep:
            self.dropped += len(self.added)
            self.added = []
        self.tentative = []
        return kept

    def _drop(self, why: str) -> None:
        self._write(self.writer.finish_flight, self.flight, False)
        log.info("repeat: %s: dropped the %d experience(s) this flight had learned", why, len(self.added))
        self.dropped += len(self.added)
        self.added, self.tentative, self.scores = [], [], []  # the flight is judged by what it learns from here on
