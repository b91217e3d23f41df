"""Stage-1 index, the two-stage recogniser, and the protocol shift metric."""

import math

import numpy as np
import pytest
import skimage.data

from tnr_air.config import FeaturesConfig, HosConfig, VprConfig
from tnr_air.eval.shift_eval import CameraTransform, expected_shift_bounds, protocol_scores, shift_is_correct
from tnr_air.features import create_extractor
from tnr_air.vpr.global_descriptor import global_dim, pooled_descriptor
from tnr_air.vpr.index import GlobalIndex
from tnr_air.vpr.recognizer import FeatureList, PlaceRecognizer


def unit_rows(rng, n, d):
    x = rng.normal(size=(n, d)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def test_exact_index_returns_the_true_top_k():
    rng = np.random.default_rng(0)
    db = unit_rows(rng, 500, 32)
    q = unit_rows(rng, 1, 32)[0]
    idx, sims = GlobalIndex(db).search(q, 7)
    truth = np.argsort(-(db @ q))[:7]
    assert list(idx) == list(truth)
    assert np.all(np.diff(sims) <= 0)
    assert len(GlobalIndex(db).search(q, 10_000)[0]) == 500


def test_approximate_index_for_big_routes_finds_near_duplicates():
    rng = np.random.default_rng(1)
    db = unit_rows(rng, 3000, 64)
    index = GlobalIndex(db, exact_search_max=1000)
    assert index.approximate
    hits = 0
    for i in rng.choice(3000, 50, replace=False):
        q = db[i] + 0.05 * unit_rows(rng, 1, 64)[0]
        hits += int(index.search(q / np.linalg.norm(q), 5)[0][0] == i)
    assert hits >= 48


@pytest.fixture(scope="module")
def places():
    """Eight 'places': crops of real photos; the query is place 5 seen again, shifted by 20 px."""
    ext = create_extractor(FeaturesConfig(max_keypoints=512, keep_aspect=False, working_width=256,
                                          working_height=224))
    photos = [skimage.data.astronaut(), skimage.data.coffee(), skimage.data.chelsea(), skimage.data.rocket()]
    crops = []
    for p in photos:
        h, w = p.shape[:2]
        crops += [p[10:234, 20:276], p[h - 234:h - 10, w - 276:w - 20]]
    feats = [ext.extract(c) for c in crops]
    p = photos[2]
    h, w = p.shape[:2]
    query = ext.extract(p[h - 234:h - 10, w - 296:w - 40])  # place 5 with the camera 20 px to the left
    return ext, feats, query


def test_two_stage_finds_the_place_and_its_shift(places):
    _, feats, query = places
    rec = PlaceRecognizer(FeatureList(feats), VprConfig(top_k=4), HosConfig())
    matches = rec.recognize(query)
    assert len(matches) == 4
    assert matches[0].node == 5
    assert matches[0].stage1_similarity is not None
    assert abs(matches[0].dx - 20.0) <= 2.0 and abs(matches[0].dy) <= 2.0
    assert matches[0].similarity > 2 * matches[1].similarity


def test_candidates_skip_stage_one(places):
    _, feats, query = places
    rec = PlaceRecognizer(FeatureList(feats), VprConfig(top_k=1), HosConfig())
    matches = rec.recognize(query, candidates=[3, 5, 99, -1])  # out-of-range nodes are ignored
    assert [m.node for m in matches][0] == 5 and len(matches) == 2
    assert all(m.stage1_similarity is None for m in matches)
    assert rec._index is None  # stage 1 never built while only candidates were compared


def test_a_global_search_compares_its_finalists_with_every_keypoint(places):
    """Stage 1's candidates are ranked on the query's strongest keypoints first; only the best `finalists` are
    compared with all of them and returned, with the same similarity and shift as a comparison of all."""
    _, feats, query = places
    every = PlaceRecognizer(FeatureList(feats), VprConfig(top_k=8, finalists=0), HosConfig()).recognize(query)
    rec = PlaceRecognizer(FeatureList(feats), VprConfig(top_k=8, finalists=3, coarse_keypoints=128), HosConfig())
    matches = rec.recognize(query)
    assert len(every) == 8 and len(matches) == 3
    assert matches[0].node == every[0].node == 5
    assert (matches[0].similarity, matches[0].dx, matches[0].dy) == (every[0].similarity, every[0].dx, every[0].dy)
    # a tracking window (candidates given) is compared whole, whatever its size
    assert len(rec.recognize(query, candidates=range(8))) == 8


def test_global_descriptor_shape_and_empty(places):
    _, feats, _ = places
    g = pooled_descriptor(feats[0])
    assert g.shape == (global_dim(64),) and abs(np.linalg.norm(g) - 1) < 1e-5
    from tnr_air.features import Features

    assert not pooled_descriptor(Features.empty(64, (10, 10))).any()


def test_protocol_bounds():
    fx = 500.0
    lo, hi = expected_shift_bounds(CameraTransform(0.0, math.radians(15)), fx)
    assert lo == pytest.approx(hi) == pytest.approx(-fx * math.tan(math.radians(15)))
    lo, hi = expected_shift_bounds(CameraTransform(0.36, 0.0), fx)  # moved right: near point goes left
    assert lo == pytest.approx(-fx * 0.36 / 5.0) and hi == pytest.approx(0.0)
    t = CameraTransform(0.36, 0.0)
    assert shift_is_correct(-10.0, t, fx) and shift_is_correct(15.0, t, fx) and not shift_is_correct(25.0, t, fx)
    assert not shift_is_correct(None, t, fx)
    s = protocol_scores([(t, -10.0), (t, 30.0), (t, None)], fx)
    assert s["correct_share"] == pytest.approx(1 / 3)
    assert s["per_transform"][(0.36, 0.0)]["std_px"] == pytest.approx(20.0)


def test_impostor_level_keeps_a_generic_node_from_outranking_the_true_place():
    """Node 5 holds a little of every other node (generic texture); the query is node 20 plus twice as much of
    node 5. The raw HoS similarity prefers node 5; divided by each node's impostor level, node 20 wins."""
    from tnr_air.features import Features

    rng = np.random.default_rng(11)

    def node(n=200):
        return Features(rng.uniform(0, 336, (n, 2)).astype(np.float32), unit_rows(rng, n, 64),
                        np.full(n, 0.5, np.float32), (336, 336))

    nodes = [node() for _ in range(40)]
    parts = [nodes[i] for i in range(40) if i != 5]
    xy = np.concatenate([p.keypoints[:8] for p in parts])
    desc = np.concatenate([p.descriptors[:8] for p in parts])
    nodes[5] = Features(xy, desc, np.full(len(xy), 0.5, np.float32), (336, 336))
    true, generic = nodes[20], nodes[5]
    q_xy = np.concatenate([true.keypoints[50:90], generic.keypoints[:80]]) + np.float32(12.0)
    q_desc = np.concatenate([true.descriptors[50:90], generic.descriptors[:80]])
    query = Features(q_xy, q_desc, np.full(len(q_xy), 0.5, np.float32), (336, 336))
    db = FeatureList(nodes)
    raw = PlaceRecognizer(db, VprConfig(impostor_samples=0, top_k=40), HosConfig()).recognize(query)
    assert raw[0].node == 5
    ranked = PlaceRecognizer(db, VprConfig(top_k=40), HosConfig()).recognize(query)
    assert ranked[0].node == 20
    assert ranked[0].dx == pytest.approx(12.0, abs=0.5)
    # a tracking window (given candidates) ranks by the same score
    rec = PlaceRecognizer(db, VprConfig(), HosConfig())
    window = rec.recognize(query, candidates=range(40))
    assert window[0].node == 20 and window[0].score == pytest.approx(window[0].similarity / rec.impostor_level(20))
    # levels made beforehand (a route stores them) are used as they are, none is computed again
    given = PlaceRecognizer(db, VprConfig(top_k=40), HosConfig(), impostor_levels=rec.impostor_levels())
    given.hos = None  # any comparison would fail now
    assert given.impostor_level(5) == rec.impostor_level(5)
