"""Localisation over a node's views: learned experiences in stage 1 and 2, the best view chosen, the shift composed
to the taught view; a route without experiences matches exactly as before. Real photos (scikit-image's) with
exact shifts, and the real grief-michigan sessions where present."""

import dataclasses

import numpy as np
import pytest
import skimage.data

from conftest import SHARED_DATA
from tnr_air.config import Config, ExperiencesConfig
from tnr_air.eval.datasets import read_rgb
from tnr_air.eval.shift_eval import _config_for
from tnr_air.features import create_extractor
from tnr_air.localize.experiences import (ADD, MATCHED, MIN_FLIGHT_NODES, SKIP, ExperienceBook, best_view_score,
                                         decide, flight_is_new, may_be_new, tentative)
from tnr_air.localize.localizer import Localizer
from tnr_air.localize.particle_filter import ParticleFilter
from tnr_air.vpr.recognizer import FeatureList, PlaceMatch, PlaceRecognizer
from tnr_air.vpr.views import TAUGHT, ExperienceList

W, H = 320, 224
PHOTOS = [("astronaut", (100, 120)), ("coffee", (150, 80)), ("chelsea", (90, 40)), ("rocket", (120, 60)),
          ("hubble_deep_field", (40, 40)), ("immunohistochemistry", (80, 100))]
MICHIGAN = SHARED_DATA / "grief-michigan"


def crop(photo, corner, dx, dy, changed=False):
    """The crop whose content is the teach crop at `corner` shifted by (dx, dy); `changed`: another appearance
    (inverted colours in another channel order, as different as night from day for the descriptors)."""
    x0, y0 = corner
    img = photo[y0 - dy:y0 - dy + H, x0 - dx:x0 - dx + W]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(255 - img[:, :, ::-1]) if changed else np.ascontiguousarray(img)


@pytest.fixture(scope="module")
def setup():
    cfg = _config_for(Config(), "xfeat")
    extractor = create_extractor(cfg.features)
    photos = [getattr(skimage.data, name)() for name, _ in PHOTOS]
    taught = [extractor.extract(crop(p, c, 0, 0)) for p, (_, c) in zip(photos, PHOTOS)]
    return cfg, extractor, photos, taught


def recognizer(cfg, taught, experiences=None, levels=None):
    return PlaceRecognizer(FeatureList(taught), cfg.vpr, cfg.hos, impostor_levels=levels, experiences=experiences)


def test_a_route_without_experiences_matches_exactly_as_before(setup):
    cfg, extractor, photos, taught = setup
    before = recognizer(cfg, taught)
    levels = before.impostor_levels()
    empty = recognizer(cfg, taught, ExperienceList(), levels)
    for p, (_, c) in zip(photos, PHOTOS):
        q = extractor.extract(crop(p, c, 13, -7, changed=False))
        for candidates in (None, [0, 2, 4]):
            a, b = before.recognize(q, candidates), empty.recognize(q, candidates)
            assert a == b
            assert all(m.experience == TAUGHT and m.view_dx == m.dx and m.view_dy == m.dy for m in a)


def test_a_learned_view_that_matches_better_is_chosen_and_its_shift_composed_to_the_taught_view(setup):
    cfg, extractor, photos, taught = setup
    base = recognizer(cfg, taught)
    levels = base.impostor_levels()
    views = ExperienceList()
    # every place learned in the changed appearance, 20 px right and 6 px up of the taught view (its true shift)
    ids = {node: views.add(node, extractor.extract(crop(p, c, 20, -6, changed=True)), 20.0, -6.0)
           for node, (p, (_, c)) in enumerate(zip(photos, PHOTOS))}
    learned = recognizer(cfg, taught, views, levels)
    for node, (p, (_, c)) in enumerate(zip(photos, PHOTOS)):
        q = extractor.extract(crop(p, c, -15, 9, changed=True))  # truth against the taught view: (-15, 9)
        old = base.recognize(q, [node])[0]
        (m,) = learned.recognize(q, [node], steer_node=node)
        assert m.experience == ids[node], PHOTOS[node][0]
        assert learned.recognize(q, [node])[0] == m  # on its own, the node's nearest view is the learned one
        assert m.score > 1.5 * old.score  # the learned view matches far better than the taught one
        assert m.dx == pytest.approx(m.view_dx + 20.0) and m.dy == pytest.approx(m.view_dy - 6.0)
        assert abs(m.view_dx - (-35)) <= 3 and abs(m.view_dy - 15) <= 3  # against the view itself
        assert abs(m.dx - (-15)) <= 3 and abs(m.dy - 9) <= 3  # composed: against the taught view
        # the same frame in the taught appearance still matches its taught view
        plain = learned.recognize(extractor.extract(crop(p, c, -15, 9)), [node], steer_node=node)[0]
        assert plain.experience == TAUGHT and abs(plain.dx - (-15)) <= 3


