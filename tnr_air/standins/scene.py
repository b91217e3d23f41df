"""A stand-in camera for the peers: a seeded textured panorama seen through a pinhole of the given field of
view, panned by yaw and shifted by altitude, so that turning and climbing move the image the way a real
camera's would. `frame_source(pose) -> RGB uint8 (H, W, 3)` is the interface; the simulator's renderer fits it.
"""

from __future__ import annotations

import math

import numpy as np

from tnr_air.values import Pose


class PanoramaScene:
    def __init__(self, width: int = 320, height: int = 240, hfov_deg: float = 82.6, seed: int = 0,
                 px_per_m_vertical: float = 40.0):
        self.width = width
        self.height = height
        self.px_per_m_vertical = px_per_m_vertical
        self.pano_w = int(round(width * 360.0 / hfov_deg))
        self.pano_h = height * 3
        rng = np.random.default_rng(seed)
        # blocky texture at a few scales: corners and blobs that feature extractors can track
        pano = np.zeros((self.pano_h, self.pano_w, 3), np.float32)
        for cell in (48, 16, 6):
            gh, gw = -(-self.pano_h // cell), -(-self.pano_w // cell)
            blocks = rng.random((gh, gw, 3), dtype=np.float32)
            pano += np.kron(blocks, np.ones((cell, cell, 1), np.float32))[: self.pano_h, : self.pano_w]
        self.panorama = (pano / 3 * 255).astype(np.uint8)

    def __call__(self, pose: Pose) -> np.ndarray:
        col0 = int(round(pose.yaw_rad / (2 * math.pi) * self.pano_w)) - self.width // 2
        cols = (np.arange(self.width) + col0) % self.pano_w
        # climbing moves the scene down in the image
        row0 = self.height + int(round(-pose.altitude_m * self.px_per_m_vertical)) % self.height
        return np.ascontiguousarray(self.panorama[row0: row0 + self.height][:, cols])
