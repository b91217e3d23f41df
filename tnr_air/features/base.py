"""The local-feature interface every extractor implements.

An image goes in (any size, RGB or grayscale, uint8); keypoints come out in pixel coordinates of that input
image, with L2-normalised float32 descriptors and one score per keypoint. Each backend sees the image resized
to the configured working resolution and only implements `_extract` on that.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from tnr_air.config import FeaturesConfig


class FeatureError(RuntimeError):
    """An extractor cannot be built (missing weights, bad variant) or got an unusable image."""


@dataclass
class Features:
    """Local features of one image.

    keypoints:   (N, 2) float32, (x, y) in pixels of the input image
    descriptors: (N, D) float32, L2-normalised rows
    scores:      (N,) float32, >= 0, higher is better
    image_size:  (width, height) of the input image
    scale:       (sx, sy) input pixels per working-resolution pixel
    """

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    image_size: tuple[int, int]
    scale: tuple[float, float] = (1.0, 1.0)
    extras: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @property
    def dim(self) -> int:
        return int(self.descriptors.shape[1])

    @classmethod
    def empty(cls, dim: int, image_size: tuple[int, int], scale=(1.0, 1.0)) -> "Features":
        return cls(np.zeros((0, 2), np.float32), np.zeros((0, dim), np.float32), np.zeros((0,), np.float32),
                   image_size, scale)


def as_rgb_uint8(image: np.ndarray) -> np.ndarray:
    """Validate an image and return it as a contiguous (H, W, 3) uint8 RGB array."""
    if not isinstance(image, np.ndarray):
        raise FeatureError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise FeatureError(f"image must be uint8, got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = np.repeat(image, 3, axis=2)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]
    if image.ndim != 3 or image.shape[2] != 3:
        raise FeatureError(f"image must be HxW, HxWx1, HxWx3 or HxWx4, got shape {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise FeatureError(f"image is empty: shape {image.shape}")
    return np.ascontiguousarray(image)


def select_device(name: str) -> str:
    if name == "cpu":
        return "cpu"
    import torch

    if name == "cuda":
        if not torch.cuda.is_available():
            raise FeatureError("features.device is 'cuda' but no CUDA device is available")
        return "cuda"
    return "cuda" if torch.cuda.is_available() else "cpu"


def _down32(pixels: float) -> int:
    """Rounded down to a multiple of 32, at least 32."""
    return max(32, int(pixels) // 32 * 32)


class Extractor:
    """Base class: resize to the working resolution, call `_extract`, map keypoints back, cap and normalise."""

    name = "base"
    version = "0"

    def __init__(self, cfg: FeaturesConfig):
        self.cfg = cfg

    # -- to implement ------------------------------------------------------------------------------------------
    def _extract(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return keypoints (N, 2) in pixels of `rgb`, descriptors (N, D), scores (N,)."""
        raise NotImplementedError

    @property
    def descriptor_dim(self) -> int:
        raise NotImplementedError

    def weights_hash(self) -> str:
        """A short hash of the weights, stored in route maps so a route is repeated with the same network."""
        return "none"

    # -- shared ------------------------------------------------------------------------------------------------
    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """The size the backend sees. With `keep_aspect`, the input's aspect ratio at the pixel budget
        `working_pixels`, rounded to multiples of 32 (the learned networks' stride): every camera
        costs about the same, and a wide image keeps its horizontal resolution, which the yaw control lives on.
        Never larger than the input: a small camera (160 x 120) keeps its own pixels, rounded down to multiples
        of 32, instead of being magnified several times (which adds no detail, only cost and blur)."""
        cfg = self.cfg
        if not cfg.keep_aspect:
            ww, wh = cfg.working_width, cfg.working_height
            return (ww if ww <= width else _down32(width)), (wh if wh <= height else _down32(height))
        budget = cfg.working_pixels
        aspect = width / height
        ww = max(32, int(round((budget * aspect) ** 0.5 / 32)) * 32)
        wh = max(32, int(round((budget / aspect) ** 0.5 / 32)) * 32)
        shrink = min(1.0, width / ww, height / wh)
        if shrink < 1.0:
            ww, wh = _down32(ww * shrink), _down32(wh * shrink)
        return ww, wh

    def extract(self, image: np.ndarray) -> Features:
        rgb = as_rgb_uint8(image)
        h, w = rgb.shape[:2]
        ww, wh = self.working_size(w, h)
        sx, sy = w / ww, h / wh
        work = rgb if (ww, wh) == (w, h) else cv2.resize(
            rgb, (ww, wh), interpolation=cv2.INTER_AREA if ww < w else cv2.INTER_LINEAR)
        kp, desc, scores = self._extract(work)
        return self._finish(kp, desc, scores, (w, h), (sx, sy))

    def _finish(self, kp, desc, scores, image_size, scale) -> Features:
        kp = np.asarray(kp, np.float32).reshape(-1, 2)
        desc = np.asarray(desc, np.float32).reshape(kp.shape[0], -1) if kp.shape[0] else \
            np.zeros((0, self.descriptor_dim), np.float32)
        scores = np.asarray(scores, np.float32).reshape(-1)
        ok = np.isfinite(kp).all(1) & np.isfinite(desc).all(1) & np.isfinite(scores)
        norms = np.linalg.norm(desc, axis=1)
        ok &= norms > 1e-8
        kp, desc, scores, norms = kp[ok], desc[ok], scores[ok], norms[ok]
        if kp.shape[0] > self.cfg.max_keypoints:
            keep = np.argsort(-scores, kind="stable")[: self.cfg.max_keypoints]
            kp, desc, scores, norms = kp[keep], desc[keep], scores[keep], norms[keep]
        desc = desc / norms[:, None]
        sx, sy = scale
        # pixel centres: working pixel i covers input pixels [i*s, (i+1)*s)
        kp = np.stack([(kp[:, 0] + 0.5) * sx - 0.5, (kp[:, 1] + 0.5) * sy - 0.5], axis=1).astype(np.float32)
        return Features(kp, desc.astype(np.float32), np.maximum(scores, 0).astype(np.float32), image_size, scale)
