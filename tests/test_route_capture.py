"""Capture policy: denser nodes in turns than on straights, turns on the spot, image-shift trigger."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tnr_air.config import CaptureConfig
from tnr_air.route import CapturePolicy, CaptureSample


def _trajectory(step_m=0.05, speed_m_s=1.0):
    """20 m straight, a 90 degree right turn of radius 3 m, 20 m straight: (distance, yaw, time, in_turn)."""
    turn_len = 3.0 * math.pi / 2
    total = 20 + turn_len + 20
    for d in np.arange(0, total + 1e-9, step_m):
        if d < 20:
            yaw, in_turn = 0.0, False
        elif d < 20 + turn_len:
            yaw, in_turn = (d - 20) / 3.0, True
        else:
            yaw, in_turn = math.pi / 2, False
        yield float(d), yaw, float(d / speed_m_s), in_turn


def _spacings(cfg):
    policy = CapturePolicy(cfg)
    nodes = []
    for d, yaw, t, in_turn in _trajectory():
        if policy.update(CaptureSample(d, yaw, t)).capture:
            nodes.append((d, in_turn))
    d = np.array([n[0] for n in nodes])
    turn = np.array([n[1] for n in nodes])
    gaps = np.diff(d)
    return gaps[turn[1:] & turn[:-1]], gaps[~turn[1:] & ~turn[:-1]], nodes


def test_denser_in_turns_than_on_straights():
    cfg = CaptureConfig(min_spacing_m=0.5, max_spacing_m=2.0)
    in_turn, straight, nodes = _spacings(cfg)
    assert nodes[0][0] == 0.0  # the first sample is always a node
    assert len(in_turn) >= 4
    assert in_turn.mean() < 0.5 * straight.mean()
    assert in_turn.min() >= cfg.min_spacing_m - 0.051  # never closer than min (up to one sample step)
    assert straight.max() <= cfg.max_spacing_m + 0.051
    assert np.median(straight) == pytest.approx(2.0, abs=0.06)


def test_yaw_rate_alone_also_shrinks_spacing():
    # heading measure made insensitive: only the yaw rate (1/3 rad/s = 19 deg/s) drives the spacing
    cfg = CaptureConfig(min_spacing_m=0.5, max_spacing_m=2.0, turn_heading_change_for_min_deg=1e6,
                        turn_rate_for_min_deg_s=19.0, max_heading_change_deg=None)
    in_turn, straight, _ = _spacings(cfg)
    assert in_turn.mean() < 0.7 * straight.mean()


def test_turn_on_the_spot_captures_by_heading():
    cfg = CaptureConfig(max_heading_change_deg=20.0)
    policy = CapturePolicy(cfg)
    reasons = [policy.update(CaptureSample(5.0, math.radians(a), a * 0.1)).reason for a in range(0, 181)]
    assert reasons[0] == "first"
    assert reasons.count("heading") == 9  # every 20 degrees of a 180 degree turn


def test_heading_wraps_around_pi():
    policy = CapturePolicy(CaptureConfig(max_heading_change_deg=20.0, turn_rate_for_min_deg_s=None))
    policy.update(CaptureSample(0.0, math.radians(175), 0.0))
    # 175 -> -175 degrees is a 10 degree turn, not 350
    assert not policy.update(CaptureSample(0.01, math.radians(-175), 0.1)).capture


def test_image_shift_trigger():
    policy = CapturePolicy(CaptureConfig(max_image_shift_px=40.0))
    assert policy.update(CaptureSample(0.0, 0.0, 0.0)).capture
    assert not policy.update(CaptureSample(0.1, 0.0, 0.1, image_shift_px=10.0)).capture
    d = policy.update(CaptureSample(0.2, 0.0, 0.2, image_shift_px=-45.0))
    assert d.capture and d.reason == "image_shift"


def test_decide_without_capture_keeps_the_last_node():
    policy = CapturePolicy(CaptureConfig(max_spacing_m=1.0, min_spacing_m=1.0))
    s0 = CaptureSample(0.0, 0.0, 0.0)
    policy.mark_captured(s0)
    assert policy.decide(CaptureSample(1.2, 0.0, 1.2)).capture
    # the caller could not capture (no frame): the policy still asks for a node at the next sample
    assert policy.decide(CaptureSample(1.3, 0.0, 1.3)).capture


def test_hovering_keeps_history_bounded():
    policy = CapturePolicy(CaptureConfig())
    for k in range(20000):
        policy.update(CaptureSample(3.0, 0.0, k * 0.05))
    assert len(policy._by_distance) <= 3 and len(policy._by_time) < 20


def test_bad_samples_refused():
    policy = CapturePolicy(CaptureConfig())
    policy.update(CaptureSample(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="distance went backwards"):
        policy.update(CaptureSample(0.5, 0.0, 2.0))
    with pytest.raises(ValueError, match="not finite"):
        policy.update(CaptureSample(2.0, float("nan"), 2.0))
