"""Impostor levels for a route file: made at the end of teaching, by `tnr-air route upgrade`, or when repeat opens
a route that lacks them (schema 1, an interrupted or resumed teach).

A node's impostor level is its mean histogram-of-shifts similarity to a fixed sample of the route's other images
(tnr_air.vpr.recognizer.PlaceRecognizer.impostor_level). Repeat divides every similarity by it, so 1 means "as
unrelated images score"; the particle filter's confidence rests on that scale. The levels depend on the matching
settings, which are stored with them: a repeat configured otherwise makes its own.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Optional

import numpy as np

from tnr_air.config import Config
from tnr_air.route.store import RouteMap, write_impostor_levels

log = logging.getLogger(__name__)


def impostor_settings(cfg: Config, extractor: str) -> dict:
    """What the levels depend on besides the route: the sampling and the matching (JSON-able, compared as is)."""
    return {"samples": cfg.vpr.impostor_samples, "gap": cfg.vpr.impostor_gap,
            "hos": dataclasses.asdict(cfg.hos.for_extractor(extractor))}


def make_impostor_levels(route: RouteMap, cfg: Config, progress=None) -> np.ndarray:
    """(N,) the levels of an open route with `cfg`'s settings (one batched comparison per node)."""
    from tnr_air.vpr.recognizer import PlaceRecognizer

    recognizer = PlaceRecognizer(route, cfg.vpr, cfg.hos.for_extractor(route.metadata.extractor))
    return recognizer.impostor_levels(progress)


def ensure_impostor_levels(path: str | os.PathLike, cfg: Config, progress=None) -> Optional[str]:
    """Make and store the route's levels if it lacks them (or holds ones made with other settings). Returns what
    was done, in words, or None when the route was up to date. The route is changed in one transaction only."""
    path = Path(path)
    with RouteMap.open(path) as route:
        settings = impostor_settings(cfg, route.metadata.extractor)
        if len(route) < 2 or route.impostor_levels(settings) is not None:
            return None
        before = route.version
        stale = route.info.get("impostor") is not None
        levels = make_impostor_levels(route, cfg, progress)
    write_impostor_levels(path, levels, settings)
    why = "made with other matching settings" if stale else "missing"
    done = (f"{path}: impostor levels {why}: made for {len(levels)} nodes and stored"
            + (f" (route schema {before} upgraded to 2)" if before < 2 else ""))
    log.info(done)
    return done


def levels_for_repeat(route: RouteMap, cfg: Config) -> Optional[np.ndarray]:
    """The route's stored levels if they fit `cfg`; None (with a warning) when the recogniser must make them."""
    levels = route.impostor_levels(impostor_settings(cfg, route.metadata.extractor))
    if levels is None:
        log.warning("%s: no impostor levels for these settings; making them now for %d nodes (store them with "
                    "`tnr-air route upgrade %s`)", route.path, len(route), route.path)
    return levels

