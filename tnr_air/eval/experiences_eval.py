"""`tnr-air eval experiences`: a route that learns, on real image sessions of the same places in time order.

The sessions are index-aligned (same file name = same place); each holds `displacements.txt` relative to the
first (line k = 'dx dy' of place k: a feature at x in the first session's image is near x + dx in this one's),
so the truth between any two sessions is dx(i -> j) = dx_j - dx_i. The first session is taught. Each later one
is first evaluated against the route as it stands, then learned, and beside it the same session is evaluated on
the taught-only route:

- shift: for each place, the shift of its image against its own node (the best of the node's views, composed
  to the taught view, as the repeat steers by it) against the truth relative to the taught session;
- place recognition (with at least `MIN_PLACES_FOR_RECALL` places): is the two-stage recogniser's best node
  the image's own place;
- learning, by the rule the repeat learns by (tnr_air/localize/experiences.py, the config's `experiences:`
  thresholds): at its own place (where a repeat has its confirmed fix), a view that matches the node's views
  weakly is added with the composed shift the system estimated (never the truth), at most `max_per_node`
  learned views per node; otherwise the view that matched is noted. A session whose places' median score is
  below `flight_novelty_score` is new as a whole, and every place it decided is learned (as a repeat's flight).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from tnr_air.config import Config, replace
from tnr_air.eval.datasets import DatasetError, list_images, read_rgb, read_shift_pairs
from tnr_air.eval.shift_eval import Progress, _config_for, no_progress
from tnr_air.features import create_extractor
from tnr_air.localize.experiences import ExperienceBook
from tnr_air.vpr.recognizer import FeatureList, PlaceRecognizer

MIN_PLACES_FOR_RECALL = 10  # fewer places measure shifts, not place recognition
EXPERIENCES_COLUMNS = [("session", "session", None), ("learn", "learns", None), ("n_places", "places", None),
                       ("dx_within_20", "dx<=20px", ".1%"), ("dx_within_35", "dx<=35px", ".1%"),
                       ("dx_median_err", "dx med err px", ".1f"), ("dx_max_err", "dx max err px", ".1f"),
                       ("recall_at_1", "recall@1", ".1%"), ("matched_learned", "matched learned", ".1%"),
                       ("experiences", "views learned before", None), ("added", "added", None),
                       ("median_score", "median score", ".1f")]


@dataclass
class SessionResult:
    """One session on one route: per place the |dx error| (inf: no shift), the view matched, the best node."""

    session: str
    learn: bool
    dx_err: np.ndarray
    experience: list[int] = field(default_factory=list)
    best_node: list[int] = field(default_factory=list)
    experiences: int = 0  # learned views in the route when the session was evaluated
    added: int = 0  # learned from this session (after its evaluation)
    median_score: Optional[float] = None  # its places' median best score, which judges the session as a whole


def read_sessions(dirs: Sequence[Path]) -> tuple[list[list[Path]], np.ndarray]:
    """Every session's images (index-aligned) and the (sessions, places) dx truth relative to the first session."""
    if len(dirs) < 2:
        raise DatasetError(f"--sessions needs at least 2 session directories (the first is taught), got {len(dirs)}")
    images = [list_images(Path(d)) for d in dirs]
    names = [p.name for p in images[0]]
    for d, imgs in zip(dirs[1:], images[1:]):
        if [p.name for p in imgs] != names:
            raise DatasetError(f"{d}: {len(imgs)} images, not the {len(names)} of {dirs[0]} by the same names "
                               "(sessions are index-aligned: same file name = same place)")
    truth = np.zeros((len(dirs), len(names)))
    first_gt = Path(dirs[0]) / "displacements.txt"
    for s, d in enumerate(dirs):
        if s == 0 and not first_gt.is_file():
            continue  # the reference session: all zero
        truth[s] = [p.dx for p in read_shift_pairs(dirs[0], d)]
    return images, truth


def evaluate_experiences(cfg: Config, session_dirs: Sequence[Path], progress: Progress = no_progress,
                         results: Optional[list] = None, max_per_node: Optional[int] = None,
                         book: Optional[ExperienceBook] = None) -> list[dict]:
    """Rows per later session, learning and taught-only, then one 'all' row of each (see EXPERIENCES_COLUMNS).
    `results`, when given, receives the SessionResults (for plots); `book` (tests): the learning rule's state."""
    session_dirs = [Path(d) for d in session_dirs]
    images, truth = read_sessions(session_dirs)
    c = _config_for(cfg, cfg.features.extractor)
    extractor = create_extractor(c.features)
    n_sessions, n_places = truth.shape
    feats = [[extractor.extract(read_rgb(p)) for p in imgs]
             for imgs in progress(images, "sessions (features)", n_sessions)]
    taught = PlaceRecognizer(FeatureList(feats[0]), c.vpr, c.hos)
    levels = taught.impostor_levels()
    vlad = taught.vlad() if c.vpr.global_descriptor == "vlad" else None
    if book is None:
        xcfg = cfg.experiences if max_per_node is None else replace(cfg.experiences, max_per_node=max_per_node)
        book = ExperienceBook(xcfg)
    done: list[SessionResult] = []
    for s in progress(range(1, n_sessions), "sessions", n_sessions - 1):
        name = session_dirs[s].name
        target = truth[s] - truth[0]
        for learn in (True, False):
            rec = PlaceRecognizer(FeatureList(feats[0]), c.vpr, c.hos, impostor_levels=levels, vlad=vlad,
                                  experiences=book.views if learn else None)
            err = np.full(n_places, np.inf)
            r = SessionResult(name, learn, err, experiences=len(book.views) if learn else 0)
            own = []
            for i, q in enumerate(feats[s]):
                ranked = [m for m in rec.recognize(q) if m.similarity > 0]
                r.best_node.append(ranked[0].node if ranked else -1)
                m = rec.recognize(q, [i], steer_node=i)[0]  # against its own place, as the repeat at its fix
                own.append(m)
                r.experience.append(m.experience)
                if m.dx is not None:
                    err[i] = abs(m.dx - target[i])
            if learn:  # after the evaluation: what this session teaches the next ones (as one flight)
                r.added = book.learn_session([(i, q, m) for i, (q, m) in enumerate(zip(feats[s], own))], rec, when=s)
                r.median_score = book.last_median
            done.append(r)
    if results is not None:
        results.extend(done)
    rows = [_row(r.session, r.learn, [r]) for r in done]
    for learn in (True, False):
        rows.append(_row("all", learn, [r for r in done if r.learn == learn]))
    return rows


def _row(session: str, learn: bool, runs: list[SessionResult]) -> dict:
    err = np.concatenate([r.dx_err for r in runs])
    best = np.concatenate([r.best_node for r in runs])
    places = np.concatenate([np.arange(len(r.dx_err)) for r in runs])
    n_places = len(runs[0].dx_err)
    views = np.concatenate([r.experience for r in runs])
    return {"session": session, "learn": learn, "n_places": n_places, "n_images": int(err.size),
            "dx_within_20": float(np.mean(err <= 20)), "dx_within_35": float(np.mean(err <= 35)),
            "dx_median_err": float(np.median(err)), "dx_max_err": float(err.max()),
            "recall_at_1": float(np.mean(best == places)) if n_places >= MIN_PLACES_FOR_RECALL else None,
            "matched_learned": float(np.mean(views > 0)) if learn else None,
            "experiences": sum(r.experiences for r in runs) if len(runs) == 1 else None,
            "added": sum(r.added for r in runs) if learn else None,
            "median_score": runs[0].median_score if learn and len(runs) == 1 else None}
