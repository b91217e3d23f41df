"""Stage-1 global descriptors: one vector per image, compared by cosine similarity.

`pooled`: the image is cut into a grid of cells (4 x 2 by default); in each cell the local descriptors are summed,
weighted by their keypoint scores, and L2-normalised; the cells are concatenated and normalised again. It keeps
the coarse layout of the scene (what is left, right, up, down) and needs no training, so it works with every
extractor, learned or classical. It is cheap: one pass over the keypoints.
"""

from __future__ import annotations

import numpy as np

from tnr_air.features.base import Features

GRID = (4, 2)  # cells across, cells down


def global_dim(local_dim: int, grid: tuple[int, int] = GRID) -> int:
    return local_dim * grid[0] * grid[1]


def pooled_descriptor(feats: Features, grid: tuple[int, int] = GRID) -> np.ndarray:
    """(G,) float32 unit vector, G = D * cells; all zeros for an image without keypoints."""
    gx, gy = grid
    d = feats.dim
    out = np.zeros((gy * gx, d), np.float32)
    if len(feats):
        w, h = feats.image_size
        cx = np.clip((feats.keypoints[:, 0] / w * gx).astype(int), 0, gx - 1)
        cy = np.clip((feats.keypoints[:, 1] / h * gy).astype(int), 0, gy - 1)
        np.add.at(out, cy * gx + cx, feats.descriptors * feats.scores[:, None])
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.where(norms > 0, out / np.maximum(norms, 1e-12), 0)
    g = out.reshape(-1)
    n = np.linalg.norm(g)
    return (g / n).astype(np.float32) if n > 0 else g.astype(np.float32)
