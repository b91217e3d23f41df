"""The camera-latency measurement (tnr_air/vehicles/latency.py) on the simulator's rendered world, with the
timing a loaded companion computer gives: telemetry that arrives in bursts and frames with jittered stamps."""

import math

import numpy as np
import pytest

from tnr_air.values import Pose
from tnr_air.vehicles.latency import measure_latency
from tnr_air.vehicles.sim import sim_frame_source

HFOV_DEG = 82.6
WIDTH = 160


def yaw_at(t: float) -> float:
    """The preflight check's yaw steps: left 2 s, still 1 s, right 2 s, then still (climbing)."""
    rate = math.radians(20.0)
    if t < 1.0:
        return 0.0
    if t < 3.0:
        return -rate * (t - 1.0)
    if t < 4.0:
        return -2 * rate
    if t < 6.0:
        return -2 * rate + rate * (t - 4.0)
    return 0.0


@pytest.fixture(scope="module")
def render():
    return sim_frame_source()


@pytest.mark.parametrize("lag_s", [0.0, 0.4, 1.2])
def test_lag_is_found_under_bursty_telemetry_and_jittered_frames(render, lag_s):
    rng = np.random.default_rng(3)
    frames = []
    t = 0.0
    while t < 10.0:
        shown = t - lag_s  # the picture shows the vehicle as it was lag_s ago
        image = render(Pose(0.0, 0.0, -1.5, yaw_at(max(0.0, shown))))
        small = image[:, ::3][:120]  # about WIDTH wide
        frames.append((t + rng.uniform(0.0, 0.04), small))
        t += 1 / 11.0
    yaws = []
    t = 0.0
    while t < 10.0:  # ATTITUDE at 20 Hz, read in bursts of four a few ms apart
        for i in range(4):
            yaws.append((t + 0.2 + 0.002 * i, yaw_at(t + 0.05 * i)))
        t += 0.2
    fx = (WIDTH / 2) / math.tan(math.radians(HFOV_DEG / 2))
    m = measure_latency(frames, yaws, fx)
    assert m is not None
    assert m.correlation > 0.9
    # the telemetry's bursts are stamped on arrival, 0.2 s after the first of their samples
    assert m.latency_s == pytest.approx(lag_s - 0.1, abs=0.15)


def test_no_yawing_gives_no_measurement(render):
    image = render(Pose(0.0, 0.0, -1.5, 0.0))[:, ::3][:120]
    frames = [(i / 11.0, image) for i in range(110)]
    yaws = [(i / 20.0, 0.0) for i in range(200)]
    assert measure_latency(frames, yaws, 100.0) is None
