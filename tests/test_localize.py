"""Particle filter along the route: convergence from a uniform start, black frames, kidnapping, modes, inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tnr_air.config import ConfigError, LocalizeConfig, from_dict
from tnr_air.localize import LocalizationMode, ParticleFilter

STEP_M = 0.25  # true distance flown per frame


def route_distances(n_nodes: int, seed: int = 0) -> np.ndarray:
    """Irregular spacing (0.5 to 2 m), as a capture policy that is denser in turns gives."""
    rng = np.random.default_rng(seed)
    return np.concatenate(([0.0], np.cumsum(rng.uniform(0.5, 2.0, n_nodes - 1))))


class SceneScores:
    """Synthetic place recognition, scores normalised by each node's impostor level as the recogniser gives
    them: about 1 (0.7-1.3) for unrelated places, up to 5 at the true place; a global search (candidates None)
    returns top-K nodes that hold the true neighbourhood and random distractors, some nearly as good."""

    def __init__(self, distances: np.ndarray, rng: np.random.Generator, top_k: int = 10, distractors: int = 4):
        self.d = distances
        self.rng = rng
        self.top_k = top_k
        self.distractors = distractors

    def __call__(self, true_m: float, candidates) -> dict[int, float]:
        if candidates is None:
            near = np.argsort(np.abs(self.d - true_m))[: self.top_k - self.distractors]
            far = self.rng.choice(self.d.size, self.distractors, replace=False)
            candidates = np.concatenate((near, far))
        candidates = np.asarray(candidates, int)
        peak = 4.0 * np.exp(-0.5 * ((self.d[candidates] - true_m) / 1.0) ** 2)
        noise = self.rng.uniform(0.7, 1.3, candidates.size)
        scores = peak + noise
        scores[self.rng.random(candidates.size) < 0.1] += 2.0  # occasional strong distractor
        return {int(i): float(s) for i, s in zip(candidates, scores)}


def fly(pf: ParticleFilter, scores: SceneScores, true_m: float, frames: int, rng: np.random.Generator,
        odometry_scale: float = 1.05, black: bool = False) -> tuple[float, list]:
    """Fly `frames` frames forward; odometry is biased by odometry_scale and noisy. Returns the true distance
    and (true, estimate) per frame."""
    log = []
    end = float(scores.d[-1])
    for _ in range(frames):
        step = min(STEP_M, end - true_m)
        true_m += step
        pf.predict(step * odometry_scale * (1 + rng.normal(0, 0.05)))
        frame = {} if black else scores(true_m, pf.candidate_nodes())
        est = pf.update(frame)
        log.append((true_m, est))
    return true_m, log


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_converges_from_a_uniform_start_at_the_route_start(seed):
    d = route_distances(300, seed)
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(seed + 10))
    assert pf.estimate().mode is LocalizationMode.INITIALISING
    assert pf.candidate_nodes() is None  # global search first
    # the start is uniform over the whole route
    assert pf.particles.min() < d[-1] * 0.05 and pf.particles.max() > d[-1] * 0.95
    true_m, log = fly(pf, SceneScores(d, rng), 0.0, 120, rng)
    errors = [abs(e.distance_m - t) for t, e in log[40:]]
    assert max(errors) < 1.0
    est = log[-1][1]
    assert est.mode is LocalizationMode.TRACKING
    assert est.confidence > 0.6
    assert est.spread_m < 1.0
    assert abs(d[est.node_index] - est.distance_m) <= np.max(np.diff(d)) / 2 + 1e-9


@pytest.mark.parametrize("start_fraction", [0.5, 0.9])
def test_start_in_the_middle_converges(start_fraction):
    d = route_distances(500, 3)
    rng = np.random.default_rng(4)
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(5))
    start = float(d[-1] * start_fraction)
    _, log = fly(pf, SceneScores(d, rng), start, 80, rng)
    assert all(abs(e.distance_m - t) < 1.0 for t, e in log[40:])
    assert log[-1][1].mode is LocalizationMode.TRACKING


def test_black_frames_keep_predicting_without_gaining_confidence_then_reconverge():
    d = route_distances(300, 6)
    rng = np.random.default_rng(7)
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(8))
    scores = SceneScores(d, rng)
    true_m, log = fly(pf, scores, 100.0, 60, rng)
    before = log[-1][1]
    assert before.mode is LocalizationMode.TRACKING and abs(before.distance_m - true_m) < 1.0

    # 40 black frames: empty score maps and maps of zeros carry no information
    odometry_m = 0.0
    confidences = []
    for k in range(40):
        step = STEP_M
        true_m += step
        delta = step * 1.05
        odometry_m += delta
        pf.predict(delta)
        est = pf.update({} if k % 2 else {i: 0.0 for i in range(10)})
        confidences.append(est.confidence)
    # the estimate moved with odometry (the particles were predicted through the stretch) ...
    assert est.distance_m - before.distance_m == pytest.approx(odometry_m, abs=0.6)
    # ... and confidence never rose above where it was (only the spread of the motion noise changes it)
    assert max(confidences) <= before.confidence + 0.02
    assert confidences[-1] < before.confidence

    # good frames again: back within a metre
    true_m, log = fly(pf, scores, true_m, 40, rng)
    assert all(abs(e.distance_m - t) < 1.0 for t, e in log[15:])
    assert log[-1][1].mode is LocalizationMode.TRACKING


def test_long_black_stretch_goes_lost_and_recovers_by_global_search():
    d = route_distances(300, 9)
    rng = np.random.default_rng(10)
    cfg = LocalizeConfig(lost_after_updates=10)
    pf = ParticleFilter(d, cfg, np.random.default_rng(11))
    scores = SceneScores(d, rng)
    true_m, _ = fly(pf, scores, 20.0, 60, rng)
    assert pf.mode is LocalizationMode.TRACKING
    # odometry badly off during a long blind stretch: the cloud spreads, confidence falls, the filter gives up
    true_m, log = fly(pf, scores, true_m, 300, rng, odometry_scale=1.4, black=True)
    assert pf.mode is LocalizationMode.LOST
    assert pf.candidate_nodes() is None  # back to global search
    true_m, log = fly(pf, scores, true_m, 60, rng)
    assert all(abs(e.distance_m - t) < 1.0 for t, e in log[35:])
    assert log[-1][1].mode is LocalizationMode.TRACKING


def test_kidnapped_vehicle_is_detected_and_relocalised():
    """The vehicle is moved 150 m along the route while tracking: the frames stop matching near the estimate,
    agreement and confidence fall, the filter goes LOST, re-seeds and finds the new place."""
    d = route_distances(400, 12)
    rng = np.random.default_rng(13)
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(14))
    scores = SceneScores(d, rng)
    true_m, _ = fly(pf, scores, 30.0, 60, rng)
    assert pf.mode is LocalizationMode.TRACKING
    true_m, log = fly(pf, scores, true_m + 150.0, 150, rng)
    modes = [e.mode for _, e in log]
    assert LocalizationMode.LOST in modes
    assert all(abs(e.distance_m - t) < 1.0 for t, e in log[-20:])
    assert log[-1][1].mode is LocalizationMode.TRACKING


@pytest.mark.parametrize("when", ["first frame", "while tracking"])
def test_one_outlier_frame_does_not_upset_localisation(when):
    """A frame scoring 100 times the usual (say, a close-up full of texture) must not make every later frame look
    like a poor match."""
    d = route_distances(300, 17)
    rng = np.random.default_rng(18)
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(19))
    scores = SceneScores(d, rng)
    true_m = 50.0
    if when == "while tracking":
        true_m, _ = fly(pf, scores, true_m, 60, rng)
        assert pf.mode is LocalizationMode.TRACKING
    frame = scores(true_m, pf.candidate_nodes())
    frame[max(frame, key=frame.get)] *= 100.0
    pf.update(frame)
    true_m, log = fly(pf, scores, true_m, 60, rng)
    assert all(abs(e.distance_m - t) < 1.0 for t, e in log[40:])
    assert all(e.mode is LocalizationMode.TRACKING and e.confidence > 0.6 for _, e in log[40:])


def test_candidate_nodes_are_bounded_and_around_the_estimate_while_tracking():
    d = np.arange(100_000) * 0.1  # dense nodes: the window in metres would hold far more than the cap
    rng = np.random.default_rng(15)
    cfg = LocalizeConfig(candidate_max_nodes=21)
    pf = ParticleFilter(d, cfg, np.random.default_rng(16))
    scores = SceneScores(d, rng)
    true_m, _ = fly(pf, scores, 5000.0, 60, rng)
    assert pf.mode is LocalizationMode.TRACKING
    cands = pf.candidate_nodes()
    est = pf.estimate()
    assert 3 <= len(cands) <= 21
    assert cands == list(range(cands[0], cands[-1] + 1))
    assert est.node_index in cands


def test_candidate_window_always_holds_the_nearest_node_and_its_neighbours():
    d = np.arange(50) * 10.0  # sparse nodes: the +-3 m window alone would hold at most one
    pf = ParticleFilter(d, LocalizeConfig(mode_window_m=5.0, confidence_window_m=5.0), np.random.default_rng(0))
    for _ in range(10):
        pf.update({20: 5.0, 19: 1.0, 21: 1.0})
    assert pf.mode is LocalizationMode.TRACKING
    assert pf.estimate().node_index == 20
    assert {19, 20, 21} <= set(pf.candidate_nodes())


def test_scores_are_interpolated_between_nodes():
    """Two neighbouring nodes scoring equally put the estimate halfway between them."""
    d = np.arange(20) * 2.0
    pf = ParticleFilter(d, LocalizeConfig(particles=4000), np.random.default_rng(1))
    for _ in range(15):
        pf.update({10: 4.0, 11: 4.0})
        pf.predict(0.0)
    assert pf.estimate().distance_m == pytest.approx(21.0, abs=0.3)


def test_unscored_nodes_keep_weights_positive_when_no_particle_is_near_the_scored_nodes():
    d = np.arange(100) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(particles=200, reseed_fraction=0.0, motion_noise_m=0.0),
                        np.random.default_rng(2))
    for _ in range(30):
        pf.update({50: 1e6})
    # move every particle far from node 50, then score only node 50 again
    pf.predict(-45.0)
    before = pf.particles.copy()
    assert abs(before - 50).min() > 2.0
    pf.update({50: 1e6})
    assert np.isfinite(pf.weights).all() and pf.weights.min() > 0
    assert pf.weights.sum() == pytest.approx(1.0)


def test_nodes_captured_on_the_spot_share_a_place_and_the_best_scored_one_is_reported():
    d = np.array([0.0, 1.0, 2.0, 2.0, 2.0, 3.0, 4.0, 5.0])  # nodes 2-4: a turn on the spot
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(3))
    for _ in range(10):
        pf.update({2: 1.5, 3: 4.5, 4: 2.5, 1: 0.5, 5: 0.5})
    est = pf.estimate()
    assert est.distance_m == pytest.approx(2.0, abs=0.3)
    assert est.node_index == 3


def test_estimate_follows_the_heavier_mode_not_the_gap_between_two():
    d = np.arange(200) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(particles=2000, reseed_fraction=0.0), np.random.default_rng(4))
    for _ in range(6):
        pf.update({40: 4.0, 140: 3.8})
    est = pf.estimate()
    assert est.distance_m == pytest.approx(40.0, abs=1.0)
    assert est.confidence < 0.9  # part of the weight sits on the other mode


def test_uninformative_frames_do_not_change_weights():
    d = np.arange(50) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(5))
    pf.update({10: 1.0, 11: 0.5})
    w = pf.weights.copy()
    x = pf.particles.copy()
    for frame in ({}, {3: 0.0}, {3: float("nan")}, {3: -1.0}):
        pf.update(frame)
        np.testing.assert_array_equal(pf.weights, w)
        np.testing.assert_array_equal(pf.particles, x)


@pytest.mark.parametrize("resampler", ["systematic", "stratified"])
def test_resampling_keeps_particle_count_and_resets_weights(resampler):
    d = np.arange(100) * 1.0
    cfg = LocalizeConfig(particles=500, resampler=resampler, resample_ess_fraction=0.9, reseed_fraction=0.0)
    pf = ParticleFilter(d, cfg, np.random.default_rng(6))
    near_before = np.mean(np.abs(pf.particles - 30) < 1.0)
    pf.update({30: 20.0})  # most particles count as impostors: the effective sample size collapses
    assert pf.particles.size == 500
    assert 1.0 / np.sum(pf.weights ** 2) == pytest.approx(500)  # resampled: equal weights
    assert np.mean(np.abs(pf.particles - 30) < 1.0) > 5 * near_before


def test_particles_stay_on_the_route_without_piling_up_at_its_ends():
    d = np.arange(10) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(7))
    pf.predict(100.0)
    assert pf.particles.max() <= 9.0 and pf.particles.min() >= 0.0
    pf.predict(-1000.0)
    assert pf.particles.min() >= 0.0
    # a cloud that knows nothing, moved forward frame by frame, stays spread: the guesses that leave the route
    # are drawn again over it instead of being clipped onto its last node, where they would look like a fix
    pf = ParticleFilter(np.arange(101) * 1.0, LocalizeConfig(), np.random.default_rng(8))
    for _ in range(20):
        pf.predict(1.0)
        pf.update({})
    assert np.mean(pf.particles > 99.0) < 0.05
    assert abs(pf.estimate().distance_m - 100.0) > 3.0


def test_particles_view_is_read_only():
    pf = ParticleFilter(np.arange(10) * 1.0, LocalizeConfig(), np.random.default_rng(8))
    with pytest.raises(ValueError):
        pf.particles[0] = 3.0


@pytest.mark.parametrize("distances, match", [
    ([0.0], "at least 2 nodes"),
    ([0.0, 0.0, 0.0], "zero length"),
    ([0.0, 2.0, 1.0], "must not decrease: node 2"),
    ([0.0, float("nan")], "node 1 has a non-finite"),
    ([[0.0, 1.0]], "one-dimensional"),
])
def test_bad_routes_are_rejected_with_a_clear_error(distances, match):
    with pytest.raises(ValueError, match=match):
        ParticleFilter(distances, LocalizeConfig())


def test_bad_inputs_are_rejected_with_a_clear_error():
    pf = ParticleFilter(np.arange(10) * 1.0, LocalizeConfig(), np.random.default_rng(9))
    with pytest.raises(ValueError, match="delta_m is nan"):
        pf.predict(math.nan)
    with pytest.raises(ValueError, match="node 10 is not on the route"):
        pf.update({10: 1.0})
    with pytest.raises(ValueError, match="not an integer"):
        pf.update({1.5: 1.0})


def test_restart_goes_back_to_a_uniform_cloud():
    d = np.arange(100) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(10))
    for _ in range(10):
        pf.update({50: 5.0, 51: 2.5})
    assert pf.mode is LocalizationMode.TRACKING
    pf.restart()
    assert pf.mode is LocalizationMode.INITIALISING
    assert pf.estimate().confidence == 0.0
    assert pf.particles.std() > 20


def test_a_run_is_reproducible_from_the_filters_generator_alone():
    """filterpy draws the resampling offset from numpy's global generator; the filter seeds it from its own and
    leaves the global state as it was."""
    d = route_distances(200, 31)

    def run(global_seed=None) -> list[float]:
        if global_seed is not None:
            np.random.seed(global_seed)
        rng = np.random.default_rng(32)
        pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(33))
        _, log = fly(pf, SceneScores(d, rng), 10.0, 60, rng)
        return [e.distance_m for _, e in log]

    assert run(1) == run(2)  # the results do not depend on the global state ...
    np.random.seed(3)
    expected = np.random.random()
    np.random.seed(3)
    run()
    assert np.random.random() == expected  # ... and a run leaves it as it was


def test_config_rejects_bad_values_naming_the_key():
    with pytest.raises(ConfigError, match="localize.lost_confidence"):
        from_dict(LocalizeConfig, {"tracking_confidence": 0.3, "lost_confidence": 0.5}, "localize")
    with pytest.raises(ConfigError, match="localize.evidence_score_full"):
        from_dict(LocalizeConfig, {"evidence_score_none": 2.0, "evidence_score_full": 2.0}, "localize")
    with pytest.raises(ConfigError, match="localize.score_floor: unknown key"):
        from_dict(LocalizeConfig, {"score_floor": 0.05}, "localize")
    with pytest.raises(ConfigError, match="localize.resampler"):
        from_dict(LocalizeConfig, {"resampler": "multinomial"}, "localize")
    with pytest.raises(ConfigError, match="localize.reacquire_confidence"):
        from_dict(LocalizeConfig, {"reacquire_confidence": 0.2}, "localize")  # below lost_confidence (0.25)


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(st.tuples(
    st.floats(-50, 50),
    st.dictionaries(st.integers(0, 39), st.floats(allow_nan=True, allow_infinity=True), max_size=12)),
    min_size=1, max_size=30))
def test_any_scores_keep_the_filter_finite_and_on_the_route(frames):
    d = np.concatenate((np.arange(20) * 1.5, 30 + np.arange(20) * 0.5))
    pf = ParticleFilter(d, LocalizeConfig(particles=200), np.random.default_rng(0))
    for delta, scores in frames:
        pf.predict(delta)
        est = pf.update(scores)
        assert math.isfinite(est.distance_m) and d[0] <= est.distance_m <= d[-1]
        assert 0.0 <= est.confidence <= 1.0 and math.isfinite(est.spread_m)
        assert 0 <= est.node_index < d.size
        assert np.isfinite(pf.weights).all() and pf.weights.min() > 0
        assert pf.weights.sum() == pytest.approx(1.0)
        assert pf.particles.min() >= d[0] and pf.particles.max() <= d[-1]
        cands = pf.candidate_nodes()
        assert cands is None or 0 < len(cands) <= pf.cfg.candidate_max_nodes


def test_a_fix_is_confirmed_only_after_flying_on_it():
    d = route_distances(200, 21)
    rng = np.random.default_rng(22)
    pf = ParticleFilter(d, LocalizeConfig(confirm_distance_m=1.0), np.random.default_rng(23))
    scores = SceneScores(d, rng)
    true_m = 40.0
    while pf.mode is not LocalizationMode.TRACKING:  # hovering at the start: one view, frame after frame
        est = pf.update(scores(true_m, pf.candidate_nodes()))
        assert not est.confirmed
    assert not pf.estimate().confirmed
    true_m, log = fly(pf, scores, true_m, 3, rng, odometry_scale=1.0)  # 0.75 m flown
    assert not log[-1][1].confirmed
    true_m, log = fly(pf, scores, true_m, 40, rng, odometry_scale=1.0)
    assert all(e.confirmed and e.mode is LocalizationMode.TRACKING for _, e in log[1:])


def wrong_place_fix(confirm_distance_m: float) -> tuple[int, float]:
    """One view that matches node 30 about twice as well as unrelated images do, seen while hovering (a place that
    looks like the route but is not on it); then the vehicle flies on and the match is gone. Returns the updates
    from the fix to LOST (capped at 200) and the confidence just after."""
    d = np.arange(60) * 1.0
    cfg = LocalizeConfig(confirm_distance_m=confirm_distance_m)
    pf = ParticleFilter(d, cfg, np.random.default_rng(24))
    hover_view = {i: (2.3 if i == 30 else 1.0) for i in range(d.size)}
    for _ in range(200):
        if pf.update(hover_view).mode is LocalizationMode.TRACKING:
            break
    assert pf.mode is LocalizationMode.TRACKING, "the hovering view should give a (wrong) fix"
    for k in range(1, 201):
        pf.predict(0.05)
        est = pf.update({i: 1.0 for i in pf.candidate_nodes()})  # flying on: nothing matches any more
        if est.mode is LocalizationMode.LOST:
            return k, est.confidence
    return 200, pf.estimate().confidence


def test_a_wrong_fix_that_breaks_once_flown_on_is_dropped_at_once():
    """Without confirmation a fix keeps TRACKING for lost_after_updates frames below lost_confidence; a
    provisional one is LOST at the first such frame, and its agreement is forgotten."""
    grace_updates, _ = wrong_place_fix(0.0)
    quick_updates, confidence_after = wrong_place_fix(1.0)
    assert quick_updates + LocalizeConfig().lost_after_updates // 2 < grace_updates
    assert confidence_after == 0.0


def _tracking_filter_with_levels(levels: np.ndarray, at_m: float, seed: int = 30) -> ParticleFilter:
    """A filter on a 1 m spaced route with the given impostor levels, flown into TRACKING at `at_m` on strong
    raw scores (the nodes around it at 4x their level, theirs at 2x)."""
    d = np.arange(levels.size) * 1.0
    pf = ParticleFilter(d, LocalizeConfig(), np.random.default_rng(seed), impostor_levels=levels)
    near = {int(math.floor(at_m)), int(math.ceil(at_m))}
    frame = {i: (4.0 if i in near else 2.0) * levels[i] for i in range(min(near) - 1, max(near) + 2)}
    for _ in range(20):
        pf.update(frame)
        pf.predict(0.0)
    assert pf.mode is LocalizationMode.TRACKING and abs(pf.estimate().distance_m - at_m) < 0.5
    return pf


@pytest.mark.parametrize("seed", [0, 1])
def test_a_weak_stretch_while_tracking_gives_textured_places_outside_the_window_no_weight(seed):
    """Night on a plain stretch: the window's places score about their levels. Particles re-seeded outside the
    window (recovery) stand on textured places whose levels are 3 times higher; scoring nothing, they must not
    gain on the window for those levels (they did when an unscored place counted as scoring its level), so the
    fix stays where odometry takes it."""
    levels = np.where((np.arange(120) >= 30) & (np.arange(120) < 60), 1.0, 3.0)  # plain 30-60 m, textured around
    pf = _tracking_filter_with_levels(levels, 40.0, seed)
    rng = np.random.default_rng(seed)
    true_m = 40.0
    for _ in range(80):
        true_m += 0.05
        pf.predict(0.05)
        window = pf.candidate_nodes() or range(120)
        est = pf.update({i: float(levels[i] * rng.uniform(0.9, 1.1)) for i in window})
        if est.mode is LocalizationMode.TRACKING:
            assert abs(est.distance_m - true_m) < 1.5, f"the fix jumped to {est.distance_m:.1f} m (true {true_m:.1f})"


@pytest.mark.xfail(strict=True, reason="known limit (docs/repeat.md): below reseed_below_confidence the uniform "
                   "re-seeds widen the TRACKING window, and a similar place inside it takes the fix")
def test_a_weak_stretch_while_tracking_does_not_jump_to_a_similar_place_behind():
    """Night between two nodes: the place the vehicle is at scores about its level while a place 5 m back (its
    view looks alike) scores 1.6x its level. While TRACKING the filter should fly on by odometry, not jump back
    (bench/closed_loop.py's night flights in wind show it; the kidnap test needs the widening)."""
    seed = 0
    levels = np.ones(80)
    pf = _tracking_filter_with_levels(levels, 40.0, seed)
    rng = np.random.default_rng(seed)
    true_m = 40.0
    for _ in range(60):
        true_m += 0.05  # creeping on at low confidence
        pf.predict(0.05 * (1 + rng.normal(0, 0.05)))
        window = pf.candidate_nodes() or list(range(80))
        frame = {i: float(rng.uniform(0.8, 1.1)) for i in window}
        behind = int(round(true_m)) - 5
        if behind in frame:
            frame[behind] = 1.6
        est = pf.update(frame)
        if est.mode is LocalizationMode.TRACKING:
            assert abs(est.distance_m - true_m) < 1.5, f"the fix jumped to {est.distance_m:.1f} m (true {true_m:.1f})"


def _lose_the_fix_on_a_weak_stretch(pf: ParticleFilter, true_m: float) -> float:
    """Fly on (0.1 m per frame) over frames where every compared node scores its level, until LOST."""
    for _ in range(150):
        true_m += 0.1
        pf.predict(0.1)
        window = pf.candidate_nodes() or range(pf.node_distances.size)
        pf.update({i: 1.0 for i in window})
        if pf.mode is LocalizationMode.LOST:
            return true_m
    raise AssertionError("the weak stretch never ended in LOST")


@pytest.mark.parametrize("found_at", ["where it was expected", "elsewhere"])
def test_a_lost_fix_is_found_again_at_lower_confidence_only_where_odometry_expects_it(found_at):
    """Night: after a weak stretch the filter is LOST; the frames then match the place the vehicle is at only
    moderately (1.9 times the level: confidence about 0.45, TRACKING needs 0.6). Where the lost fix has gone by
    odometry that is the route found again (a provisional fix); 40 m away it is no reason to trust a new place."""
    levels = np.ones(100)
    pf = _tracking_filter_with_levels(levels, 30.0, seed=5)
    true_m = _lose_the_fix_on_a_weak_stretch(pf, 30.0)
    rng = np.random.default_rng(6)
    place_m = true_m if found_at == "where it was expected" else true_m + 40.0
    modes = []
    for _ in range(40):
        pf.predict(0.0)  # hovering, as the repeat does while LOST
        frame = {i: float(rng.uniform(0.8, 1.1)) for i in range(100)}
        node = int(round(place_m))
        frame.update({node: 1.9, node - 1: 1.4, node + 1: 1.4})
        est = pf.update(frame)
        modes.append(est.mode)
    assert est.confidence < LocalizeConfig().tracking_confidence  # only the lower threshold can let it in
    if found_at == "where it was expected":
        assert est.mode is LocalizationMode.TRACKING and not est.confirmed
        assert abs(est.distance_m - place_m) < 1.0
    else:
        assert LocalizationMode.TRACKING not in modes


def test_a_fix_that_broke_before_it_was_confirmed_gives_no_lower_threshold():
    """A hovering vehicle in a place the route does not hold can reach a provisional fix on one view; when it
    breaks, that place is no expectation to be found again at the lower threshold."""
    pf = ParticleFilter(np.arange(100) * 1.0, LocalizeConfig(), np.random.default_rng(8))
    rng = np.random.default_rng(9)
    for _ in range(15):  # one view scored again and again, standing out at node 30
        frame = {i: float(rng.uniform(0.8, 1.1)) for i in range(100)}
        frame.update({30: 4.0, 29: 2.0, 31: 2.0})
        pf.update(frame)
    assert pf.mode is LocalizationMode.TRACKING and not pf.estimate().confirmed
    for _ in range(40):  # it breaks: the view matches nothing any more
        pf.update({i: 1.0 for i in pf.candidate_nodes() or range(100)})
        if pf.mode is LocalizationMode.LOST:
            break
    assert pf.mode is LocalizationMode.LOST and not pf.estimate().confirmed
    modes = []
    for _ in range(40):  # the same place, matched only moderately
        frame = {i: float(rng.uniform(0.8, 1.1)) for i in range(100)}
        frame.update({30: 1.9, 29: 1.4, 31: 1.4})
        modes.append(pf.update(frame).mode)
    assert LocalizationMode.TRACKING not in modes
