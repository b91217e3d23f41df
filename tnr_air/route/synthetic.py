"""Synthetic routes (textured images, random unit descriptors) for tests, benchmarks and demos."""

from __future__ import annotations

import math
import os
from typing import Optional

import cv2
import numpy as np

from tnr_air.config import RouteStorageConfig
from tnr_air.features.base import Features
from tnr_air.route.metadata import CameraIntrinsics, RouteMetadata, utc_now
from tnr_air.route.store import NodeShift, RouteWriter
from tnr_air.values import Pose, VelocityCommand


def synthetic_metadata(extractor: str = "xfeat", weights_hash: str = "0123456789abcdef", descriptor_dim: int = 64,
                       working_size: tuple[int, int] = (336, 336)) -> RouteMetadata:
    return RouteMetadata(platform="sim", platform_kind="uav",
                         camera=CameraIntrinsics(960, 720, 550.0, 550.0, 479.5, 359.5),
                         working_width=working_size[0], working_height=working_size[1], extractor=extractor,
                         extractor_version="test", weights_hash=weights_hash, descriptor_dim=descriptor_dim,
                         created_utc=utc_now())


def synthetic_image(rng: np.random.Generator, width: int = 336, height: int = 336) -> np.ndarray:
    """Smooth colour texture (blurred noise at two scales), roughly as compressible as a real scene."""
    coarse = cv2.resize(rng.integers(0, 256, (height // 16 + 1, width // 16 + 1, 3), dtype=np.uint8),
                        (width, height), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), (0, 0), 1.5)
    return cv2.addWeighted(coarse, 0.7, fine, 0.3, 0)


def synthetic_features(rng: np.random.Generator, count: int = 1024, dim: int = 64,
                       image_size: tuple[int, int] = (960, 720)) -> Features:
    kp = (rng.random((count, 2)) * np.array(image_size, np.float32)).astype(np.float32)
    desc = rng.standard_normal((count, dim)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    scores = rng.random(count).astype(np.float32)
    return Features(kp, desc, scores, image_size, (image_size[0] / 336, image_size[1] / 336))


def write_synthetic_route(path: str | os.PathLike, nodes: int = 10, seed: int = 0, keypoints: int = 256,
                          global_dim: int = 64, spacing_m: float = 1.0, metadata: Optional[RouteMetadata] = None,
                          storage: Optional[RouteStorageConfig] = None, close: bool = True) -> RouteWriter:
    """A route along a gentle arc with one command between nodes; returns the (closed) writer."""
    rng = np.random.default_rng(seed)
    metadata = metadata or synthetic_metadata()
    writer = RouteWriter.create(path, metadata, storage)
    for i in range(nodes):
        yaw = 0.05 * i
        d = i * spacing_m
        pose = Pose(10 * math.sin(yaw), 10 * (1 - math.cos(yaw)), -1.5, yaw)
        cmd = VelocityCommand(1.0, 0.0, 0.0, 0.05)
        writer.add_command(i * 1.0 - 0.5, d - 0.5 * spacing_m, cmd)
        shift = NodeShift(float(rng.normal(0, 5)), float(rng.normal(0, 2)), 0.8) if i else None
        writer.add_node(distance_m=d, time_s=i * 1.0, pose=pose, command=cmd,
                        image=synthetic_image(rng, metadata.working_width, metadata.working_height),
                        features=synthetic_features(rng, keypoints, metadata.descriptor_dim),
                        global_descriptor=rng.standard_normal(global_dim).astype(np.float32),
                        shift_from_previous=shift)
    if close:
        writer.close()
    return writer
