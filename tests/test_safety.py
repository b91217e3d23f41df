"""Safety layer: limits, altitude band, geofence, battery, lost localisation, route end, pilot override, stale
inputs, and a property test over arbitrary input sequences."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from tnr_air.config import ConfigError, SafetyConfig, from_dict, load_config
from tnr_air.control import RouteCorridor, SafetyAction, SafetyInputs, SafetyLayer
from tnr_air.route.store import RouteMap
from tnr_air.route.synthetic import write_synthetic_route
from tnr_air.values import Telemetry, VelocityCommand

CFG = SafetyConfig(max_forward_m_s=1.0, max_backward_m_s=0.0, max_lateral_m_s=0.5, max_vertical_m_s=0.5,
                   max_yaw_rate_deg_s=45.0, min_altitude_m=0.5, max_altitude_m=10.0, geofence_m=5.0,
                   geofence_hover_s=2.0, low_battery_pct=20.0, lost_land_after_s=10.0, frame_timeout_s=1.0,
                   decision_timeout_s=0.5, stale_land_after_s=5.0)
PATH_XY = np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]])  # an L: 50 m north, then 50 m east
CRUISE = VelocityCommand(0.8, 0.0, 0.0, 0.1)


def layer(cfg: SafetyConfig = CFG, **kw) -> SafetyLayer:
    kw.setdefault("corridor", RouteCorridor(PATH_XY))
    kw.setdefault("route_end_m", 100.0)
    return SafetyLayer(cfg, **kw)


def telemetry(now_s: float, **kw) -> Telemetry:
    kw.setdefault("battery_pct", 80.0)
    kw.setdefault("altitude_m", 2.0)
    return Telemetry(stamp=now_s, flying=True, **kw)


def fresh(now_s: float, command: VelocityCommand = CRUISE, **kw) -> SafetyInputs:
    """A healthy cycle: fresh frame and decision, telemetry, tracking, on the path."""
    tel = kw.pop("telemetry", None) or telemetry(now_s)
    kw.setdefault("position_xy_m", (10.0, 0.5))
    kw.setdefault("distance_m", 10.0)
    return SafetyInputs(now_s=now_s, command=command, telemetry=tel, frame_stamp_s=now_s - 0.05,
                        decision_stamp_s=now_s - 0.02, **kw)


def test_healthy_inputs_fly_the_command_unchanged():
    d = layer().step(fresh(1.0))
    assert d.action is SafetyAction.FLY and d.sends_command
    assert d.command == CRUISE
    assert not d.clamped


def test_commands_are_clamped_to_the_platform_limits():
    d = layer().step(fresh(1.0, VelocityCommand(5.0, -3.0, 2.0, 3.0)))
    assert d.action is SafetyAction.FLY
    assert d.clamped
    c = d.command
    assert (c.forward_m_s, c.right_m_s, c.down_m_s) == (1.0, -0.5, 0.5)
    assert c.yaw_rate_rad_s == pytest.approx(math.radians(45))
    assert any("clamped" in r for r in d.reasons)
    assert layer().step(fresh(1.0, VelocityCommand(-1.0, 0, 0, 0))).command.forward_m_s == 0.0  # no reversing


def test_altitude_band_blocks_leaving_and_commands_back_in():
    s = layer()
    # near the floor: descent limited to (altitude - floor) / approach time
    d = s.step(fresh(1.0, VelocityCommand(0.5, 0, 0.5, 0), telemetry=telemetry(1.0, altitude_m=0.7)))
    assert d.command.down_m_s == pytest.approx(0.2) and d.clamped
    # below the floor: climb back, whatever the controller wanted
    d = s.step(fresh(1.1, VelocityCommand(0.5, 0, 0.3, 0), telemetry=telemetry(1.1, altitude_m=0.3)))
    assert d.command.down_m_s == pytest.approx(-CFG.altitude_recover_m_s)
    assert any("floor" in r for r in d.reasons)
    # above the ceiling: descend
    d = s.step(fresh(1.2, VelocityCommand(0.5, 0, -0.5, 0), telemetry=telemetry(1.2, altitude_m=10.5)))
    assert d.command.down_m_s == pytest.approx(CFG.altitude_recover_m_s)
    # inside the band, well away from its edges: untouched
    d = s.step(fresh(1.3, VelocityCommand(0.5, 0, -0.3, 0), telemetry=telemetry(1.3, altitude_m=5.0)))
    assert d.command.down_m_s == pytest.approx(-0.3) and not d.clamped


def test_geofence_hovers_then_lands():
    s = layer()
    assert s.step(fresh(0.0)).action is SafetyAction.FLY
    d = s.step(fresh(1.0, position_xy_m=(25.0, 8.0)))  # 8 m off the first leg
    assert d.action is SafetyAction.HOVER and d.command == VelocityCommand.zero()
    assert any("geofence" in r for r in d.reasons)
    # drifting back inside does not cancel it: hover until geofence_hover_s, then land
    assert s.step(fresh(2.0, position_xy_m=(25.0, 1.0))).action is SafetyAction.HOVER
    d = s.step(fresh(3.0, position_xy_m=(25.0, 1.0)))
    assert d.action is SafetyAction.LAND and not d.sends_command
    assert s.step(fresh(10.0)).action is SafetyAction.LAND  # latched


def test_geofence_measures_from_the_whole_polyline():
    s = layer()
    assert s.step(fresh(0.0, position_xy_m=(53.0, 30.0))).action is SafetyAction.FLY  # 3 m off the second leg
    assert s.step(fresh(0.1, position_xy_m=(47.0, -4.0))).action is SafetyAction.FLY  # near the corner
    assert s.step(fresh(0.2, position_xy_m=(30.0, 30.0))).action is SafetyAction.HOVER  # inside the L, 20 m off


def test_corridor_distance_matches_brute_force_on_a_long_route():
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0, 1, (5000, 2)), axis=0)
    corridor = RouteCorridor(xy)
    a, b = xy[:-1], xy[1:]
    for p in rng.uniform(xy.min(0) - 10, xy.max(0) + 10, (50, 2)):
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
        brute = np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1))
        assert corridor.distance_m(*p) == pytest.approx(brute, abs=1e-9)


def test_low_battery_lands_with_a_tello_config():
    s = layer(backend="tello")
    d = s.step(fresh(1.0, telemetry=telemetry(1.0, battery_pct=15.0)))
    assert d.action is SafetyAction.LAND
    assert any("low battery" in r for r in d.reasons)
    assert s.step(fresh(2.0)).action is SafetyAction.LAND  # latched, even if the reading bounces back


def test_low_battery_hands_back_with_a_mavlink_config():
    s = layer(backend="mavlink")
    d = s.step(fresh(1.0, telemetry=telemetry(1.0, battery_pct=19.0)))
    assert d.action is SafetyAction.HAND_BACK and not d.sends_command
    assert s.step(fresh(2.0)).action is SafetyAction.HAND_BACK


CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("name, backend, expected", [
    ("tello.yaml", "tello", SafetyAction.LAND),
    ("px4.yaml", "mavlink", SafetyAction.HAND_BACK),
    ("ardupilot.yaml", "mavlink", SafetyAction.HAND_BACK),
])
def test_low_battery_with_the_shipped_platform_configs(name, backend, expected):
    cfg = load_config(CONFIGS / name)
    s = SafetyLayer(cfg.safety, kind=cfg.platform.kind, backend=backend, corridor=RouteCorridor(PATH_XY),
                    route_end_m=100.0)
    healthy = telemetry(1.0, altitude_m=2.0)
    assert s.step(fresh(1.0, VelocityCommand(0.5, 0, 0, 0), telemetry=healthy)).action is SafetyAction.FLY
    low = telemetry(1.1, battery_pct=cfg.safety.low_battery_pct - 1, altitude_m=2.0)
    assert s.step(fresh(1.1, telemetry=low)).action is expected


def test_low_battery_action_is_configurable():
    s = layer(SafetyConfig(low_battery_action="land"), backend="mavlink")
    assert s.step(fresh(1.0, telemetry=telemetry(1.0, battery_pct=5.0))).action is SafetyAction.LAND


def test_lost_localisation_hovers_then_lands_after_the_timeout():
    s = layer()
    assert s.step(fresh(0.0)).action is SafetyAction.FLY
    for t in (1.0, 5.0, 10.9):
        d = s.step(fresh(t, localization_lost=True, distance_m=None))
        assert d.action is SafetyAction.HOVER and d.command == VelocityCommand.zero()
    assert s.step(fresh(11.0, localization_lost=True)).action is SafetyAction.LAND
    assert s.step(fresh(12.0)).action is SafetyAction.LAND  # found again too late: still landing


def test_found_again_before_the_timeout_flies_on():
    s = layer()
    assert s.step(fresh(1.0, localization_lost=True)).action is SafetyAction.HOVER
    assert s.step(fresh(8.0)).action is SafetyAction.FLY
    assert s.step(fresh(9.0, localization_lost=True)).action is SafetyAction.HOVER  # a new timer
    assert s.step(fresh(18.0, localization_lost=True)).action is SafetyAction.HOVER
    assert s.step(fresh(19.0, localization_lost=True)).action is SafetyAction.LAND


def test_a_fix_not_yet_confirmed_flies_but_does_not_stop_the_lost_clock():
    """Wrong fixes that keep breaking once flown on (TRACKING, LOST, TRACKING...) still end in the landing;
    a confirmed fix stops the clock."""
    s = layer()
    assert s.step(fresh(0.0, localization_lost=True)).action is SafetyAction.HOVER
    d = s.step(fresh(4.0, localization_unconfirmed=True))
    assert d.action is SafetyAction.FLY and "localisation not confirmed" in d.reasons
    assert s.step(fresh(6.0, localization_lost=True)).action is SafetyAction.HOVER
    assert s.step(fresh(9.0, localization_unconfirmed=True)).action is SafetyAction.FLY
    assert s.step(fresh(10.0, localization_unconfirmed=True)).action is SafetyAction.LAND
    confirmed = layer()
    confirmed.step(fresh(0.0, localization_lost=True))
    confirmed.step(fresh(4.0, localization_unconfirmed=True))
    assert confirmed.step(fresh(5.0)).action is SafetyAction.FLY
    assert confirmed.step(fresh(12.0, localization_lost=True)).action is SafetyAction.HOVER  # a new timer


def test_ground_robot_stops_instead_of_hovering_and_landing():
    s = layer(kind="ground")
    assert s.step(fresh(1.0, localization_lost=True)).action is SafetyAction.STOP
    assert s.step(fresh(20.0, localization_lost=True)).action is SafetyAction.STOP
    d = layer(kind="ground").step(fresh(1.0, VelocityCommand(0.5, 0, 0.4, 0)))
    assert d.command.down_m_s == 0.0


@pytest.mark.parametrize("end_action, expected", [("hover", SafetyAction.HOVER), ("land", SafetyAction.LAND)])
def test_end_of_the_route(end_action, expected):
    s = layer(SafetyConfig(end_action=end_action, end_margin_m=0.5))
    assert s.step(fresh(1.0, distance_m=99.0)).action is SafetyAction.FLY
    d = s.step(fresh(2.0, distance_m=99.6))
    assert d.action is expected and d.command == VelocityCommand.zero()
    assert any("end of the route" in r for r in d.reasons)
    assert s.step(fresh(3.0, distance_m=90.0)).action is expected  # done stays done


def test_flying_back_the_start_is_the_end_and_the_forward_limit_bounds_the_backward_speed():
    s = layer(SafetyConfig(max_forward_m_s=1.0, max_backward_m_s=0.0, return_end_action="land", end_margin_m=0.5),
              route_start_m=0.0)
    s.set_reverse(True)
    d = s.step(fresh(1.0, VelocityCommand(-1.5, 0.0, 0.0, 0.0), distance_m=50.0))
    assert d.action is SafetyAction.FLY and d.command.forward_m_s == -1.0 and d.clamped  # as forwards, mirrored
    assert s.step(fresh(1.1, VelocityCommand(0.4, 0.0, 0.0, 0.0), distance_m=50.0)).command.forward_m_s == 0.0
    assert s.step(fresh(1.2, distance_m=99.9)).action is SafetyAction.FLY  # the route's far end means nothing now
    d = s.step(fresh(2.0, distance_m=0.4))
    assert d.action is SafetyAction.LAND and any(r.startswith("end of the route (back at its start)")
                                                 for r in d.reasons)
    forward = layer(SafetyConfig(max_backward_m_s=0.0), route_start_m=0.0)
    assert forward.step(fresh(1.0, VelocityCommand(-1.0, 0, 0, 0))).command.forward_m_s == 0.0
    assert forward.step(fresh(2.0, distance_m=0.1)).action is SafetyAction.FLY  # forwards the start is no end


def test_end_action_return_hovers_once_and_asks_to_turn_back():
    s = layer(SafetyConfig(end_action="return", end_margin_m=0.5), route_start_m=0.0)
    assert not s.step(fresh(1.0, distance_m=98.0)).turn_back
    d = s.step(fresh(2.0, distance_m=99.7))
    assert d.turn_back and d.action is SafetyAction.HOVER and "end of the route: return" in d.reasons
    s.set_reverse(True)  # what the loop does on turn_back
    d = s.step(fresh(3.0, VelocityCommand(-0.8, 0, 0, 0), distance_m=99.6))
    assert d.action is SafetyAction.FLY and not d.turn_back


@pytest.mark.parametrize("action, turns_back", [("land", False), ("return", True)])
def test_lost_link_that_comes_back_returns_along_the_route_when_configured(action, turns_back):
    s = layer(SafetyConfig(link_lost_action=action, stale_land_after_s=5.0))
    assert s.step(fresh(1.0)).action is SafetyAction.FLY
    lost = s.step(fresh(2.0, telemetry=telemetry(2.0, link_ok=False)))
    assert lost.action is SafetyAction.HOVER and not lost.turn_back
    back = s.step(fresh(3.0))
    assert back.turn_back is turns_back and back.action is SafetyAction.FLY
    assert not s.step(fresh(3.1)).turn_back  # once per loss
    # lost for longer than stale_land_after_s: it lands, and a link coming back afterwards changes nothing
    s = layer(SafetyConfig(link_lost_action=action, stale_land_after_s=5.0))
    s.step(fresh(1.0, telemetry=telemetry(1.0, link_ok=False)))
    assert s.step(fresh(7.0, telemetry=telemetry(7.0, link_ok=False))).action is SafetyAction.LAND
    after = s.step(fresh(8.0))
    assert after.action is SafetyAction.LAND and not after.turn_back


def test_pilot_override_stops_commanding_for_good_until_reset():
    s = layer()
    assert s.step(fresh(1.0)).action is SafetyAction.FLY
    d = s.step(fresh(1.1, telemetry=telemetry(1.1, pilot_override=True)))
    assert d.action is SafetyAction.PILOT and not d.sends_command
    # the pilot's flag clears, everything is healthy: still never commanding
    for t in (1.2, 5.0, 100.0):
        assert s.step(fresh(t)).action is SafetyAction.PILOT
    s.reset()
    assert s.step(fresh(101.0)).action is SafetyAction.FLY


def test_pilot_override_wins_over_everything():
    s = layer(backend="mavlink")
    d = s.step(fresh(1.0, telemetry=telemetry(1.0, pilot_override=True, battery_pct=1.0), localization_lost=True,
                     position_xy_m=(500.0, 500.0)))
    assert d.action is SafetyAction.PILOT


def test_severity_order_when_several_rules_fire():
    # lost (hover) + low battery (land): land; every rule that fired is named
    d = layer().step(fresh(1.0, telemetry=telemetry(1.0, battery_pct=5.0), localization_lost=True))
    assert d.action is SafetyAction.LAND
    assert any("low battery" in r for r in d.reasons) and "localisation lost" in d.reasons
    # geofence (hover, then land) + low battery on MAVLink (hand back): hand back
    s = layer(backend="mavlink")
    s.step(fresh(0.0, position_xy_m=(0.0, 20.0)))
    d = s.step(fresh(5.0, position_xy_m=(0.0, 20.0), telemetry=telemetry(5.0, battery_pct=5.0)))
    assert d.action is SafetyAction.HAND_BACK


@pytest.mark.parametrize("change, reason", [
    (dict(frame_stamp_s=7.5), "camera frame"),
    (dict(frame_stamp_s=None), "no camera frame"),
    (dict(decision_stamp_s=9.0), "decision"),
    (dict(command=None), "no command"),
    (dict(command=VelocityCommand(float("nan"), 0, 0, 0)), "non-finite command"),
    (dict(telemetry=None), "no telemetry"),
    (dict(telemetry=Telemetry(stamp=10.0, battery_pct=80, altitude_m=2, link_ok=False)), "link lost"),
])
def test_stale_or_invalid_inputs_give_zero_velocity_then_land(change, reason):
    s = layer()
    base = fresh(10.0)
    d = s.step(SafetyInputs(**{**base.__dict__, **change}))
    assert d.action is SafetyAction.HOVER and d.command == VelocityCommand.zero()
    assert any(reason in r for r in d.reasons)
    later = fresh(15.0)
    shifted = {k: (v + 5.0 if isinstance(v, float) and k.endswith("stamp_s") else v) for k, v in change.items()}
    d = s.step(SafetyInputs(**{**later.__dict__, **shifted}))
    assert d.action is SafetyAction.LAND


def test_clock_going_backwards_or_nan_is_treated_as_stale():
    s = layer()
    assert s.step(fresh(10.0)).action is SafetyAction.FLY
    d = s.step(fresh(9.0))
    assert d.action is SafetyAction.HOVER and any("backwards" in r for r in d.reasons)
    d = s.step(fresh(float("nan")))
    assert d.action is SafetyAction.HOVER and any("clock invalid" in r for r in d.reasons)
    assert s.step(fresh(10.5)).action is SafetyAction.FLY


def test_from_a_stored_route(tmp_path):
    write_synthetic_route(tmp_path / "r.tnr", nodes=20, spacing_m=1.0)
    with RouteMap.open(tmp_path / "r.tnr") as route:
        s = SafetyLayer.for_route(CFG, route, backend="tello")
        xy = route.poses()[5, :2]
    assert s.route_end_m == pytest.approx(19.0)
    assert s.step(fresh(1.0, position_xy_m=tuple(xy), distance_m=5.0)).action is SafetyAction.FLY
    assert s.step(fresh(1.1, position_xy_m=(xy[0], xy[1] + 30.0), distance_m=5.0)).action is SafetyAction.HOVER


def test_config_rejects_bad_values_naming_the_key():
    with pytest.raises(ConfigError, match="safety.max_altitude_m"):
        from_dict(SafetyConfig, {"min_altitude_m": 5.0, "max_altitude_m": 2.0}, "safety")
    with pytest.raises(ConfigError, match="safety.low_battery_action"):
        from_dict(SafetyConfig, {"low_battery_action": "rtl"}, "safety")
    cfg = from_dict(SafetyConfig, {"geofence_m": None, "lost_land_after_s": None}, "safety")
    assert cfg.geofence_m is None and cfg.lost_land_after_s is None


# -- property: nothing gets through outside the limits --------------------------------------------------------

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
MAYBE_FLOAT = st.none() | ANY_FLOAT | st.floats(-100, 100)
commands = st.none() | st.builds(VelocityCommand, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT) | st.builds(
    VelocityCommand, st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))
telemetries = st.none() | st.builds(
    Telemetry, stamp=ANY_FLOAT, battery_pct=MAYBE_FLOAT | st.floats(0, 100), altitude_m=MAYBE_FLOAT,
    link_ok=st.sampled_from([True] * 4 + [False]), pilot_override=st.sampled_from([False] * 9 + [True]),
    flying=st.booleans())
positions = st.none() | st.tuples(ANY_FLOAT, ANY_FLOAT) | st.tuples(st.floats(-100, 100), st.floats(-100, 100))
chaotic_inputs = st.builds(
    SafetyInputs, now_s=ANY_FLOAT | st.floats(0, 1e4), command=commands, telemetry=telemetries,
    frame_stamp_s=MAYBE_FLOAT, decision_stamp_s=MAYBE_FLOAT, localization_lost=st.booleans(),
    localization_unconfirmed=st.booleans(), distance_m=MAYBE_FLOAT, position_xy_m=positions)


@st.composite
def healthy_inputs(draw, now_s: float):
    """A cycle that would fly, apart from the controller's command (any floats) and the altitude."""
    tel = Telemetry(stamp=now_s, battery_pct=draw(st.floats(21, 100)), altitude_m=draw(MAYBE_FLOAT), link_ok=True,
                    pilot_override=draw(st.sampled_from([False] * 30 + [True])), flying=True)
    return SafetyInputs(now_s=now_s, command=draw(commands), telemetry=tel,
                        frame_stamp_s=now_s - draw(st.floats(0, 1)), decision_stamp_s=now_s - draw(st.floats(0, 0.5)),
                        localization_lost=False,
                        distance_m=draw(st.none() | st.floats(0, 90)),
                        position_xy_m=draw(st.none() | st.tuples(st.floats(0, 50), st.floats(-4, 4))))


