"""Stage-1 VLAD: a vocabulary of visual words learned from the route's own descriptors, and one vector per image.

VLAD (Jegou et al., "Aggregating local descriptors into a compact image representation", CVPR 2010): every
local descriptor is assigned to its nearest word, the residuals (descriptor - word) are summed per word, weighted
by the keypoint scores, square-rooted (power normalisation, which tames words that fire on repeated texture),
normalised per word (intra-normalisation) and then as a whole. The vocabulary is spherical k-means (faiss) on a
sample of the route's descriptors, so it describes what this route looks like; it is made once the route is
taught and stored in it, with every node's vector. Compared with the pooled grid descriptor it keeps the true
place among stage 1's candidates far more often across seasons and at night (docs/vpr.md).
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from tnr_air.features.base import Features

MAX_TRAINING_DESCRIPTORS = 100_000  # a sample of the route's descriptors: k-means on more costs time, not accuracy
KMEANS_ITERATIONS = 20


def learn_vocabulary(descriptor_sets: Iterable[np.ndarray], words: int, seed: int = 0) -> np.ndarray:
    """(W, D) float32 unit rows: spherical k-means on up to MAX_TRAINING_DESCRIPTORS of the given descriptors
    (drawn with `seed`, so the same route gives the same vocabulary). Fewer descriptors than words give fewer
    words."""
    import faiss

    sets = [np.asarray(d, np.float32) for d in descriptor_sets]
    sets = [d for d in sets if d.size]
    if not sets:
        raise ValueError("no descriptors to learn a vocabulary from")
    x = np.concatenate(sets)
    rng = np.random.default_rng(seed)
    if len(x) > MAX_TRAINING_DESCRIPTORS:
        x = x[np.sort(rng.choice(len(x), MAX_TRAINING_DESCRIPTORS, replace=False))]
    k = int(min(words, len(x)))
    kmeans = faiss.Kmeans(x.shape[1], k, niter=KMEANS_ITERATIONS, seed=seed, spherical=True, verbose=False,
                          min_points_per_centroid=1, max_points_per_centroid=len(x))
    kmeans.train(np.ascontiguousarray(x))
    centroids = kmeans.centroids.astype(np.float32)
    return centroids / np.maximum(np.linalg.norm(centroids, axis=1, keepdims=True), 1e-12)


def vlad_descriptor(feats: Features, vocabulary: np.ndarray) -> np.ndarray:
    """(W * D,) float32 unit vector (all zeros for an image without keypoints)."""
    w, d = vocabulary.shape
    out = np.zeros((w, d), np.float32)
    if len(feats):
        if feats.dim != d:
            raise ValueError(f"{feats.dim}-D descriptors for a vocabulary of {d}-D words")
        word = np.argmax(feats.descriptors @ vocabulary.T, axis=1)
        np.add.at(out, word, (feats.descriptors - vocabulary[word]) * feats.scores[:, None])
        out = np.sign(out) * np.sqrt(np.abs(out))
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.where(norms > 0, out / np.maximum(norms, 1e-12), 0.0)
    v = out.reshape(-1)
    n = float(np.linalg.norm(v))
    return (v / n).astype(np.float32) if n > 0 else v
