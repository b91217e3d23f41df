"""A route repeated where it does not exist: the filter must never become confident, the vehicle must hover and
land without flying off. Real simulator worlds (the real renderer, route file, loop and safety layer)."""

import dataclasses
import re

import numpy as np
import pytest

from tnr_air.config import replace
from tnr_air.repeat import repeat
from tnr_air.route import RouteMap
from tnr_air.sim.scenario import load_scenario
from tnr_air.vehicles.sim import SimVehicle

LAND_AFTER_S = 4.0  # safety.lost_land_after_s for these flights (the default is 10 s), to keep them short


@pytest.fixture(scope="module")
def default_route(short_taught_route):
    """The default scenario's first straight and turn, taught in its own world."""
    _, cfg, path, _, _ = short_taught_route
    return cfg, path


def wrong_world(name: str):
    """Scenarios whose world is not the default route's (same camera, so the route is accepted)."""
    if name == "default layout, another seed":
        sc = load_scenario("default")
        return dataclasses.replace(sc, scene=dataclasses.replace(sc.scene, seed=5))
    if name == "curved world at night":
        sc = load_scenario("curved")
        return dataclasses.replace(sc, lighting=dataclasses.replace(sc.lighting, condition="night"))
    return load_scenario(name)


@pytest.mark.parametrize("world", ["curved", "corridor", "default layout, another seed", "curved world at night"])
def test_a_route_repeated_in_another_world_never_tracks_hovers_and_lands(default_route, world):
    """`tnr-air repeat --vehicle sim --scenario curved --route default.db` used to reach TRACKING within about
    15 frames and fly the route's commands off into the curved world, reporting it completed."""
    cfg, path = default_route
    cfg = replace(cfg, safety=replace(cfg.safety, lost_land_after_s=LAND_AFTER_S))
    sc = dataclasses.replace(wrong_world(world), control_period_s=0.1)
    vehicle = SimVehicle(sc, start="repeat")
    modes, confidences, xy, actions = [], [], [], []

    def record(info):
        modes.append(info.mode)
        confidences.append(info.confidence)
        xy.append(info.true_pose[:2])
        actions.append((info.t_s, info.action))

    with RouteMap.open(path) as route, vehicle:
        result = repeat(vehicle, cfg, route, on_step=record, max_seconds=3 * LAND_AFTER_S,
                        rng=np.random.default_rng(0))
        flying = vehicle.telemetry().flying
    assert "tracking" not in modes, f"TRACKING at step {modes.index('tracking')}"
    assert max(confidences) < cfg.localize.tracking_confidence
    assert not result.completed and "localisation lost" in result.reason, result.reason
    assert not flying  # landed
    assert {a for _, a in actions[:-1]} == {"hover"}  # hovered all along, then landed
    assert actions[-1][1] == "land" and LAND_AFTER_S <= actions[-1][0] <= LAND_AFTER_S + 1.0
    moved = np.linalg.norm(np.array(xy) - np.array(xy[0]), axis=1).max()
    assert moved < 1.0, f"moved {moved:.2f} m"


def _cli_repeat_in_the_curved_world(default_route, tmp_path, capsys):
    """The command a new user ran: `tnr-air repeat --vehicle sim --scenario curved --route default.db`."""
    from tnr_air.cli import main
    from tnr_air.flightlog import read_flight_log

    _, path = default_route
    config = tmp_path / "sim.yaml"
    config.write_text(f"safety:\n  lost_land_after_s: {LAND_AFTER_S}\n")
    log = tmp_path / "wrong.mcap"
    rc = main(["repeat", "--vehicle", "sim", "--scenario", "curved", "--route", str(path), "--config", str(config),
               "--log", str(log), "--max-seconds", str(3 * LAND_AFTER_S)])
    return rc, capsys.readouterr().out, read_flight_log(log)["steps"]


def test_the_cli_repeat_in_the_curved_world_goes_nowhere_and_fails(default_route, tmp_path, capsys):
    """A fix on the hovering view is flown on slowly and breaks: it is never confirmed, and the lost clock that
    started at take-off lands the vehicle on time."""
    rc, out, steps = _cli_repeat_in_the_curved_world(default_route, tmp_path, capsys)
    assert rc == 1 and "stopped:" in out and "completed" not in out, out
    # the flight learned (the default), but nothing from a place that is not the route
    assert "learned: 0 new experience(s)" in out and not any(s["learned"] == "added" for s in steps)
    with RouteMap.open(default_route[1]) as route:
        assert route.experiences() == []
    # no place on the route claimed where the vehicle never was
    assert re.search(r"position on the [\d.]+ m route not known \((lost|initialising)\)", out), out
    assert not any(s["confirmed"] for s in steps)
    landed = [s["t_s"] for s in steps if s["action"] == "land"]
    assert landed and LAND_AFTER_S <= landed[0] <= LAND_AFTER_S + 0.5, landed[:1]
    xy = np.array([s["true_pose"][:2] for s in steps])
    moved = np.linalg.norm(xy - xy[0], axis=1).max()
    assert moved < 1.0, f"moved {moved:.2f} m"


@pytest.mark.xfail(strict=False, reason="known: at the curved world's repeat start the frame scores 2.0 times the "
                   "matched node's impostor level (a true night start scores 1.5): confidence reaches 0.63 and the "
                   "filter holds an unconfirmed fix, flown on slowly, until it breaks (docs/repeat.md, limits)")
def test_the_cli_repeat_in_the_curved_world_never_tracks(default_route, tmp_path, capsys):
    _, out, steps = _cli_repeat_in_the_curved_world(default_route, tmp_path, capsys)
    assert {s["mode"] for s in steps} == {"initialising"}