def test_stage_one_searches_every_view_and_a_node_ranks_by_its_best(setup):
    cfg, extractor, photos, taught = setup
    cfg = dataclasses.replace(cfg, vpr=dataclasses.replace(cfg.vpr, global_descriptor="pooled", top_k=1))
    views = ExperienceList()
    target = 3
    changed = extractor.extract(crop(photos[target], PHOTOS[target][1], 0, 0, changed=True))
    exp_id = views.add(target, changed, 0.0, 0.0)
    rec = recognizer(cfg, taught, views)
    (m,) = rec.recognize(changed)  # top 1 of stage 1: the node whose learned view is this very image
    assert m.node == target and m.experience == exp_id
    assert m.stage1_similarity == pytest.approx(1.0, abs=1e-5)


def test_stage_two_compares_one_view_per_node_and_two_for_the_node_steered_by(setup):
    cfg, extractor, photos, taught = setup
    views = ExperienceList()
    for node, (p, (_, c)) in enumerate(zip(photos, PHOTOS)):
        for k in range(3):
            views.add(node, extractor.extract(crop(p, c, 4 * k, 0, changed=k > 0)), 4.0 * k, 0.0)
    rec = recognizer(cfg, taught, views)
    rec.impostor_levels()  # made with the route, before the flight
    compared = []
    compare = rec.hos.compare
    rec.hos.compare = lambda q, refs: compared.append(len(refs.valid)) or compare(q, refs)
    q = extractor.extract(crop(photos[1], PHOTOS[1][1], 6, 0, changed=True))
    assert len(rec.recognize(q, [0, 1, 2, 3], steer_node=1)) == 4
    assert len(rec.recognize(q)) == len(taught)  # stage 1 over every view, then one view per node
    assert compared == [5, len(taught)]


def test_the_localiser_steers_by_the_composed_shift(setup):
    cfg, extractor, photos, taught = setup
    views = ExperienceList()
    for node, (p, (_, c)) in enumerate(zip(photos, PHOTOS)):
        views.add(node, extractor.extract(crop(p, c, -10, 0, changed=True)), -10.0, 0.0)
    rec = recognizer(cfg, taught, views)
    loc = Localizer(rec, ParticleFilter(np.arange(len(taught), dtype=float), cfg.localize,
                                        np.random.default_rng(0), rec.impostor_levels()))
    target = 2
    q = extractor.extract(crop(photos[target], PHOTOS[target][1], 25, 0, changed=True))
    for _ in range(6):
        step = loc.step(q)
    assert step.estimate.node_index == target
    assert step.match.experience != TAUGHT and abs(step.match.dx - 25) <= 3


def test_learning_adds_new_views_only_and_keeps_the_useful_ones(setup):
    cfg, extractor, photos, taught = setup
    rec = recognizer(cfg, taught)
    level = rec.impostor_level(0)
    book = ExperienceBook(ExperiencesConfig(max_per_node=2, novelty_score=3.0, min_score=1.6))
    frame = extractor.extract(crop(photos[0], PHOTOS[0][1], 5, 1, changed=True))  # the taught view scores low

    def match(score, experience=TAUGHT, dx=5.0):
        return PlaceMatch(0, score * level, dx, 1.0, 50, None, score, experience, dx, 1.0)

    low = book.score(0, frame, match(2.0), rec)[0]
    assert low < 3.0  # no learned view yet: the frame's best is the match's own score
    assert book.learn(0, frame, match(20.0), rec, when=1) == 0  # matches well: nothing new
    assert book.views.experiences(0) == []
    assert book.learn(0, frame, match(1.2), rec, when=1) == 0  # too weak: its shift is not to be trusted
    assert book.learn(0, frame, match(2.0, dx=None), rec, when=1) == 0  # no shift to the taught view
    assert book.learn(0, frame, match(2.0, dx=7.0), rec, when=1) == 1
    (a,) = book.views.experiences(0)
    assert a.dx_px == 7.0  # the shift the system estimated, composed to the taught view
    # the same frame again: the localiser's match was the taught view, but the learned one (the frame itself)
    # is scored too and matches far above the novelty score: noted, not added
    assert book.score(0, frame, match(2.0), rec)[1] == a.id
    assert book.learn(0, frame, match(2.0), rec, when=2) == 0 and book.matched == {a.id: 1}
    other = extractor.extract(crop(photos[0], PHOTOS[0][1], -9, 0))
    assert book.learn(0, other, match(2.0), rec, when=3) == 1
    b = book.views.experiences(0)[1]
    third = extractor.extract(np.ascontiguousarray(crop(photos[0], PHOTOS[0][1], 0, 0)[::-1]))  # upside down
    assert book.learn(0, third, match(2.0), rec, when=4) == 1  # one too many: b (never matched) goes, a stays
    kept = [v.id for v in book.views.experiences(0)]
    assert a.id in kept and b.id not in kept and len(kept) == 2


