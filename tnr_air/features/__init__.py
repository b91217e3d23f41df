"""Local features: one interface (`Extractor.extract(image) -> Features`), several backends, found by name."""

from __future__ import annotations

from tnr_air.config import EXTRACTORS, FeaturesConfig
from tnr_air.features.base import Extractor, FeatureError, Features, as_rgb_uint8

__all__ = ["EXTRACTORS", "Extractor", "FeatureError", "Features", "as_rgb_uint8", "create_extractor"]


def create_extractor(cfg: FeaturesConfig) -> Extractor:
    """Build the extractor named by `cfg.extractor` (imports its backend lazily)."""
    name = cfg.extractor
    if name == "xfeat":
        from tnr_air.features.xfeat import XFeatExtractor as cls
    elif name == "aliked":
        from tnr_air.features.aliked import AlikedExtractor as cls
    elif name == "d2net":
        from tnr_air.features.d2net import D2NetExtractor as cls
    elif name == "sift":
        from tnr_air.features.classical import SiftExtractor as cls
    elif name == "orb":
        from tnr_air.features.classical import OrbExtractor as cls
    else:
        raise FeatureError(f"unknown extractor {name!r}; choose one of {', '.join(EXTRACTORS)}")
    return cls(cfg)
