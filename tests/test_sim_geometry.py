"""Camera conventions and projection of the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.config import CameraConfig
from tnr_air.sim.geometry import PinholeCamera, project
from tnr_air.values import Pose


@pytest.fixture()
def camera() -> PinholeCamera:
    return PinholeCamera.from_config(CameraConfig(width=336, height=336, hfov_deg=82.6))


def test_intrinsics_follow_camera_config(camera):
    cfg = CameraConfig(width=336, height=336, hfov_deg=82.6)
    assert camera.fx == pytest.approx(cfg.focal_x)
    assert (camera.cx, camera.cy) == pytest.approx(cfg.principal)
    assert math.degrees(camera.hfov_rad) == pytest.approx(82.6)


def test_point_ahead_projects_to_principal_point(camera):
    uv, z = project(np.array([[10.0, 0.0, -1.5]]), Pose(0, 0, -1.5), camera)
    assert uv[0] == pytest.approx([camera.cx, camera.cy])
    assert z[0] == pytest.approx(10.0)


@pytest.mark.parametrize("angle_deg", [2.0, 5.0, 15.0, -10.0])
def test_pure_rotation_moves_far_point_by_f_tan(camera, angle_deg):
    far = np.array([[1e5, 0.0, -1.5]])
    uv0, _ = project(far, Pose(0, 0, -1.5, 0.0), camera)
    uv1, _ = project(far, Pose(0, 0, -1.5, math.radians(angle_deg)), camera)
    dx = uv1[0, 0] - uv0[0, 0]
    # yaw to the right (positive) moves far content to the left
    assert dx == pytest.approx(-camera.fx * math.tan(math.radians(angle_deg)), abs=1e-6)
    assert uv1[0, 1] == pytest.approx(uv0[0, 1])


def test_lateral_move_shifts_near_points_more_than_far(camera):
    pts = np.array([[3.0, 0.0, -1.5], [30.0, 0.0, -1.5], [1e5, 0.0, -1.5]])
    uv0, _ = project(pts, Pose(0, 0, -1.5), camera)
    uv1, _ = project(pts, Pose(0, 0, -1.5).moved(right_m=0.3), camera)
    dx = uv1[:, 0] - uv0[:, 0]
    assert dx[0] == pytest.approx(-camera.fx * 0.3 / 3.0)
    assert dx[1] == pytest.approx(-camera.fx * 0.3 / 30.0)
    assert abs(dx[2]) < 1e-3
    assert abs(dx[0]) > abs(dx[1]) > abs(dx[2])


def test_climb_moves_points_down_and_behind_gets_nan(camera):
    pts = np.array([[10.0, 0.0, -1.5], [-5.0, 0.0, -1.5]])
    uv0, _ = project(pts, Pose(0, 0, -1.5), camera)
    uv1, z = project(pts, Pose(0, 0, -2.5), camera)  # 1 m higher
    assert uv1[0, 1] > uv0[0, 1]  # image y points down: the world drops in the image
    assert np.isnan(uv1[1]).all() and z[1] < 0


def test_pose_moved_uses_heading():
    p = Pose(1.0, 2.0, -1.0, math.radians(90)).moved(forward_m=2.0, right_m=1.0, yaw_rad=math.radians(-30))
    assert (p.x_m, p.y_m) == pytest.approx((0.0, 4.0))  # facing east: forward = east, right = south
    assert math.degrees(p.yaw_rad) == pytest.approx(60.0)


def test_scaled_camera_keeps_field_of_view(camera):
    big = camera.scaled(960, 960)
    assert big.hfov_rad == pytest.approx(camera.hfov_rad)
    assert big.cx == pytest.approx(479.5)