def test_a_learned_match_scores_the_taught_view_too(setup):
    """Where the localiser matched a learned view weakly, the node's taught view is scored as well (the repeat's
    Learner and ExperienceBook decide by this one rule)."""
    cfg, extractor, photos, taught = setup
    rec = recognizer(cfg, taught)
    level = rec.impostor_level(0)
    views = ExperienceList()
    learned = views.add(0, extractor.extract(crop(photos[0], PHOTOS[0][1], 5, 1, changed=True)), 5.0, 1.0)
    frame = extractor.extract(crop(photos[0], PHOTOS[0][1], 0, 0))  # the taught appearance itself
    weak = PlaceMatch(0, 2.0 * level, 0.0, 0.0, 50, None, 2.0, learned, -5.0, -1.0)
    score, view = best_view_score(0, frame, weak, rec, views, novelty_score=3.0)
    assert view == TAUGHT and score >= 3.0
    exp_cfg = ExperiencesConfig(novelty_score=3.0, min_score=1.6)
    assert [decide(s, exp_cfg) for s in (3.0, 2.0, 1.6, 1.5)] == [MATCHED, ADD, ADD, SKIP]


def test_a_session_new_as_a_whole_is_learned_at_every_place_it_decided(setup):
    """A flight (a session) whose places score a median below flight_novelty_score is a new light everywhere:
    its frames that matched above the novelty score are learned too; a flight in a familiar light learns only
    its frames that are new by themselves."""
    cfg, extractor, photos, taught = setup
    rec = recognizer(cfg, taught)
    frames = [extractor.extract(crop(p, c, 4, 2, changed=True)) for p, (_, c) in zip(photos, PHOTOS)]

    def session(scores):  # matches of the taught views with the given scores (no learned view to score yet)
        return [(n, frames[n], PlaceMatch(n, s * rec.impostor_level(n), 4.0, 2.0, 50, None, s, TAUGHT, 4.0, 2.0))
                for n, s in enumerate(scores)]

    exp_cfg = ExperiencesConfig(novelty_score=3.0, min_score=1.6, flight_novelty_score=4.5)
    dusk = [3.5, 3.8, 4.0, 2.5, 6.0, 1.2]  # median 3.65; the last one too weak to decide
    book = ExperienceBook(exp_cfg)
    assert book.learn_session(session(dusk), rec, when=1) == 5 and book.last_median == pytest.approx(3.8)
    assert sorted(v.node for v in book.views.experiences()) == [0, 1, 2, 3, 4]
    autumn = [5.0, 6.0, 2.5, 5.5, 7.0, 9.0]
    book = ExperienceBook(exp_cfg)
    assert book.learn_session(session(autumn), rec, when=1) == 1
    assert [v.node for v in book.views.experiences()] == [2]
    off = ExperienceBook(dataclasses.replace(exp_cfg, flight_novelty_score=0.0))
    assert off.learn_session(session(dusk), rec, when=1) == 1  # the rule off: only the 2.5
    few = ExperienceBook(exp_cfg)
    assert few.learn_session(session(dusk[:MIN_FLIGHT_NODES - 1]), rec, when=1) == 0  # too few to judge a flight
    assert flight_is_new([], exp_cfg) == (False, None)
    assert flight_is_new([4.4, 4.4, 4.6], exp_cfg) == (True, pytest.approx(4.4))
    assert flight_is_new([4.5, 4.5, 4.5], exp_cfg)[0] is False
    # a flight with more than half of the route's nodes at or above the threshold can no longer be new
    assert may_be_new([9.0, 9.0, 2.0], 6, exp_cfg) and not may_be_new([9.0, 9.0, 9.0, 7.0], 6, exp_cfg)
    assert not may_be_new([], 6, dataclasses.replace(exp_cfg, flight_novelty_score=0.0))
    assert tentative(MATCHED, exp_cfg) and not tentative(ADD, exp_cfg) and not tentative(SKIP, exp_cfg)


