"""The repeat loop at camera rate: the lateral fit and the extraction beside the loop never act on a stale frame,
and the loop fits fewer frames when its steps take longer than its period."""

import dataclasses

import numpy as np
import pytest

from tnr_air.config import FeaturesConfig
from tnr_air.demo import RepeatCase, repeat_case
from tnr_air.extract_ahead import ExtractAhead
from tnr_air.features import create_extractor
from tnr_air.repeat import LateralFit
from tnr_air.sim.scenario import FaultConfig, FaultEvent
from tnr_air.values import Frame


@pytest.mark.parametrize("extract_ahead", ["auto", "always"])
def test_a_step_never_acts_on_a_frame_older_than_the_safety_layer_allows(short_taught_route, extract_ahead):
    """The camera stops for 2.5 s mid-route (the last frame is returned again): no step steers by it, nor by a
    lateral fit of it, once it is older than safety.frame_timeout_s; before and after, the vehicle flies.
    Extracting ahead always, every step acts on the frame before the newest, and the safety layer judges that
    one: its age is at least a step."""
    scenario, cfg, path, xy, _ = short_taught_route
    cfg = dataclasses.replace(cfg, features=dataclasses.replace(cfg.features, extract_ahead=extract_ahead))
    limit = cfg.safety.frame_timeout_s
    stalled = dataclasses.replace(scenario, faults=FaultConfig(events=(FaultEvent("drop", 6.0, 2.5),)))
    steps = []
    repeat_case(stalled, cfg, path, xy, RepeatCase("normal start"), on_step=steps.append)
    assert steps, "the repeat ran"
    acting = [i for i in steps if i.frame is not None]  # steps that acted on a frame new to them
    if extract_ahead == "always":
        assert min(i.frame_age_s for i in acting) >= scenario.control_period_s - 1e-6
    else:  # in a simulation auto extracts in the loop: the frame rendered this step
        assert min(i.frame_age_s for i in acting) == 0
    # extracting ahead, the very first step has no frame to act on yet
    assert all(i.frame_age_s is not None for i in steps[1:])
    stale = [i for i in steps if i.frame_age_s is not None and i.frame_age_s > limit]
    fresh = [i for i in steps if i.frame_age_s is not None and i.frame_age_s <= limit]
    assert len(stale) >= 5, "the stall outlasted the frame timeout"
    for i in stale:  # the safety layer holds the vehicle: zero velocity, whatever the loop computed
        assert i.action != "fly" and i.command.forward_m_s == 0 and i.command.right_m_s == 0, i.record()
        assert any("camera frame" in r for r in i.reasons)
    assert any(i.action == "fly" and i.command.forward_m_s > 0 for i in fresh)
    lateral_used = [i for i in steps if i.lateral_frame_age_s is not None]
    assert lateral_used, "the lateral offset was fitted and used"
    assert max(i.lateral_frame_age_s for i in lateral_used) <= limit
    # the fit of a frame from before the stall is not used once that frame is too old
    assert any(i.lateral is not None and "s old" in i.lateral.status for i in stale)


class _Estimator:
    """Stands in for the estimator in the loop-rate rule, which never calls it."""

    def nodes_needed(self, node):
        return range(0)


@pytest.mark.parametrize("step_s, every", [(0.03, 1), (0.07, 2), (0.12, 3), (0.5, 4)])
def test_a_slow_step_fits_the_lateral_offset_on_fewer_frames(step_s, every):
    fit = LateralFit(_Estimator(), route=None, max_age_s=1.0, period_s=0.05)
    try:
        for _ in range(60):
            fit.note_step(step_s)
        assert fit.every == every
        for _ in range(60):  # back to a fast step: every frame again
            fit.note_step(0.02)
        assert fit.every == 1
    finally:
        fit.close()


def test_in_a_simulation_the_loop_rate_changes_nothing():
    """A simulated world waits for the loop: the fit stays on every frame however slow the step."""
    fit = LateralFit(_Estimator(), route=None, max_age_s=1.0, period_s=0.05, adapt=False)
    try:
        for _ in range(30):
            fit.note_step(0.5)
        assert fit.every == 1
    finally:
        fit.close()


def _frames(n: int) -> list[Frame]:
    rng = np.random.default_rng(3)
    return [Frame(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), float(k), k) for k in range(n)]


def _same(a, b) -> bool:
    return np.array_equal(a.keypoints, b.keypoints) and np.array_equal(a.descriptors, b.descriptors)


def test_extracting_ahead_acts_on_every_frame_whole_and_in_order():
    """Ahead, step k returns frame k-1 with its own features (those the extractor gives it in the loop);
    from ahead back to the loop the handed-over frame is acted on and the new one dropped; from the loop to
    ahead the first step has nothing to act on."""
    extractor = create_extractor(FeaturesConfig(extractor="orb", max_keypoints=200))
    frames = _frames(8)
    truth = [extractor.extract(f.image) for f in frames]
    ahead = ExtractAhead(extractor, "always", threads=2)
    try:
        got = [ahead.step(f, ahead=True) for f in frames[:4]]
        assert got[0][0] is None and got[0][1] is None
        for k in range(1, 4):
            assert got[k][0] is frames[k - 1] and _same(got[k][1], truth[k - 1])
        assert ahead.step(None, ahead=True)[0] is frames[3]  # no new frame: the handed-over one still comes
        assert ahead.step(None, ahead=True)[0] is None
        ahead.step(frames[4], ahead=True)
        acted, feats, _ = ahead.step(frames[5], ahead=False)  # back to the loop: frame 4 acted on, 5 dropped
        assert acted is frames[4] and _same(feats, truth[4])
        acted, feats, _ = ahead.step(frames[6], ahead=False)  # in the loop: the new frame itself
        assert acted is frames[6] and _same(feats, truth[6]) and not ahead.ahead_last
        assert ahead.step(frames[7], ahead=True)[0] is None  # to ahead: nothing yet
        assert ahead.step(None, ahead=True)[0] is frames[7] and ahead.ahead_last
    finally:
        ahead.close()


def test_auto_extracts_ahead_only_in_real_time_while_not_tracking_and_never_on_one_thread():
    extractor = create_extractor(FeaturesConfig(extractor="orb", max_keypoints=50))
    two, one = ExtractAhead(extractor, "auto", threads=2), ExtractAhead(extractor, "auto", threads=1)
    off = ExtractAhead(extractor, "off", threads=2)
    simulated = ExtractAhead(extractor, "auto", threads=2, real_time=False)
    forced = ExtractAhead(extractor, "always", threads=1, real_time=False)
    try:
        assert two.wanted(tracking=False) and not two.wanted(tracking=True)
        assert not one.wanted(tracking=False) and not off.wanted(tracking=False)
        assert not simulated.wanted(tracking=False)
        assert forced.wanted(tracking=True)
    finally:
        for a in (two, one, off, simulated, forced):
            a.close()


def test_an_extraction_error_reaches_the_loop():
    """A frame the extractor refuses raises in the loop's step, as it would extracting in the loop."""
    extractor = create_extractor(FeaturesConfig(extractor="orb", max_keypoints=50))
    ahead = ExtractAhead(extractor, "always", threads=2)
    try:
        ahead.step(Frame(np.zeros((4, 4, 7), np.uint8), 0.0, 0), ahead=True)  # not an image
        with pytest.raises(Exception):
            ahead.step(None, ahead=True)
    finally:
        ahead.close()
