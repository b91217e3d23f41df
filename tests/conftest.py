"""Test-suite settings: passive OpenMP waiting before torch loads (busy-waiting stalls a 2-core machine)."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("MPLBACKEND", "Agg")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session", autouse=True)
def _torch_threads():
    try:
        import torch
    except ImportError:
        yield
        return
    torch.set_num_threads(2)
    yield


@pytest.fixture(scope="session")
def grief_dir():
    d = SHARED_DATA / "grief-seasons"
    if not (d / "season_00").is_dir() or not (d / "season_01" / "displacements.txt").is_file():
        pytest.skip("grief-seasons evaluation data not present (../shared/data/grief-seasons)")
    return d


@pytest.fixture(scope="session")
def short_taught_route(tmp_path_factory):
    """The default scenario's first straight and turn (15 m, a 90 deg turn), taught once in its own world for
    every test that repeats it (they only read the route): (scenario, cfg, route path, true taught path,
    teach summary)."""
    import dataclasses

    from tnr_air.demo import sim_config, teach_route
    from tnr_air.sim.scenario import load_scenario

    base = load_scenario("default")
    scenario = dataclasses.replace(base, route=base.route[:3], control_period_s=0.1)
    cfg = sim_config(scenario)
    # the tests that share this route only read it: their repeats learn nothing into it (tests of learning copy it)
    cfg = dataclasses.replace(cfg, experiences=dataclasses.replace(cfg.experiences, learn=False))
    path = tmp_path_factory.mktemp("short_route") / "route.db"
    xy, info = teach_route(scenario, cfg, path)
    return scenario, cfg, path, xy, info