@pytest.fixture(scope="module")
def michigan():
    if not (MICHIGAN / "session_12" / "displacements.txt").is_file():
        pytest.skip("grief-michigan evaluation data not present (../shared/data/grief-michigan)")
    cfg = _config_for(Config(), "xfeat")
    extractor = create_extractor(cfg.features)
    sessions = {s: [extractor.extract(read_rgb(p)) for p in sorted((MICHIGAN / f"session_{s:02d}").glob("*.jpg"))]
                for s in (1, 3, 9)}
    truth = {s: [float(line.split()[0]) for line in
                 (MICHIGAN / f"session_{s:02d}" / "displacements.txt").read_text().splitlines() if line.strip()]
             for s in (1, 3, 9)}
    return cfg, sessions, truth


def test_composition_against_real_truth_across_months(michigan):
    """A view learned in month 3 with its true shift to month 1; month 9 against it, composed, against month 9's
    truth relative to month 1 (dx(i -> j) = dx_j - dx_i)."""
    cfg, sessions, truth = michigan
    views = ExperienceList()
    for node, f in enumerate(sessions[3]):
        views.add(node, f, truth[3][node] - truth[1][node], 0.0)
    rec = recognizer(cfg, sessions[1], views)
    for node, q in enumerate(sessions[9]):
        (m,) = rec.recognize(q, [node], steer_node=node)
        against_view = rec.views.shift_to_taught(m.experience)[0]
        assert m.dx == pytest.approx(m.view_dx + against_view)
        assert abs(m.dx - (truth[9][node] - truth[1][node])) <= 20, node
        if m.experience != TAUGHT:
            assert abs(m.view_dx - (truth[9][node] - truth[3][node])) <= 20, node


def test_the_lateral_offset_through_a_learned_view_against_the_simulators_truth(short_taught_route):
    """A learned view at dusk, 0.25 m right of a taught node (day): dusk frames at known offsets, measured through
    the view against the node's 3-D points, give their offset from the taught camera."""
    import math

    from tnr_air.localize.lateral import LateralEstimator, measure_offset
    from tnr_air.route import RouteMap
    from tnr_air.values import Pose
    from tnr_air.vehicles.sim import SimVehicle
    from tnr_air.vpr.hos import HistogramOfShifts

    scenario, cfg, path, _, _ = short_taught_route
    dusk = dataclasses.replace(scenario, lighting=dataclasses.replace(scenario.lighting, condition="dusk"))
    extractor = create_extractor(cfg.features)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor))
    with RouteMap.open(path) as route, SimVehicle(dusk) as sim:
        lateral = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
        nodes = [i for i, d in enumerate(route.distances) if 3.0 < d < 12.0][::3]
        assert len(nodes) >= 2
        for k in nodes:
            structure = lateral.structure(k)
            x, y, z, yaw = route.poses()[k]
            at_node = Pose(x, y, z - scenario.start.altitude_m, yaw)
            view = extractor.extract(sim.render(at_node.moved(forward_m=0.2, right_m=0.25, yaw_rad=0.04)))
            to_taught = hos.compare(view, [route.features(k)])[0]  # as estimated when it was learned
            for offset_m in (-0.2, 0.1):
                q = extractor.extract(sim.render(at_node.moved(forward_m=0.3, right_m=offset_m, yaw_rad=-0.03)))
                r = hos.compare(q, [view])[0]
                dx, dy = r.dx + to_taught.dx, r.dy + to_taught.dy  # composed to the taught view
                m = measure_offset(q, route.features(k), structure, lateral.K, hos, cfg.lateral,
                                   -math.atan(dx / lateral.K[0, 0]), (dx, dy),
                                   view=(view, (to_taught.dx, to_taught.dy)))
                assert m is not None
                assert m.lateral_m == pytest.approx(offset_m, abs=0.08), (k, offset_m)
                assert m.heading_rad == pytest.approx(-0.03, abs=0.015)
                if offset_m == 0.1:  # the repeat's fit beside the loop, given the matched view's id
                    assert fitted_through(route, cfg, hos, k, q, view, to_taught, dx, dy) == \
                        pytest.approx(m.lateral_m, abs=1e-9)
                    # and through the taught view (what the fit measured before it was given the view)
                    day = fitted_through(route, cfg, hos, k, q, None, to_taught, dx, dy)
                    assert day is None or abs(day - m.lateral_m) > 1e-6


