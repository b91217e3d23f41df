"""OpenCV's SIFT and ORB: the classical baselines (BearNav's family).

ORB's binary descriptors are unpacked to +-1 vectors and L2-normalised, so that the cosine similarity used by
the histogram of shifts is an affine function of the Hamming distance.
"""

from __future__ import annotations

import cv2
import numpy as np

from tnr_air.config import FeaturesConfig
from tnr_air.features.base import Extractor


def _gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


class SiftExtractor(Extractor):
    name = "sift"

    def __init__(self, cfg: FeaturesConfig):
        super().__init__(cfg)
        self.version = f"opencv-{cv2.__version__}"
        self.detector = cv2.SIFT_create(nfeatures=cfg.max_keypoints)

    @property
    def descriptor_dim(self) -> int:
        return 128

    def _extract(self, rgb: np.ndarray):
        kps, desc = self.detector.detectAndCompute(_gray(rgb), None)
        if desc is None or not kps:
            return np.zeros((0, 2)), np.zeros((0, 128)), np.zeros((0,))
        # RootSIFT: Hellinger kernel, so that the dot product of normalised rows compares histograms well
        desc = np.sqrt(desc / np.maximum(desc.sum(1, keepdims=True), 1e-9))
        xy = np.array([k.pt for k in kps], np.float32)
        scores = np.array([k.response for k in kps], np.float32)
        return xy, desc, scores / max(float(scores.max()), 1e-9)


class OrbExtractor(Extractor):
    name = "orb"

    def __init__(self, cfg: FeaturesConfig):
        super().__init__(cfg)
        self.version = f"opencv-{cv2.__version__}"
        self.detector = cv2.ORB_create(nfeatures=cfg.max_keypoints, fastThreshold=10)

    @property
    def descriptor_dim(self) -> int:
        return 256

    def _extract(self, rgb: np.ndarray):
        kps, desc = self.detector.detectAndCompute(_gray(rgb), None)
        if desc is None or not kps:
            return np.zeros((0, 2)), np.zeros((0, 256)), np.zeros((0,))
        bits = np.unpackbits(desc, axis=1).astype(np.float32) * 2.0 - 1.0
        xy = np.array([k.pt for k in kps], np.float32)
        scores = np.array([k.response for k in kps], np.float32)
        return xy, bits, scores / max(float(scores.max()), 1e-9)
