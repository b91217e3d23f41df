"""The repeat loop at camera rate: the lateral fit beside the loop never acts on a stale frame, and the loop fits
fewer frames when its steps take longer than its period."""

import dataclasses

import pytest

from tnr_air.demo import RepeatCase, repeat_case
from tnr_air.repeat import LateralFit
from tnr_air.sim.scenario import FaultConfig, FaultEvent


def test_a_step_never_acts_on_a_frame_older_than_the_safety_layer_allows(short_taught_route):
    """The camera stops for 2.5 s mid-route (the last frame is returned again): no step steers by it, nor by a
    lateral fit of it, once it is older than safety.frame_timeout_s; before and after, the vehicle flies."""
    scenario, cfg, path, xy, _ = short_taught_route
    limit = cfg.safety.frame_timeout_s
    stalled = dataclasses.replace(scenario, faults=FaultConfig(events=(FaultEvent("drop", 6.0, 2.5),)))
    steps = []
    repeat_case(stalled, cfg, path, xy, RepeatCase("normal start"), on_step=steps.append)
    assert steps, "the repeat ran"
    stale = [i for i in steps if i.frame_age_s > limit]
    fresh = [i for i in steps if i.frame_age_s <= limit]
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