def test_a_night_frame_through_a_dusk_views_own_structure_against_the_simulators_truth(short_taught_route):
    """Winter dusk views learned by one flight at three neighbouring nodes (off the taught path by known amounts): the
    middle one gets 3-D points of its own (triangulated with its neighbours, placed by its pose against the taught
    node), and night frames measured through it give their offset from the taught camera, from more
    correspondences than the taught node's points found in the view give (those mostly give none). A view without
    partners falls back to those."""
    import math

    from tnr_air.localize.lateral import LateralEstimator, measure_offset
    from tnr_air.route import RouteMap
    from tnr_air.values import Pose
    from tnr_air.vehicles.sim import SimVehicle
    from tnr_air.vpr.hos import HistogramOfShifts
    from tnr_air.vpr.views import ViewCache

    scenario, cfg, path, _, _ = short_taught_route
    extractor = create_extractor(cfg.features)
    hos = HistogramOfShifts(cfg.hos.for_extractor(cfg.features.extractor))

    def lit(condition):  # taught in summer by day, flown in winter
        return dataclasses.replace(scenario, lighting=dataclasses.replace(scenario.lighting, condition=condition),
                                   scene=dataclasses.replace(scenario.scene, season="winter"))

    with RouteMap.open(path) as route, SimVehicle(lit("dusk")) as dusk, SimVehicle(lit("night")) as night:
        nodes = [i for i, d in enumerate(route.distances) if 2.0 < d < 13.0][1::3]  # apart: no view shared
        assert len(nodes) >= 2

        def at(k):
            x, y, z, yaw = route.poses()[k]
            return Pose(x, y, z - scenario.start.altitude_m, yaw)

        views, alone = ExperienceList(), ExperienceList()
        ids = {}
        for k in nodes:
            for j, right in ((k - 1, 0.12), (k, 0.15), (k + 1, 0.18)):  # the dusk flight drifting right
                f = extractor.extract(dusk.render(at(j).moved(forward_m=0.1, right_m=right, yaw_rad=0.03)))
                r = hos.compare(f, [route.features(j)])[0]
                ids[j] = views.add(j, f, r.dx, r.dy, flight="dusk")
                if j == k:
                    alone.add(j, f, r.dx, r.dy)
        cache, lone = ViewCache(views, len(route)), ViewCache(alone, len(route))
        lateral = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
        own_points, chain_points = [], []
        for k in nodes:
            view = cache.view_of_node(ids[k])
            assert [p[0] for p in view.partners][:2] == [k - 1, k + 1]  # nearest first, its flight's only
            own = lateral.view_structure(k, view)
            assert own is not None and len(own.structure) >= cfg.lateral.min_points, k
            assert lateral.has_view_structure(ids[k])
            pose = lateral.view_pose(k, ids[k], view.features, view.shift_px)  # the view's own, against the node
            # in snow the view's pose against the summer node comes out short of its 15 cm (0.03 and 0.11 measured),
            # within its own uncertainty, which every frame measured through it carries
            assert pose is not None and abs(pose.lateral_m - 0.15) <= 2.5 * pose.std_m, (k, pose)
            vdx, vdy = view.shift_px
            for offset_m in (-0.2, 0.1):
                q = extractor.extract(night.render(at(k).moved(forward_m=0.3, right_m=offset_m, yaw_rad=-0.03)))
                r = hos.compare(q, [view.features])[0]
                dx, dy = r.dx + vdx, r.dy + vdy
                lat = LateralEstimator(route, cfg.camera, hos, cfg.lateral)
                m = lat.step(0.0, q, k, dx, dy, (0.0, 0.0), view=view).measurement
                assert m is not None, (k, offset_m)
                # one frame from 16-30 points: within 15 cm and 2.5 of its own standard deviations
                assert abs(m.lateral_m - offset_m) <= min(0.15, 2.5 * m.std_m), (k, offset_m, m)
                # against the view itself (its own points' geometry) it is close: 0.4-3.8 cm measured
                assert abs((m.lateral_m - pose.lateral_m) - (offset_m - 0.15)) <= 0.08, (k, offset_m, m, pose)
                own_points.append(m.points)
                chain = measure_offset(q, route.features(k), lateral.structure(k), lateral.K, hos, cfg.lateral,
                                       -math.atan(dx / lateral.K[0, 0]), (dx, dy), view=(view.features, (vdx, vdy)))
                chain_points.append(chain.points if chain is not None else 0)
                # without partners: the taught node's points found in the view, exactly today's chain
                fallback = LateralEstimator(route, cfg.camera, hos, cfg.lateral).step(
                    0.0, q, k, dx, dy, (0.0, 0.0), view=lone.view_of_node(1 + nodes.index(k))).measurement
                assert (fallback is None) == (chain is None)
                # a fit to the view's own points on fewer than view_min_points correspondences is not used: the chain is
                strict = dataclasses.replace(cfg.lateral, view_min_points=m.points + 1)
                short, _ = LateralEstimator(route, cfg.camera, hos, strict).measure(q, k, (dx, dy), view)
                assert (short is None) == (chain is None), (k, offset_m, short, chain)
                assert short is None or (short.points, short.lateral_m) == (chain.points, chain.lateral_m)
        print("points through the view's own structure", own_points, "through the taught node's", chain_points)
        # at night in snow the summer node's points are rarely found in the dusk view (1 frame of 4 measured)
        assert np.mean(own_points) > 1.5 * np.mean(chain_points), (own_points, chain_points)
        assert sum(p > 0 for p in own_points) > sum(p > 0 for p in chain_points), (own_points, chain_points)