configs = st.builds(SafetyConfig, max_forward_m_s=st.floats(0, 10), max_backward_m_s=st.floats(0, 2),
                    max_lateral_m_s=st.floats(0, 5), max_vertical_m_s=st.floats(0, 5),
                    max_yaw_rate_deg_s=st.floats(0, 180), low_battery_action=st.sampled_from(["auto", "land",
                                                                                              "hand_back"]),
                    end_action=st.sampled_from(["hover", "land", "return"]),
                    return_end_action=st.sampled_from(["hover", "land"]),
                    link_lost_action=st.sampled_from(["land", "return"]))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=configs, kind=st.sampled_from(["uav", "ground"]), backend=st.sampled_from(["tello", "mavlink"]),
       data=st.data())
def test_no_input_sequence_gets_a_command_outside_the_limits_or_a_nan_through(cfg, kind, backend, data):
    """Healthy cycles on a running clock mixed with arbitrary ones (NaN, inf, None, time jumps, any telemetry)."""
    clock_s = 0.0
    sequence = []
    for _ in range(data.draw(st.integers(1, 25), label="cycles")):
        if data.draw(st.sampled_from([True] * 3 + [False]), label="healthy"):
            clock_s += data.draw(st.floats(0, 0.3), label="dt")
            sequence.append(data.draw(healthy_inputs(clock_s), label="cycle"))
        else:
            sequence.append(data.draw(chaotic_inputs, label="cycle"))
    s = SafetyLayer(cfg, kind=kind, backend=backend, corridor=RouteCorridor(PATH_XY), route_end_m=100.0,
                    route_start_m=0.0)
    reverse = data.draw(st.booleans(), label="reverse")
    s.set_reverse(reverse)
    back, ahead = (cfg.max_forward_m_s, cfg.max_backward_m_s) if reverse else \
        (cfg.max_backward_m_s, cfg.max_forward_m_s)
    piloted = False
    flown = 0
    yaw_max = math.radians(cfg.max_yaw_rate_deg_s)
    for step in sequence:
        d = s.step(step)
        c = d.command
        values = (c.forward_m_s, c.right_m_s, c.down_m_s, c.yaw_rate_rad_s)
        assert all(isinstance(v, float) and math.isfinite(v) for v in values)
        assert -back <= c.forward_m_s <= ahead
        assert abs(c.right_m_s) <= cfg.max_lateral_m_s
        assert abs(c.down_m_s) <= cfg.max_vertical_m_s
        assert abs(c.yaw_rate_rad_s) <= yaw_max + 1e-12
        if kind == "ground":
            assert c.down_m_s == 0.0
        if d.action is not SafetyAction.FLY:
            assert c == VelocityCommand.zero()
        else:  # flying needs a finite command from the controller
            flown += 1
            assert step.command is not None
            assert all(math.isfinite(v) for v in step.command.as_array())
        piloted = piloted or (step.telemetry is not None and step.telemetry.pilot_override)
        if piloted:
            assert d.action is SafetyAction.PILOT
    event("some cycles flown" if flown else "no cycle flown")  # --hypothesis-show-statistics: the FLY path is hit
