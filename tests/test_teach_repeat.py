"""Teach and repeat end to end in the simulator, through the real loops, route file and flight log."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tnr_air.cli import main
from tnr_air.config import replace
from tnr_air.demo import RepeatCase, repeat_case
from tnr_air.flightlog import read_flight_log
from tnr_air.route import RouteError, RouteMap, RouteMetadata


@pytest.fixture(scope="module")
def short_scenario(short_taught_route):
    return short_taught_route[0]  # 15 m straight, 90 deg turn


@pytest.fixture(scope="module")
def taught(short_taught_route):
    _, cfg, path, xy, info = short_taught_route
    return cfg, path, xy, info


def test_teach_records_a_complete_route_denser_in_turns(taught):
    cfg, path, xy, info = taught
    assert info["completed"]
    with RouteMap.open(path) as route:
        assert route.complete and len(route) == info["nodes"] >= 8
        d = route.distances
        spacing = np.diff(d)
        yaw = route.poses()[:, 3]
        turning = np.abs(np.diff(np.unwrap(yaw))) > 0.05
        assert spacing[turning].mean() < 0.6 * spacing[~turning].mean()
        assert abs(d[-1] - info["length_m"]) < 1e-6
        assert len(route.commands()) > 100
        f = route.features(0)
        assert len(f) > 100 and f.dim == 64
    # the route ends where the flight ended (a final node), not at the last spaced node
    assert np.linalg.norm(xy[-1] - xy[-2]) < 0.2


def test_repeat_follows_the_taught_path(taught, short_scenario, tmp_path, capsys):
    """From 0.3 m right of the path: the lateral offset is measured as such and flown out sideways (a correction
    with the wrong sign would push the vehicle away until the geofence lands it)."""
    cfg, path, xy, _ = taught
    log = tmp_path / "repeat.mcap"
    row = repeat_case(short_scenario, cfg, path, xy, RepeatCase("shifted", lateral_m=0.3), log_path=log)
    assert row["completed"], row["reason"]
    assert row["mean_dev_cm"] < 12 and row["max_dev_cm"] < 40
    assert row["converge_m"] is not None and row["converge_m"] < 5.0  # within 10 cm of the path within 5 m
    data = read_flight_log(log)
    steps = data["steps"]
    modes = [s["mode"] for s in steps]
    assert "tracking" in modes and data["route"] is not None
    assert len(data["images"]) > 5
    first = [s for s in steps if s["lateral_usable"]][:5]  # starting right of the path: seen so, strafing left
    assert first and all(s["lateral_m"] > 0.08 and s["right_m_s"] < -0.05 for s in first), first
    assert all(s["lateral_std_m"] > 0 and s["lateral_drift_std_m_s"] > 0 for s in steps if s["lateral_m"] is not None)
    capsys.readouterr()
    assert main(["report", str(log), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "repeat_report.png").stat().st_size > 10_000
    assert "lateral offset: measured in" in capsys.readouterr().out


def test_lateral_offset_from_the_taught_images(taught, short_scenario):
    """Views rendered beside taught nodes, also ahead of them and turned: the offset comes out with its sign and
    size, told apart from the heading error."""
    from tnr_air.features import create_extractor
    from tnr_air.localize.lateral import LateralEstimator, measure_offset
    from tnr_air.values import Pose
    from tnr_air.vehicles.sim import SimVehicle
    from tnr_air.vpr.hos import HistogramOfShifts

    cfg, path, _, _ = taught
    extractor = create_extractor(cfg.features)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor))
    with RouteMap.open(path) as route, SimVehicle(short_scenario) as sim:
        lateral = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
        nodes = [i for i, d in enumerate(route.distances) if 3.0 < d < 12.0][::3]
        assert len(nodes) >= 2
        for k in nodes:
            structure = lateral.structure(k)
            assert structure is not None and len(structure) > 50
            x, y, z, yaw = route.poses()[k]
            z -= short_scenario.start.altitude_m  # odometry starts at the height the flight took off to
            for offset_m, turn_rad in ((0.3, 0.05), (-0.2, -0.05), (0.0, 0.08)):
                pose = Pose(x, y, z, yaw).moved(forward_m=0.3, right_m=offset_m, yaw_rad=turn_rad)
                m = measure_offset(extractor.extract(sim.render(pose)), route.features(k), structure, lateral.K, hos,
                                   cfg.lateral)
                assert m is not None
                assert m.lateral_m == pytest.approx(offset_m, abs=0.06)
                assert m.heading_rad == pytest.approx(turn_rad, abs=0.01)
                assert 0 < m.std_m < 0.05


def test_cli_repeat_reverse_flies_the_route_back_to_its_start(taught, short_scenario, tmp_path):
    """`tnr-air repeat --vehicle sim --reverse` from the end of the taught route: tail first back to the start."""
    import yaml

    from tnr_air.config import to_dict
    from tnr_air.eval.path import PathRef

    cfg, path, xy, _ = taught
    scenario_file = tmp_path / "short.yaml"
    scenario_file.write_text(yaml.safe_dump(json.loads(json.dumps(to_dict(short_scenario)))))
    log = tmp_path / "back.mcap"
    rc = main(["repeat", "--vehicle", "sim", "--scenario", str(scenario_file), "--route", str(path), "--reverse",
               "--start", "end", "--log", str(log), "--max-seconds", "90", "--no-learn"])  # the route is shared
    assert rc == 0
    steps = read_flight_log(log)["steps"]
    assert all(s["reverse"] for s in steps)
    flying = [s for s in steps if s["action"] == "fly"]
    assert len(flying) > 50 and np.mean([s["forward_m_s"] < 0 for s in flying]) > 0.9  # tail first
    assert steps[-1]["reasons"][-1].startswith("end of the route (back at its start)")
    ref = PathRef(xy)
    assert np.linalg.norm(np.array(steps[-1]["true_pose"][:2]) - ref.xy[0]) < 1.5
    tracking = [s for s in steps if s["mode"] == "tracking"]
    assert np.mean([ref.project(s["true_pose"][:2])[0] for s in tracking]) < 0.2


def test_route_from_another_extractor_is_refused(taught):
    cfg, path, _, _ = taught
    from tnr_air.features import create_extractor

    other = replace(cfg, features=replace(cfg.features, extractor="sift"))
    with pytest.raises(RouteError, match="extractor"):
        RouteMap.open(path, expect=RouteMetadata.from_setup(other, create_extractor(other.features)))


def test_killed_teaching_process_leaves_a_readable_route(tmp_path):
    route = tmp_path / "killed.db"
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE")
    proc = subprocess.Popen([sys.executable, "-m", "tnr_air.cli", "teach", "--vehicle", "sim", "--route", str(route)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + 90
        nodes = 0
        while time.monotonic() < deadline and nodes < 4:
            time.sleep(0.5)
            if route.exists():
                try:
                    with RouteMap.open(route) as m:
                        nodes = len(m)
                except RouteError:
                    pass
        assert nodes >= 4, "teaching did not record 4 nodes in time"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with RouteMap.open(route) as m:
        assert len(m) >= nodes and not m.complete
        for i in range(len(m)):
            assert len(m.features(i)) > 0
    assert main(["route", "verify", str(route)]) == 0


def test_demo_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--quick", "--out", str(out), "--json", str(tmp_path / "demo.json")])
    text = capsys.readouterr().out
    assert "mean dev cm" in text
    rows = json.loads((tmp_path / "demo.json").read_text())
    assert [r["scenario"] for r in rows] == ["normal start", "0.3 m shifted start", "start in the middle", "night",
                                             "return"]
    assert set(rows[0]) == {"scenario", "method", "completed", "mean_dev_cm", "max_dev_cm", "loop_hz"}
    assert all(r["completed"] for r in rows), rows
    assert rc == 0
    for name in ("top_view.png", "deviation.png", "localisation.png"):
        assert (out / name).stat().st_size > 10_000
    assert "| night | yes |" in (out / "report.md").read_text()


def test_odometry_alignment_maps_odometry_into_the_route_frame():
    import math

    from tnr_air.repeat import OdometryAlignment

    # a straight route heading east from (10, 5); odometry starts at its own origin, turned 30 degrees
    d = np.linspace(0, 20, 11)
    nodes = np.stack([np.full(11, 10.0), 5.0 + d, np.zeros(11), np.full(11, math.pi / 2)], axis=1)
    align = OdometryAlignment(d, nodes, min_span_m=4.0)
    rot = math.radians(30)

    def odo(s):  # where odometry says the vehicle is after s metres along the route
        return (s * math.cos(rot), s * math.sin(rot))

    assert align.position(False, 0.0, odo(0.0)) is None  # not tracking yet: no position
    out = [align.position(True, s, odo(s)) for s in np.arange(0.0, 8.0, 0.5)]
    assert out[0] is None  # too short a stretch to fit a rotation
    assert out[-1] == pytest.approx((10.0, 12.5), abs=1e-6)
    # the vehicle leaves the route (odometry goes one way, the localisation says it is still on the route):
    # the aligned position moves away, and the geofence sees it
    away = align.position(False, 7.5, (7.5 * math.cos(rot) - 6 * math.sin(rot), 7.5 * math.sin(rot) + 6 * math.cos(rot)))
    assert np.hypot(away[0] - 10.0, away[1] - 12.5) == pytest.approx(6.0, abs=1e-6)


def test_odometry_alignment_is_not_bent_by_an_estimate_that_drifts_while_the_vehicle_hovers():
    """PX4 SITL: the repeat hovered at the start for 55 s while its estimate crept along the route, then flew; at
    the route's turn the geofence fired. Hovering adds no pairs, so the fit stays on the flown ones."""
    from tnr_air.control.geofence import RouteCorridor
    from tnr_air.repeat import OdometryAlignment

    xy = np.array([(i * 0.5, 0.0) for i in range(21)] + [(10.0, j * 0.5) for j in range(1, 31)])  # a right turn
    d = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    align = OdometryAlignment(d, np.c_[xy, np.zeros((len(xy), 2))])
    corridor = RouteCorridor(xy)
    rng = np.random.default_rng(0)
    for k in range(550):  # hovering at the start, the estimate creeping 6 m on odometry noise
        align.position(True, 6.0 * k / 550, rng.normal(0, 0.03, 2))
    offsets = []
    for s in np.arange(0.0, 24.0, 0.1):  # then the route, flown exactly, with the estimate right
        q = align.position(True, s, (np.interp(s, d, xy[:, 0]), np.interp(s, d, xy[:, 1])))
        if q is not None:
            offsets.append(corridor.distance_m(*q))
    assert max(offsets) < 1.0
