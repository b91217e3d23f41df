"""Stage-1 index over global descriptors: exact search for small routes, HNSW (faiss) for big ones.

Exact search is one matrix-vector product (100,000 x 512 floats is ~0.2 GB/s of memory traffic, ~20 ms);
beyond `exact_search_max` nodes an HNSW graph answers in well under a millisecond at a small recall cost.
"""

from __future__ import annotations

import numpy as np


class GlobalIndex:
    def __init__(self, descriptors: np.ndarray, exact_search_max: int = 20000):
        descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
        if descriptors.ndim != 2:
            raise ValueError(f"global descriptors must be (N, G), got shape {descriptors.shape}")
        self.descriptors = descriptors
        self._hnsw = None
        if len(descriptors) > exact_search_max:
            import faiss

            index = faiss.IndexHNSWFlat(descriptors.shape[1], 32, faiss.METRIC_INNER_PRODUCT)
            index.hnsw.efConstruction = 80
            index.add(descriptors)
            index.hnsw.efSearch = 128
            self._hnsw = index

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])

    @property
    def approximate(self) -> bool:
        return self._hnsw is not None

    def search(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices (k,) and cosine similarities (k,) of the k best nodes, best first."""
        n = len(self)
        k = min(k, n)
        if k <= 0:
            return np.zeros(0, int), np.zeros(0, np.float32)
        q = np.ascontiguousarray(query, np.float32).reshape(1, -1)
        if self._hnsw is not None:
            sims, idx = self._hnsw.search(q, k)
            keep = idx[0] >= 0
            return idx[0][keep].astype(int), sims[0][keep]
        sims = self.descriptors @ q[0]
        if k < n:
            part = np.argpartition(-sims, k - 1)[:k]
        else:
            part = np.arange(n)
        order = part[np.argsort(-sims[part], kind="stable")]
        return order, sims[order]
