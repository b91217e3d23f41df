"""Bad input met on the way, through the real CLI: a route a teach left empty, a time limit below zero, and other
libraries' INFO logging kept out of what a user sees unless asked (-v)."""

from __future__ import annotations

import pytest

from tnr_air.exit_codes import Exit
from tnr_air.route.synthetic import write_synthetic_route
from vehicle_helpers import run_cli


@pytest.fixture(scope="module")
def empty_route(tmp_path_factory):
    """What a teach that stopped before its first node leaves: a valid route file with 0 nodes, made for the
    simulator's default setup (so that nothing but its emptiness is wrong with it)."""
    from tnr_air.config import load_config
    from tnr_air.demo import sim_config
    from tnr_air.features import create_extractor
    from tnr_air.route import RouteMetadata, RouteWriter
    from tnr_air.sim.scenario import load_scenario

    cfg = sim_config(load_scenario("default"), load_config(None))
    path = tmp_path_factory.mktemp("empty") / "empty.db"
    meta = RouteMetadata.from_setup(cfg, create_extractor(cfg.features), odometry_source=cfg.odometry.source)
    RouteWriter.create(path, meta, cfg.route.storage).close(complete=False)
    return path


def test_repeat_on_a_route_with_no_nodes_is_a_clear_usage_error(empty_route, tmp_path):
    proc = run_cli("repeat", "--vehicle", "sim", "--route", empty_route, "--max-seconds", "5", "--log",
                   tmp_path / "x.mcap", timeout=120)
    assert proc.returncode == Exit.USAGE, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert f"{empty_route}: the route holds 0 nodes" in proc.stderr and "teach it again" in proc.stderr
    assert "sim: connected" not in proc.stderr  # refused before anything connected
    assert not (tmp_path / "x.mcap").exists()


def test_route_info_and_verify_say_an_empty_route_cannot_be_repeated(empty_route):
    info = run_cli("route", "info", empty_route)
    assert info.returncode == 0 and "Traceback" not in info.stderr, info.stderr
    assert "cannot be repeated" in info.stdout
    verify = run_cli("route", "verify", empty_route)
    assert verify.returncode == 0 and "Traceback" not in verify.stderr, verify.stderr
    assert "cannot be repeated: it holds 0 node(s)" in verify.stdout


@pytest.mark.parametrize("command", ["teach", "repeat"])
@pytest.mark.parametrize("limit", ["-3", "0", "nan", "soon"])
def test_a_time_limit_must_be_above_zero(command, limit, tmp_path, capsys):
    from tnr_air.cli import main

    with pytest.raises(SystemExit) as stop:
        main([command, "--vehicle", "sim", "--route", str(tmp_path / "r.db"), f"--max-seconds={limit}"])
    assert stop.value.code == Exit.USAGE
    err = capsys.readouterr().err
    assert "argument --max-seconds" in err and limit in err
    assert not (tmp_path / "r.db").exists()


def test_other_libraries_info_logging_shows_only_with_verbose(tmp_path):
    """faiss's loader reports at INFO the builds it did not find ("Could not load library with AVX512 support due
    to: ModuleNotFoundError(...)"), which reads as an error; tnr-air's own INFO messages stay."""
    route = tmp_path / "lap.db"
    write_synthetic_route(route, nodes=8, keypoints=64)
    quiet = run_cli("route", "upgrade", route)  # learns the VLAD vocabulary: faiss is loaded
    assert quiet.returncode == 0, quiet.stderr
    assert "faiss" not in quiet.stderr, quiet.stderr
    assert "INFO tnr_air.route.upgrade" in quiet.stderr  # tnr-air still says what it does
    write_synthetic_route(route := tmp_path / "lap2.db", nodes=8, keypoints=64)
    verbose = run_cli("-v", "route", "upgrade", route)
    assert verbose.returncode == 0, verbose.stderr
    assert "INFO faiss.loader" in verbose.stderr
