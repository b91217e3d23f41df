"""Controller: signs checked against a pinhole camera, taught speed profile, slow-downs, no-shift behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.config import CameraConfig, ConfigError, ControlConfig, from_dict
from tnr_air.control import Controller, TaughtProfile, down_correction_m_s, yaw_correction_rad_s
from tnr_air.route.store import RouteMap
from tnr_air.route.synthetic import write_synthetic_route

CAMERA = CameraConfig()  # Tello: 960x720, 82.6 deg horizontal field of view
FX, FY = CAMERA.focal_x, CAMERA.focal_y
CX, CY = CAMERA.principal
LOOP_S = 0.05


def straight_profile(speed_m_s: float = 1.0, length_m: float = 100.0) -> TaughtProfile:
    """Teach: hover 2 s at the start, then fly straight at speed_m_s."""
    hover_t = np.arange(0.0, 2.0, LOOP_S)
    fly_t = np.arange(2.0, 2.0 + length_m / speed_m_s, LOOP_S)
    t = np.concatenate((hover_t, fly_t))
    d = np.concatenate((np.zeros(hover_t.size), (fly_t - 2.0) * speed_m_s))
    v = np.zeros((t.size, 4))
    v[hover_t.size:, 0] = speed_m_s
    return TaughtProfile(d, t, v, np.arange(0.0, length_m, 1.0))


def turn_profile(speed_m_s: float = 1.0, yaw_rate_rad_s: float = math.radians(30)) -> TaughtProfile:
    """10 m straight, 10 m turning right at yaw_rate_rad_s, 10 m straight."""
    t = np.arange(0.0, 30.0 / speed_m_s, LOOP_S)
    d = t * speed_m_s
    v = np.zeros((t.size, 4))
    v[:, 0] = speed_m_s
    v[(d >= 10) & (d < 20), 3] = yaw_rate_rad_s
    return TaughtProfile(d, t, v, np.arange(0.0, 30.0, 1.0))


def project_x(bearing_rad: np.ndarray, heading_offset_rad: float) -> np.ndarray:
    """Image x of far points at world bearings (right of the taught heading) for a camera yawed right by
    heading_offset_rad."""
    rel = bearing_rad - heading_offset_rad
    return CX + FX * np.tan(rel)


def project_y(point_alt_m: np.ndarray, depth_m: np.ndarray, camera_alt_m: float) -> np.ndarray:
    """Image y (down) of points at altitude point_alt_m and depth depth_m for a level camera at camera_alt_m."""
    return CY + FY * (camera_alt_m - point_alt_m) / depth_m


# -- signs ----------------------------------------------------------------------------------------------------

def test_yaw_correction_sign():
    # features further right than taught (dx > 0): the vehicle is yawed left of the taught heading: turn right
    assert yaw_correction_rad_s(50.0, FX, 1.0) > 0
    assert yaw_correction_rad_s(-50.0, FX, 1.0) < 0
    assert yaw_correction_rad_s(0.0, FX, 1.0) == 0.0
    assert yaw_correction_rad_s(FX, FX, 2.0) == pytest.approx(2.0 * math.pi / 4)


def test_vertical_correction_sign():
    # features lower than taught (dy > 0): the vehicle is too high: positive down speed (descend)
    assert down_correction_m_s(30.0, FY, 1.0) > 0
    assert down_correction_m_s(-30.0, FY, 1.0) < 0


@pytest.mark.parametrize("offset_deg", [20.0, -20.0, 5.0, -35.0])
def test_pinhole_closed_loop_removes_a_heading_offset(offset_deg):
    """Far points seen by a pinhole camera yawed by offset_deg from the taught heading: the controller's yaw rate,
    integrated, brings the heading back to the taught one, whichever side it started on."""
    rng = np.random.default_rng(0)
    bearings = rng.uniform(-0.6, 0.6, 50)  # within the field of view
    taught_x = project_x(bearings, 0.0)
    ctrl = Controller(straight_profile(), FX, FY, ControlConfig(yaw_gain_per_s=1.5))
    e = math.radians(offset_deg)
    history = [abs(e)]
    for _ in range(100):  # 5 s
        now_x = project_x(bearings, e)
        visible = np.abs(now_x - CX) < CAMERA.width / 2
        dx = float(np.median((now_x - taught_x)[visible]))  # the histogram-of-shifts peak
        out = ctrl.command(50.0, 1.0, 50, dx, 0.0)
        assert math.copysign(1, out.yaw_correction_rad_s) == -math.copysign(1, e)  # turns against the offset
        e += out.command.yaw_rate_rad_s * LOOP_S
        history.append(abs(e))
    assert history[-1] < 0.02 * history[0]
    assert all(b <= a + 1e-12 for a, b in zip(history, history[1:]))  # no overshoot at this gain


@pytest.mark.parametrize("offset_m", [1.0, -1.0])
def test_pinhole_closed_loop_returns_to_the_taught_altitude(offset_m):
    rng = np.random.default_rng(1)
    depth = rng.uniform(5.0, 30.0, 60)
    point_alt = rng.uniform(0.0, 4.0, 60)
    taught_alt = 1.5
    taught_y = project_y(point_alt, depth, taught_alt)
    ctrl = Controller(straight_profile(), FX, FY, ControlConfig(vertical_gain_m_s_per_rad=4.0))
    alt = taught_alt + offset_m
    for _ in range(400):  # 20 s
        dy = float(np.median(project_y(point_alt, depth, alt) - taught_y))
        out = ctrl.command(50.0, 1.0, 50, 0.0, dy)
        if alt > taught_alt + 0.05:
            assert out.command.down_m_s > 0  # too high: descend
        elif alt < taught_alt - 0.05:
            assert out.command.down_m_s < 0  # too low: climb
        alt -= out.command.down_m_s * LOOP_S  # altitude is up, the command is down
    assert abs(alt - taught_alt) < 0.1 * abs(offset_m)


# -- speed ----------------------------------------------------------------------------------------------------

def test_forward_speed_follows_the_taught_profile_and_hovering_before_the_start_does_not_count():
    profile = straight_profile(speed_m_s=0.8)
    ctrl = Controller(profile, FX, FY)
    assert profile.forward_m_s(0.0) == pytest.approx(0.8)  # not dragged to 0 by the 2 s of hover at 0 m
    out = ctrl.command(40.0, 1.0, 40, 0.0, 0.0)
    assert out.command.forward_m_s == pytest.approx(0.8)
    assert out.command.right_m_s == 0.0
    assert out.command.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-12)


def test_a_hover_whose_odometry_creeps_is_not_part_of_the_profile_and_the_repeat_always_makes_progress():
    """A real autopilot's position noise adds distance while the vehicle hovers before the pilot moves (PX4 SITL:
    the repeat then commanded 0 m/s for 55 s): the profile starts where the taught motion starts; a stretch
    taught at a crawl still gets min_progress_m_s while the route goes on."""
    t = np.arange(0.0, 100.0, LOOP_S)
    v = np.zeros((t.size, 4))
    v[t >= 10.0, 0] = 0.6
    v[(t >= 20.0) & (t < 80.0), 0] = 0.02  # a minute's crawl mid-route (1.2 m)
    creep = np.where(t < 10.0, 0.08 * LOOP_S, 0.0)  # 10 s of hover creeping 0.8 m on position noise
    d = np.concatenate(([0.0], np.cumsum(creep + v[:, 0] * LOOP_S)[:-1]))
    profile = TaughtProfile(d, t, v, np.arange(0.0, d[-1], 1.0))
    assert profile.motion_start_m == pytest.approx(0.8, abs=0.01)
    ctrl = Controller(profile, FX, FY)
    for at_m in (0.0, 0.4, 0.8):  # on the creep, the vehicle gets going at the taught speed
        assert ctrl.command(at_m, 1.0, 0, 0.0, 0.0).command.forward_m_s == pytest.approx(0.6, abs=0.01)
    crawl_m = float(np.interp(50.0, t, d))
    assert ctrl.command(crawl_m, 1.0, 5, 0.0, 0.0).command.forward_m_s == pytest.approx(
        ControlConfig().min_progress_m_s)
    # flying the route back, the crawl is crossed towards the start just the same
    assert ctrl.command(crawl_m, 1.0, 5, 0.0, 0.0, reverse=True).command.forward_m_s == pytest.approx(
        -ControlConfig().min_progress_m_s)
    assert ControlConfig().min_progress_m_s > 0.1


def test_speed_profile_varies_along_the_route():
    t = np.arange(0.0, 30.0, LOOP_S)
    speed = np.where(t < 10, 1.0, 0.5)
    d = np.concatenate(([0.0], np.cumsum(speed[:-1] * LOOP_S)))
    v = np.zeros((t.size, 4))
    v[:, 0] = speed
    profile = TaughtProfile(d, t, v, [0.0, d[-1]])
    assert profile.forward_m_s(5.0) == pytest.approx(1.0)
    assert profile.forward_m_s(15.0) == pytest.approx(0.5)
    assert 0.5 < profile.forward_m_s(10.0) < 1.0  # averaged over the window across the change


def test_slows_down_in_turns():
    profile = turn_profile()
    ctrl = Controller(profile, FX, FY)
    straight = ctrl.command(5.0, 1.0, 5, 0.0, 0.0)
    turning = ctrl.command(15.0, 1.0, 15, 0.0, 0.0)
    assert turning.command.forward_m_s < straight.command.forward_m_s
    assert straight.command.forward_m_s == pytest.approx(1.0)
    # a large correction on a straight slows down too
    correcting = ctrl.command(5.0, 1.0, 5, -0.6 * FX, 0.0)
    assert correcting.command.forward_m_s < straight.command.forward_m_s


def test_turn_feedforward_keeps_the_taught_radius_when_slower():
    profile = turn_profile(yaw_rate_rad_s=math.radians(30))
    ctrl = Controller(profile, FX, FY)
    out = ctrl.command(15.0, 1.0, 15, 0.0, 0.0)
    # the taught turn: 30 deg/s at 1 m/s = 30 deg per metre; flown slower, the same heading change per metre
    assert profile.heading_rate_rad_m(15.0) == pytest.approx(math.radians(30), rel=1e-6)
    assert out.command.yaw_rate_rad_s == pytest.approx(math.radians(30) * out.command.forward_m_s, rel=1e-6)
    assert out.command.yaw_rate_rad_s > 0  # a right turn stays a right turn


def test_feedforward_plus_correction():
    ctrl = Controller(turn_profile(), FX, FY)
    plain = ctrl.command(15.0, 1.0, 15, 0.0, 0.0)
    corrected = ctrl.command(15.0, 1.0, 15, 40.0, 0.0)
    assert corrected.yaw_correction_rad_s == pytest.approx(yaw_correction_rad_s(40.0, FX, 1.0))
    assert corrected.command.yaw_rate_rad_s == pytest.approx(corrected.yaw_feedforward_rad_s
                                                             + corrected.yaw_correction_rad_s)
    assert corrected.command.yaw_rate_rad_s > plain.command.yaw_rate_rad_s


def test_turn_on_the_spot_is_spread_over_the_window():
    """The pilot turned 90 deg on the spot at 10 m: repeat flies it as a tight turn around 10 m."""
    t = np.arange(0.0, 23.0, LOOP_S)
    v = np.zeros((t.size, 4))
    moving = (t < 10) | (t >= 13)
    v[moving, 0] = 1.0
    v[~moving, 3] = math.radians(30)
    d = np.concatenate(([0.0], np.cumsum(v[:-1, 0] * LOOP_S)))
    profile = TaughtProfile(d, t, v, [0.0, 10.0, 10.0, d[-1]], window_m=1.0)
    assert profile.heading_rate_rad_m(10.0) == pytest.approx(math.radians(90) / 1.0, rel=0.05)
    assert profile.heading_rate_rad_m(5.0) == pytest.approx(0.0, abs=1e-9)
    assert profile.forward_m_s(10.0) == pytest.approx(1.0)


def test_climb_feedforward():
    t = np.arange(0.0, 20.0, LOOP_S)
    v = np.zeros((t.size, 4))
    v[:, 0] = 1.0
    v[t >= 10, 2] = -0.5  # climbing 0.5 m/s in the second half
    d = t * 1.0
    ctrl = Controller(TaughtProfile(d, t, v, [0.0, d[-1]]), FX, FY)
    assert ctrl.command(5.0, 1.0, 0, 0.0, 0.0).command.down_m_s == pytest.approx(0.0, abs=1e-9)
    out = ctrl.command(15.0, 1.0, 1, 0.0, 0.0)
    assert out.command.down_m_s == pytest.approx(-0.5 * out.command.forward_m_s, rel=1e-6)


@pytest.mark.parametrize("confidence, factor", [(0.0, 0.0), (0.3, 0.0), (0.45, 0.5), (0.6, 1.0), (0.95, 1.0)])
def test_speed_ramps_with_confidence(confidence, factor):
    ctrl = Controller(straight_profile(), FX, FY, ControlConfig(confidence_slow=0.3, confidence_full_speed=0.6,
                                                                 low_confidence_speed_factor=0.0))
    out = ctrl.command(40.0, confidence, 40, 0.0, 0.0)
    assert out.command.forward_m_s == pytest.approx(factor * 1.0)


def test_a_fix_not_yet_confirmed_is_flown_on_slowly():
    ctrl = Controller(straight_profile(), FX, FY, ControlConfig(confirm_speed_factor=0.5))
    assert ctrl.command(40.0, 0.9, 40, 0.0, 0.0, confirming=True).command.forward_m_s == pytest.approx(0.5)
    assert ctrl.command(40.0, 0.9, 40, 0.0, 0.0).command.forward_m_s == pytest.approx(1.0)


# -- no shift -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("dx, dy", [(None, None), (float("nan"), 0.0), (0.0, float("inf"))])
def test_without_a_shift_only_the_feedforward_is_flown(dx, dy):
    cfg = ControlConfig(no_shift_speed_factor=0.5)
    ctrl = Controller(turn_profile(), FX, FY, cfg)
    out = ctrl.command(15.0, 1.0, 15, dx, dy)
    assert not out.has_shift
    assert out.yaw_correction_rad_s == 0.0 and out.down_correction_m_s == 0.0
    assert out.command.yaw_rate_rad_s == pytest.approx(out.yaw_feedforward_rad_s)
    assert out.command.yaw_rate_rad_s > 0
    with_shift = ctrl.command(15.0, 1.0, 15, 0.0, 0.0)
    assert out.command.forward_m_s == pytest.approx(0.5 * with_shift.command.forward_m_s)


def test_without_a_shift_and_no_shift_yaw_zero_holds_the_heading():
    ctrl = Controller(turn_profile(), FX, FY, ControlConfig(no_shift_yaw="zero"))
    out = ctrl.command(15.0, 1.0, 15, None, None)
    assert out.command.yaw_rate_rad_s == 0.0
    assert math.isfinite(out.command.forward_m_s)


def test_node_shift_weight_takes_off_the_shift_expected_between_nodes():
    t = np.arange(0.0, 10.0, LOOP_S)
    v = np.zeros((t.size, 4))
    v[:, 0] = 1.0
    shifts = np.array([[40.0, 10.0], [np.nan, np.nan], [0.0, 0.0]])
    profile = TaughtProfile(t, t, v, [0.0, 2.0, 4.0], shifts)
    assert profile.expected_shift_px(1.0, 0) == pytest.approx((20.0, 5.0))  # halfway to node 1
    assert profile.expected_shift_px(1.5, 1) == pytest.approx((-10.0, -2.5))  # a quarter back to node 0
    assert profile.expected_shift_px(3.0, 1) == (0.0, 0.0)  # no shift stored from node 1
    full = Controller(profile, FX, FY, ControlConfig(node_shift_weight=1.0))
    raw = Controller(profile, FX, FY, ControlConfig(node_shift_weight=0.0))
    # on the taught path halfway between nodes 0 and 1, the image shows half the stored shift: no correction
    assert full.command(1.0, 1.0, 0, 20.0, 5.0).yaw_correction_rad_s == pytest.approx(0.0)
    assert full.command(1.0, 1.0, 0, 20.0, 5.0).down_correction_m_s == pytest.approx(0.0)
    assert raw.command(1.0, 1.0, 0, 20.0, 5.0).yaw_correction_rad_s > 0


# -- routes and inputs ----------------------------------------------------------------------------------------

def test_profile_from_a_stored_route(tmp_path):
    write_synthetic_route(tmp_path / "r.tnr", nodes=12, spacing_m=1.0)
    with RouteMap.open(tmp_path / "r.tnr") as route:
        profile = TaughtProfile.from_route(route)
    assert profile.forward_m_s(5.0) == pytest.approx(1.0)
    assert profile.heading_rate_rad_m(5.0) == pytest.approx(0.05, rel=1e-6)  # 0.05 rad/s at 1 m/s
    ctrl = Controller(profile, FX, FY)
    out = ctrl.command(5.0, 1.0, 5, 0.0, 0.0)
    assert out.command.forward_m_s > 0


def test_bad_inputs_give_clear_errors():
    with pytest.raises(ValueError, match="fx_px"):
        Controller(straight_profile(), 0.0, FY)
    ctrl = Controller(straight_profile(), FX, FY)
    with pytest.raises(ValueError, match="distance_m is nan"):
        ctrl.command(float("nan"), 1.0, 0, 0.0, 0.0)
    with pytest.raises(ValueError, match="at least 2 commands"):
        TaughtProfile([0.0], [0.0], [[1.0, 0, 0, 0]], [0.0])
    with pytest.raises(ValueError, match="must not decrease"):
        TaughtProfile([0.0, 1.0, 0.5], [0.0, 1.0, 2.0], np.zeros((3, 4)), [0.0])
    with pytest.raises(ValueError, match="node_index 7"):
        TaughtProfile([0.0, 1.0], [0.0, 1.0], np.zeros((2, 4)), [0.0, 1.0]).expected_shift_px(0.5, 7)


def test_lateral_offset_correction_signs():
    from tnr_air.localize.lateral import LateralEstimate

    right_of_path = LateralEstimate(offset_m=0.2, std_m=0.02, drift_m_s=0.0, usable=True)
    uav = Controller(straight_profile(), FX, FY, ControlConfig(lateral_gain_per_s=1.0, lateral_deadband_sigma=0.0))
    out = uav.command(10.0, 1.0, 10, 0.0, 0.0, right_of_path)
    assert out.command.right_m_s == pytest.approx(-0.2) and out.right_correction_m_s == out.command.right_m_s
    left_in_wind = LateralEstimate(offset_m=-0.1, std_m=0.02, drift_m_s=-0.05, usable=True)  # pushed left
    assert uav.command(10.0, 1.0, 10, 0.0, 0.0, left_in_wind).command.right_m_s == pytest.approx(0.15)
    unsure = LateralEstimate(offset_m=0.2, std_m=0.5, drift_m_s=0.0, usable=False)
    assert uav.command(10.0, 1.0, 10, 0.0, 0.0, unsure).command.right_m_s == 0.0  # never acted on
    off = Controller(straight_profile(), FX, FY, ControlConfig(lateral_mode="off"))
    assert off.command(10.0, 1.0, 10, 0.0, 0.0, right_of_path).command.right_m_s == 0.0
    # a ground robot cannot strafe: it turns towards the path, and the other way when driving backwards
    ground = Controller(straight_profile(), FX, FY, ControlConfig(), kind="ground")
    assert ground.lateral_mode == "steer"
    ahead = ground.command(10.0, 1.0, 10, 0.0, 0.0, right_of_path)
    assert ahead.command.right_m_s == 0.0 and ahead.command.yaw_rate_rad_s < 0  # right of the path: turn left
    back = ground.command(10.0, 1.0, 10, 0.0, 0.0, right_of_path, reverse=True)
    assert back.command.forward_m_s < 0 and back.command.yaw_rate_rad_s > 0


def test_strafing_on_the_offset_returns_to_the_path():
    """The offset as a camera centre beside the taught one: strafing on it closes the gap, from either side."""
    from tnr_air.localize.lateral import LateralEstimate

    ctrl = Controller(straight_profile(), FX, FY, ControlConfig())
    for start in (0.4, -0.3):
        offset = start
        for _ in range(60):  # 6 s at 10 Hz
            cmd = ctrl.command(10.0, 1.0, 10, 0.0, 0.0, LateralEstimate(offset, 0.02, 0.0, True)).command
            offset += cmd.right_m_s * 0.1
        # it stops at the edge of the deadband (1 std), on the side it came from: never overshoots
        assert offset / start > 0 and abs(offset) <= 0.021


def test_what_the_estimate_says_within_its_uncertainty_is_not_flown():
    from tnr_air.localize.lateral import LateralEstimate

    uav = Controller(straight_profile(), FX, FY, ControlConfig(lateral_gain_per_s=1.0, lateral_deadband_sigma=2.0))
    within = LateralEstimate(offset_m=0.05, std_m=0.03, drift_m_s=0.04, usable=True, drift_std_m_s=0.03)
    assert uav.command(10.0, 1.0, 10, 0.0, 0.0, within).command.right_m_s == 0.0
    # beyond it, only the excess is flown: offset 0.2 - 2*0.03 = 0.14, drift -0.1 + 2*0.03 = -0.04
    beyond = LateralEstimate(offset_m=0.2, std_m=0.03, drift_m_s=-0.1, usable=True, drift_std_m_s=0.03)
    assert uav.command(10.0, 1.0, 10, 0.0, 0.0, beyond).command.right_m_s == pytest.approx(-(0.14 - 0.04))
    # a ground robot steers on the shrunk offset too: nothing within the deadband
    ground = Controller(straight_profile(), FX, FY, ControlConfig(lateral_deadband_sigma=2.0), kind="ground")
    assert ground.command(10.0, 1.0, 10, 0.0, 0.0, within).command.yaw_rate_rad_s == 0.0


def test_reverse_flies_the_taught_turn_backwards():
    ctrl = Controller(turn_profile(yaw_rate_rad_s=math.radians(30)), FX, FY, ControlConfig(turn_slowdown_start_deg_s=90,
                                                                                          turn_slowdown_full_deg_s=100))
    ahead = ctrl.command(15.0, 1.0, 15, 0.0, 0.0).command
    back = ctrl.command(15.0, 1.0, 15, 0.0, 0.0, reverse=True).command
    assert ahead.forward_m_s > 0.5 and back.forward_m_s == pytest.approx(-ahead.forward_m_s)
    # flown backwards, the heading must unwind: the taught right turn becomes a left one
    assert ahead.yaw_rate_rad_s > 0 and back.yaw_rate_rad_s == pytest.approx(-ahead.yaw_rate_rad_s)
    # the heading correction keeps its sign: the camera still faces the taught way
    assert ctrl.command(5.0, 1.0, 5, 20.0, 0.0, reverse=True).command.yaw_rate_rad_s > 0


def test_config_rejects_bad_values_naming_the_key():
    with pytest.raises(ConfigError, match="control.lateral_mode"):
        from_dict(ControlConfig, {"lateral_mode": "sideways"}, "control")
    with pytest.raises(ConfigError, match="control.lateral_drift_compensation"):
        from_dict(ControlConfig, {"lateral_drift_compensation": 2.0}, "control")
    with pytest.raises(ConfigError, match="control.lateral_deadband_sigma"):
        from_dict(ControlConfig, {"lateral_deadband_sigma": -1.0}, "control")
    from tnr_air.config import LateralConfig

    with pytest.raises(ConfigError, match="lateral.min_points"):
        from_dict(LateralConfig, {"min_points": 3}, "lateral")
    with pytest.raises(ConfigError, match="lateral.view_min_points"):
        from_dict(LateralConfig, {"min_points": 12, "view_min_points": 10}, "lateral")
    with pytest.raises(ConfigError, match="lateral.max_std_m"):
        from_dict(LateralConfig, {"max_std_m": 0.0}, "lateral")
    with pytest.raises(ConfigError, match="control.node_shift_weight"):
        from_dict(ControlConfig, {"node_shift_weight": 1.5}, "control")
    with pytest.raises(ConfigError, match="control.turn_slowdown_full_deg_s"):
        from_dict(ControlConfig, {"turn_slowdown_start_deg_s": 50.0}, "control")
    with pytest.raises(ConfigError, match="control.no_shift_yaw"):
        from_dict(ControlConfig, {"no_shift_yaw": "hold"}, "control")


# -- closed loop: filter + controller + safety on a simulated vehicle -----------------------------------------

class TaughtLap:
    """A taught path in the horizontal plane (NED x north, y east, yaw clockwise from north): 15 m north, a right
    turn of radius 5 m, 15 m east; nodes every metre, commands at 10 Hz at 1 m/s."""

    def __init__(self, dt_s: float = 0.1, radius_m: float = 5.0):
        self.radius_m = radius_m
        arc_m = math.pi / 2 * radius_m
        self.length_m = 15.0 + arc_m + 15.0
        t = np.arange(0.0, self.length_m, dt_s)
        self.command_t = t
        self.command_d = t * 1.0
        v = np.zeros((t.size, 4))
        v[:, 0] = 1.0
        v[(self.command_d >= 15.0) & (self.command_d < 15.0 + arc_m), 3] = 1.0 / radius_m
        self.command_v = v
        self.node_d = np.arange(0.0, self.length_m, 1.0)
        self.node_pose = np.array([self.pose_at(s) for s in self.node_d])
        dense = np.arange(0.0, self.length_m, 0.02)
        self.dense_d = dense
        self.dense_xy = np.array([self.pose_at(s)[:2] for s in dense])

    def pose_at(self, s: float) -> tuple[float, float, float]:
        arc_m = math.pi / 2 * self.radius_m
        if s < 15.0:
            return s, 0.0, 0.0
        if s < 15.0 + arc_m:
            a = (s - 15.0) / self.radius_m
            return 15.0 + self.radius_m * math.sin(a), self.radius_m * (1 - math.cos(a)), a
        return 15.0 + self.radius_m, self.radius_m + (s - 15.0 - arc_m), math.pi / 2

    def project(self, x: float, y: float) -> tuple[float, float]:
        """(distance along the path of the nearest path point, horizontal distance to it)."""
        gap = np.hypot(self.dense_xy[:, 0] - x, self.dense_xy[:, 1] - y)
        i = int(np.argmin(gap))
        return float(self.dense_d[i]), float(gap[i])


def view_shift_px(lap: TaughtLap, node: int, x: float, y: float, yaw: float) -> float:
    """dx of a feature 10 m ahead of the node's camera axis, seen now from (x, y, yaw): 0 in the taught image."""
    nx, ny, nyaw = lap.node_pose[node]
    px, py = nx + 10.0 * math.cos(nyaw), ny + 10.0 * math.sin(nyaw)
    bearing = math.atan2(py - y, px - x) - yaw
    bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
    return FX * math.tan(bearing)


