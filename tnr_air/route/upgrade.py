"""The route index: what is made from the whole route once it is taught, and stored in it (schema 2), and the
upgrade of older routes to the current schema (3: learned experiences, tnr_air/route/experiences.py).

- Each node's impostor level: its mean histogram-of-shifts similarity to a fixed sample of the route's other
  images (tnr_air.vpr.recognizer.PlaceRecognizer.impostor_level). Repeat divides every similarity by it, so 1
  means "as unrelated images score"; the particle filter's confidence rests on that scale.
- The VLAD vocabulary, learned from the route's descriptors, and each node's VLAD vector (stage 1).

It is made at the end of teaching, by `tnr-air route upgrade`, or when `tnr-air repeat` opens a route without it
(schema 1, an interrupted or resumed teach). Both parts depend on settings (matching, sampling, vocabulary size),
which are stored with them: a repeat configured otherwise makes its own in memory.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Optional

import numpy as np

from tnr_air.config import Config
from tnr_air.route.metadata import SCHEMA_VERSION
from tnr_air.route.store import RouteMap, write_route_index

log = logging.getLogger(__name__)
VLAD_SEED = 0  # the vocabulary's k-means seed: the same route gives the same vocabulary


def impostor_settings(cfg: Config, extractor: str) -> dict:
    """What the levels depend on besides the route: the sampling and the matching (JSON-able, compared as is)."""
    return {"samples": cfg.vpr.impostor_samples, "gap": cfg.vpr.impostor_gap,
            "hos": dataclasses.asdict(cfg.hos.for_extractor(extractor))}


def vlad_settings(cfg: Config) -> dict:
    return {"words": cfg.vpr.vlad_words, "seed": VLAD_SEED}


def _recognizer(route: RouteMap, cfg: Config):
    from tnr_air.vpr.recognizer import PlaceRecognizer

    return PlaceRecognizer(route, cfg.vpr, cfg.hos.for_extractor(route.metadata.extractor))


def ensure_route_index(path: str | os.PathLike, cfg: Config, progress=None) -> Optional[str]:
    """Make and store whatever part of the route index the route lacks (or holds made with other settings).
    Returns what was done, in words, or None when the route was up to date. The route changes in one
    transaction only; the VLAD part is made only when `cfg` uses VLAD."""
    path = Path(path)
    with RouteMap.open(path) as route:
        if len(route) < 2:
            return None
        imp_settings = impostor_settings(cfg, route.metadata.extractor)
        want_vlad = cfg.vpr.global_descriptor == "vlad"
        need_levels = route.impostor_levels(imp_settings) is None
        need_vlad = want_vlad and route.vlad(vlad_settings(cfg)) is None
        before = route.version
        if need_levels or need_vlad:
            recognizer = _recognizer(route, cfg)
            impostor = (recognizer.impostor_levels(progress), imp_settings) if need_levels else None
            vlad = (*recognizer.vlad(), vlad_settings(cfg)) if need_vlad else None
    if not (need_levels or need_vlad):
        if before >= SCHEMA_VERSION:
            return None
        write_route_index(path)  # the schema alone
        done = f"{path}: route schema {before} upgraded to {SCHEMA_VERSION} (nothing recorded changed)"
        log.info(done)
        return done
    write_route_index(path, impostor=impostor, vlad=vlad)
    made = [what for what, done in (("impostor levels", need_levels), ("VLAD vocabulary and vectors", need_vlad))
            if done]
    done = (f"{path}: made and stored the {' and the '.join(made)} for {len(recognizer.db)} nodes"
            + (f" (route schema {before} upgraded to {SCHEMA_VERSION})" if before < SCHEMA_VERSION else ""))
    log.info(done)
    return done


def index_for_repeat(route: RouteMap, cfg: Config) -> tuple[Optional[np.ndarray], Optional[tuple]]:
    """The route's stored (impostor levels, VLAD) where they fit `cfg`; a None part (with a warning) is made by
    the recogniser."""
    levels = route.impostor_levels(impostor_settings(cfg, route.metadata.extractor))
    vlad = route.vlad(vlad_settings(cfg)) if cfg.vpr.global_descriptor == "vlad" else None
    missing = [what for what, part, wanted in (("impostor levels", levels, True),
                                                ("VLAD vocabulary", vlad, cfg.vpr.global_descriptor == "vlad"))
               if wanted and part is None]
    if missing:
        log.warning("%s: no %s for these settings; making them now for %d nodes (store them with "
                    "`tnr-air route upgrade %s`)", route.path, " or ".join(missing), len(route), route.path)
    return levels, vlad