def fitted_through(route, cfg, hos, node, q, view, to_taught, dx, dy):
    """The lateral offset measured by repeat's LateralFit for frame `q` at `node`, matched to `view` (a learned
    view with its shift to the taught view) or, with `view` None, to the taught view."""
    from tnr_air.localize.lateral import LateralEstimator
    from tnr_air.repeat import LateralFit
    from tnr_air.vpr.views import ViewCache

    views = ExperienceList()
    exp = views.add(node, view, to_taught.dx, to_taught.dy) if view is not None else TAUGHT
    fit = LateralFit(LateralEstimator(route, cfg.camera, hos, cfg.lateral), route, max_age_s=10.0, period_s=0.1,
                     adapt=False, views=ViewCache(views, len(route)))
    try:
        fit.submit(0.0, q, node, dx, dy, (0.0, 0.0), None, 0.0, exp)
        fit.collect()
        lat = fit.current(0.0, tracking=True)
    finally:
        fit.close()
    return lat.measurement.lateral_m if lat.measurement is not None else None


def test_the_repeat_localiser_reads_a_routes_experiences(tmp_path):
    """Localizer.for_route on a route file with a learned experience (written by the route's ExperienceWriter):
    the view is matched and its stored shift composed."""
    import cv2

    from tnr_air.features.base import Features
    from tnr_air.route import RouteMap
    from tnr_air.route.experiences import ExperienceWriter
    from tnr_air.route.synthetic import synthetic_features, write_synthetic_route
    from tnr_air.vpr.global_descriptor import pooled_descriptor

    path = tmp_path / "route.db"
    write_synthetic_route(path, nodes=12, keypoints=512, global_dim=512)
    rng = np.random.default_rng(7)
    seen = synthetic_features(rng, 512)  # node 6 as it looks now: nothing like its taught view
    with RouteMap.open(path) as route:
        thumb = cv2.cvtColor(route.image(6), cv2.COLOR_RGB2BGR)
    with ExperienceWriter.open(path) as writer:
        exp_id = writer.add(6, seen, pooled_descriptor(seen), thumb, 30.0, -4.0, None, 5.0, 90.0, {}, "test")
    cfg = dataclasses.replace(Config(), vpr=dataclasses.replace(Config().vpr, global_descriptor="pooled"))
    query = Features(seen.keypoints + np.float32([12.0, 3.0]), seen.descriptors, seen.scores, seen.image_size,
                     seen.scale)
    with RouteMap.open(path) as route:
        loc = Localizer.for_route(route, cfg, np.random.default_rng(0))
        assert len(loc.recognizer.views) == 1
        (m,) = loc.recognizer.recognize(query, [6], steer_node=6)
        assert m.experience == exp_id
        assert m.view_dx == pytest.approx(12.0, abs=1.0) and m.view_dy == pytest.approx(3.0, abs=1.0)
        assert m.dx == pytest.approx(42.0, abs=1.0) and m.dy == pytest.approx(-1.0, abs=1.0)
        assert loc.recognizer.recognize(query)[0].node == 6  # stage 1 finds the node by its learned view