def test_closed_loop_repeat_follows_the_taught_path_and_hovers_at_its_end():
    from tnr_air.config import LocalizeConfig, SafetyConfig
    from tnr_air.control import RouteCorridor, SafetyAction, SafetyInputs, SafetyLayer
    from tnr_air.localize import LocalizationMode, ParticleFilter
    from tnr_air.values import Telemetry, VelocityCommand

    dt = 0.1
    lap = TaughtLap(dt)
    rng = np.random.default_rng(0)
    # what an unrelated image scores against each node (the mean of the distractors' scores below): the scale the
    # filter's confidence is measured on
    levels = np.full(lap.node_d.size, 0.1)
    pf = ParticleFilter(lap.node_d, LocalizeConfig(), np.random.default_rng(1), levels)
    ctrl = Controller(TaughtProfile(lap.command_d, lap.command_t, lap.command_v, lap.node_d), FX, FY,
                      ControlConfig(yaw_gain_per_s=1.0))
    safety = SafetyLayer(SafetyConfig(geofence_m=3.0, max_forward_m_s=1.5), corridor=RouteCorridor(
        lap.node_pose[:, :2]), route_end_m=float(lap.node_d[-1]))
    x, y, yaw = 0.0, 0.5, math.radians(15)  # half a metre right of the start, yawed 15 deg right
    worst_off_m, flying_s, actions = 0.0, 0.0, []
    for k in range(1200):
        now = k * dt
        s_true, off_m = lap.project(x, y)
        cands = pf.candidate_nodes()
        if cands is None:  # stage 1: the true neighbourhood and distractors
            cands = list(np.argsort(np.abs(lap.node_d - s_true))[:6]) + list(rng.integers(0, lap.node_d.size, 4))
        scores = {int(i): float(np.exp(-0.5 * (lap.node_d[i] - s_true) ** 2) + rng.uniform(0, 0.2)) for i in cands}
        est = pf.update(scores)
        dx = view_shift_px(lap, est.node_index, x, y, yaw) + rng.normal(0, 3)
        out = ctrl.command(est.distance_m, est.confidence, est.node_index, dx, 0.0)
        tracking = est.mode is LocalizationMode.TRACKING
        decision = safety.step(SafetyInputs(
            now_s=now, command=out.command, telemetry=Telemetry(stamp=now, battery_pct=90, altitude_m=2.0),
            frame_stamp_s=now, decision_stamp_s=now, localization_lost=not tracking,
            distance_m=est.distance_m if tracking else None, position_xy_m=(x, y)))
        actions.append(decision.action)
        if decision.action is SafetyAction.HOVER and any("end of the route" in r for r in decision.reasons):
            break
        cmd = decision.command if decision.sends_command else VelocityCommand.zero()
        # the vehicle: unicycle kinematics; odometry reports the distance flown 5 % long
        step_m = cmd.forward_m_s * dt
        x += step_m * math.cos(yaw)
        y += step_m * math.sin(yaw)
        yaw += cmd.yaw_rate_rad_s * dt
        pf.predict(step_m * 1.05)
        if decision.action is SafetyAction.FLY:
            flying_s += dt
            worst_off_m = max(worst_off_m, off_m)
    else:
        pytest.fail("the route end was never reached")
    assert SafetyAction.LAND not in actions
    assert actions[0] is SafetyAction.HOVER  # not localised at the start: no flying blind
    assert lap.project(x, y)[0] > lap.length_m - 2.0
    assert worst_off_m < 1.5
    assert abs(math.degrees(yaw) - 90.0) < 10.0  # came out of the right turn heading east
