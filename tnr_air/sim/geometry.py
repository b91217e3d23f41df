"""Poses, frames and the pinhole camera of the simulator.

World frame: x north, y east, z down (NED), metres; altitude = -z.
Body frame: x forward, y right, z down (FRD). Yaw 0 = north, positive clockwise seen from above.
R_world_from_body = Rz(yaw) @ Ry(pitch) @ Rx(roll).
Camera frame (OpenCV): x right, y down, z along the optical axis = body x. Image x to the right, image y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tnr_air.config import CameraConfig
from tnr_air.values import Pose, rot_x, rot_y, rot_z, wrap_angle  # noqa: F401 (re-exported for the simulator)

# rows are the camera axes written in body coordinates: cam x = body y (right), cam y = body z (down),
# cam z = body x (forward)
CAM_FROM_BODY = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal pinhole camera (no distortion) at a given resolution."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_config(cfg: CameraConfig) -> "PinholeCamera":
        cx, cy = cfg.principal
        return PinholeCamera(cfg.width, cfg.height, cfg.focal_x, cfg.focal_y, cx, cy)

    @staticmethod
    def from_fov(width: int, height: int, hfov_deg: float) -> "PinholeCamera":
        return PinholeCamera.from_config(CameraConfig(width=width, height=height, hfov_deg=hfov_deg))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_rad(self) -> float:
        return 2 * math.atan(self.width / 2 / self.fx)

    @property
    def vfov_rad(self) -> float:
        return 2 * math.atan(self.height / 2 / self.fy)

    def scaled(self, width: int, height: int) -> "PinholeCamera":
        """The same camera resampled to another resolution (pixel-centre convention kept)."""
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(width, height, self.fx * sx, self.fy * sy,
                             (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


def cam_from_world(pose: Pose) -> np.ndarray:
    """Rotation taking world vectors into the camera frame."""
    return CAM_FROM_BODY @ pose.world_from_body().T


def to_camera(points_world: np.ndarray, pose: Pose) -> np.ndarray:
    """(N, 3) world points -> (N, 3) camera-frame points (z = depth along the optical axis)."""
    return (np.asarray(points_world, float) - pose.position) @ cam_from_world(pose).T


def project(points_world: np.ndarray, pose: Pose, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and depths (N,) of world points; points with depth <= 0 get NaN pixels."""
    pc = to_camera(np.atleast_2d(points_world), pose)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.fx * pc[:, 0] / z + camera.cx
        v = camera.fy * pc[:, 1] / z + camera.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z
