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
