"""Rendered images: real depth, correct rotation, lighting conditions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from tnr_air.sim.geometry import PinholeCamera
from tnr_air.sim.lighting import Lighting
from tnr_air.sim.render import Renderer
from tnr_air.sim.scenes import SceneConfig, build_world, straight_path
from tnr_air.sim.seasons import Season
from tnr_air.sim.textures import Texture, fractal_noise
from tnr_air.sim.world import World, wall
from tnr_air.values import Pose

CAM = PinholeCamera.from_fov(336, 336, 82.6)


@pytest.fixture(scope="module")
def outdoor() -> Renderer:
    return Renderer(build_world(SceneConfig(kind="outdoor", seed=4), straight_path(40.0)), CAM)


def shift_px(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Image shift of b relative to a (b = a moved by (dx, dy)), by phase correlation."""
    ga = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gb = cv2.cvtColor(b, cv2.COLOR_RGB2GRAY).astype(np.float32)
    win = cv2.createHanningWindow(ga.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(ga, gb, win)
    return dx, dy


def noise_texture(seed: int) -> Texture:
    rng = np.random.default_rng(seed)
    n = fractal_noise(rng, 256, 256, octaves=7, base_cells=8, persistence=0.7)
    return Texture.from_image((np.repeat(n[..., None], 3, axis=2) * 255).astype(np.uint8))


def test_pure_rotation_shifts_image_by_f_tan(outdoor):
    pose = Pose(10.0, 0.0, -1.5, 0.0)
    angle = math.radians(4.0)
    a = outdoor.render(pose, Lighting(noise_std=0.0))
    b = outdoor.render(pose.moved(yaw_rad=angle), Lighting(noise_std=0.0))
    c = int(CAM.cx)
    band = (slice(int(CAM.cy) - 60, int(CAM.cy) + 20), slice(c - 50, c + 50))
    dx, dy = shift_px(a[band], b[band])
    assert dx == pytest.approx(-CAM.fx * math.tan(angle), abs=1.0)
    assert abs(dy) < 1.0


def test_lateral_move_near_content_shifts_more_than_far():
    near = wall((4.0, -2.5), (4.0, -0.5), -2.5, -0.5, noise_texture(1))  # 4 m ahead, left of the axis
    far = wall((40.0, 4.0), (40.0, 20.0), -11.5, 8.5, noise_texture(2))  # 40 m ahead, right of the axis
    r = Renderer(World("two walls", [near, far]), CAM)
    pose = Pose(0.0, 0.0, -1.5, 0.0)
    a = r.render(pose, Lighting(noise_std=0.0))
    b = r.render(pose.moved(right_m=0.3), Lighting(noise_std=0.0))
    cy, cx = int(CAM.cy), int(CAM.cx)
    near_crop = (slice(cy - 35, cy + 35), slice(cx - 105, cx - 40))
    far_crop = (slice(cy - 35, cy + 35), slice(cx + 30, cx + 90))
    dx_near, _ = shift_px(a[near_crop], b[near_crop])
    dx_far, _ = shift_px(a[far_crop], b[far_crop])
    assert dx_near == pytest.approx(-CAM.fx * 0.3 / 4.0, abs=1.5)
    assert dx_far == pytest.approx(-CAM.fx * 0.3 / 40.0, abs=0.7)
    assert abs(dx_near) > 5 * abs(dx_far)


def test_one_sided_quad_is_hidden_from_behind():
    q = wall((4.0, 1.0), (4.0, -1.0), -2.5, -0.5, noise_texture(3))  # front faces away from the origin
    r = Renderer(World("back", [q], background_rgb=(7, 7, 7)), CAM)
    img = r.render(Pose(0.0, 0.0, -1.5), Lighting(noise_std=0.0))
    assert (img == 7).all()


def test_night_is_darker_and_noisier_than_day(outdoor):
    pose = Pose(12.0, 0.0, -1.5, 0.2)
    day = [outdoor.render(pose, Lighting(condition="day"), t_s=t) for t in (0.0, 0.1)]
    night = [outdoor.render(pose, Lighting(condition="night"), t_s=t) for t in (0.0, 0.1)]
    assert night[0].mean() < 0.5 * day[0].mean()
    # the same pose rendered twice differs only by sensor noise
    day_noise = np.std(day[0].astype(float) - day[1].astype(float))
    night_noise = np.std(night[0].astype(float) - night[1].astype(float))
    assert night_noise > 2 * day_noise
    assert night_noise / night[0].mean() > 4 * day_noise / day[0].mean()


def test_dusk_between_day_and_night_and_exposure_scales(outdoor):
    pose = Pose(12.0, 0.0, -1.5, 0.0)
    means = [outdoor.render(pose, Lighting(condition=c)).mean() for c in ("day", "dusk", "night")]
    assert means[0] > means[1] > means[2]
    dim = outdoor.render(pose, Lighting(exposure=0.5, noise_std=0.0)).mean()
    full = outdoor.render(pose, Lighting(noise_std=0.0)).mean()
    assert dim == pytest.approx(full / 2, rel=0.05)


def test_motion_blur_smooths_the_image(outdoor):
    pose = Pose(12.0, 0.0, -1.5, 0.0)
    sharp = outdoor.render(pose, Lighting(noise_std=0.0, motion_blur=True), body_velocity=(0, 0, 0, 0.0))
    blurred = outdoor.render(pose, Lighting(noise_std=0.0, motion_blur=True, shutter_s=0.03),
                             body_velocity=(0, 0, 0, 1.0))
    energy = [cv2.Laplacian(cv2.cvtColor(i, cv2.COLOR_RGB2GRAY), cv2.CV_32F).var() for i in (sharp, blurred)]
    assert energy[1] < 0.6 * energy[0]


def test_corridor_renders_walls_floor_and_ceiling():
    r = Renderer(build_world(SceneConfig(kind="corridor", seed=2), straight_path(20.0, 1.2)), CAM)
    img = r.render(Pose(3.0, 0.0, -1.2, 0.0), Lighting(noise_std=0.0))
    assert img.shape == (336, 336, 3) and img.dtype == np.uint8
    bg = np.all(img == 30, axis=2).mean()  # the corridor is closed: no background shows
    assert bg < 0.01
    assert img[:40].mean() > img[-40:].mean()  # lit white ceiling above a darker floor


def test_exposure_drift_changes_brightness_over_time(outdoor):
    pose = Pose(12.0, 0.0, -1.5, 0.0)
    light = Lighting(noise_std=0.0, exposure_drift=0.3, exposure_period_s=4.0)
    bright = outdoor.render(pose, light, t_s=1.0).mean()  # sin = +1
    dark = outdoor.render(pose, light, t_s=3.0).mean()  # sin = -1
    assert bright > 1.4 * dark


def test_a_camera_at_or_below_the_ground_renders_without_warnings():
    """A vehicle on the ground (an autopilot's altitude noise puts the camera a hair above or below it) sees
    planes edge-on: no numpy division warnings, no non-finite pixels."""
    import warnings

    from tnr_air.vehicles.sim import SimVehicle

    sim = SimVehicle("default")
    sim.connect()
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(120):
            pose = Pose(rng.uniform(-2, 20), rng.uniform(-3, 3), float(rng.choice([0.0, 1e-4, -1e-4, 0.02])),
                        rng.uniform(-3.1, 3.1), rng.normal(0, 0.02), rng.normal(0, 0.02))
            image = sim.render(pose)
            assert image.dtype == np.uint8 and image.shape == (sim.camera.height, sim.camera.width, 3)


@pytest.fixture(scope="module")
def seasons(outdoor) -> dict[str, Renderer]:
    path = straight_path(40.0)
    return {"summer": outdoor, **{s: Renderer(build_world(SceneConfig(kind="outdoor", seed=4, season=s), path), CAM)
                                  for s in ("autumn", "winter")}}


def _crowns(world: World) -> list[tuple[np.ndarray, np.ndarray]]:
    """(RGB, alpha) of every quad with an alpha mask (the tree crowns)."""
    return [(q.texture.levels[0], q.texture.alpha_levels[0]) for q in world.quads if q.texture.alpha_levels]


def test_every_season_has_the_same_geometry_and_summer_is_the_world_as_before(seasons):
    corners = seasons["summer"].world.corners
    for s in ("autumn", "winter"):
        assert np.array_equal(seasons[s].world.corners, corners)  # same places, same objects, same sizes
    # summer hands every texture back untouched and draws nothing from any random stream
    summer = Season("summer", 4)
    state = summer.rng.bit_generator.state
    img, alpha = np.full((8, 8, 3), 90, np.uint8), np.full((8, 8), 255, np.uint8)
    assert summer.grass(img, 100.0) is img and summer.path(img, 100.0) is img and summer.roof(img) is img
    assert summer.wall_foot(img, 60.0) is img and summer.crown(img, alpha) == (img, alpha)
    assert summer.rng.bit_generator.state == state
    with pytest.raises(ValueError, match="unknown season 'spring'"):
        Season("spring", 4)


def test_winter_has_snow_on_the_ground_and_bare_trees(seasons):
    pose = Pose(12.0, 0.0, -1.5, 0.0)
    summer, winter = (seasons[s].render(pose, Lighting(noise_std=0.0)) for s in ("summer", "winter"))
    ground = slice(int(CAM.cy) + 40, None)
    assert winter[ground].mean() > summer[ground].mean() + 50
    sat = [cv2.cvtColor(i[ground], cv2.COLOR_RGB2HSV)[..., 1].mean() for i in (summer, winter)]
    assert sat[1] < 0.5 * sat[0]
    # the trodden path (straight ahead, 3 m wide) stays darker than the snow on the fields beside it
    w = winter[ground].astype(float).mean(axis=2)
    c = int(CAM.cx)
    assert w[:, c - 20:c + 20].mean() < min(w[:, :40].mean(), w[:, -40:].mean()) - 20
    cover = [np.mean([(a > 127).mean() for _, a in _crowns(seasons[s].world)]) for s in ("summer", "winter")]
    assert cover[1] < 0.3 * cover[0]


def test_autumn_crowns_turn_from_green_to_yellow_and_red(seasons):
    def red_over_green(world):
        ratios = [rgb[a > 127, 0].mean() / max(rgb[a > 127, 1].mean(), 1.0) for rgb, a in _crowns(world)
                  if (a > 127).any()]
        return float(np.median(ratios))

    assert red_over_green(seasons["summer"].world) < 0.8
    assert red_over_green(seasons["autumn"].world) > 1.1


def test_a_season_renders_the_same_every_time(seasons):
    again = Renderer(build_world(SceneConfig(kind="outdoor", seed=4, season="winter"), straight_path(40.0)), CAM)
    pose = Pose(20.0, 0.5, -1.5, -0.3)
    for condition in ("day", "night"):
        a = again.render(pose, Lighting(condition=condition), t_s=1.0)
        assert np.array_equal(a, seasons["winter"].render(pose, Lighting(condition=condition), t_s=1.0))
        assert not np.array_equal(a, seasons["summer"].render(pose, Lighting(condition=condition), t_s=1.0))
