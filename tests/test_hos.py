"""Histogram of shifts on synthetic keypoints: exact shifts, batching, degenerate inputs."""

import math

import numpy as np
import pytest

from tnr_air.config import HosConfig
from tnr_air.features import Features
from tnr_air.vpr import hos as hos_module
from tnr_air.vpr.hos import HistogramOfShifts, PaddedFeatures


def random_features(rng, n=300, dim=64, size=(336, 336)):
    d = rng.normal(size=(n, dim)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    xy = rng.uniform(0, size[0], (n, 2)).astype(np.float32)
    return Features(xy, d, rng.uniform(0.1, 1.0, n).astype(np.float32), size)


def shifted(f, dx, dy, keep=1.0, rng=None):
    n = len(f)
    idx = np.arange(n) if keep >= 1 else rng.choice(n, int(n * keep), replace=False)
    return Features(f.keypoints[idx] + np.array([dx, dy], np.float32), f.descriptors[idx].copy(),
                    f.scores[idx].copy(), f.image_size)


@pytest.mark.parametrize("dx,dy", [(0.0, 0.0), (17.3, -4.6), (-63.25, 11.5), (120.0, 40.0)])
def test_recovers_known_shift_exactly(dx, dy):
    rng = np.random.default_rng(1)
    ref = random_features(rng)
    query = shifted(ref, dx, dy)
    r = HistogramOfShifts(HosConfig()).compare(query, [ref])[0]
    assert r.has_shift
    assert r.dx == pytest.approx(dx, abs=1e-3)
    assert r.dy == pytest.approx(dy, abs=1e-3)
    assert r.n_matches == len(ref)


def test_shift_survives_outliers_and_missing_points():
    rng = np.random.default_rng(2)
    ref = random_features(rng, n=400)
    query = shifted(ref, -25.0, 6.0, keep=0.5, rng=rng)
    noise = random_features(rng, n=200)  # unrelated keypoints vote elsewhere
    query = Features(np.concatenate([query.keypoints, noise.keypoints]),
                     np.concatenate([query.descriptors, noise.descriptors]),
                     np.concatenate([query.scores, noise.scores]), query.image_size)
    r = HistogramOfShifts(HosConfig()).compare(query, [ref])[0]
    assert r.dx == pytest.approx(-25.0, abs=0.5) and r.dy == pytest.approx(6.0, abs=0.5)


def test_batched_equals_one_by_one_and_ranks_the_true_reference_first():
    rng = np.random.default_rng(3)
    refs = [random_features(rng, n=int(rng.integers(50, 300))) for _ in range(8)]
    query = shifted(refs[5], 10.0, -3.0, keep=0.6, rng=rng)
    hos = HistogramOfShifts(HosConfig())
    batched = hos.compare(query, refs)
    single = [hos.compare(query, [r])[0] for r in refs]
    for b, s in zip(batched, single):
        assert b.similarity == pytest.approx(s.similarity, rel=1e-5)
        assert (b.dx is None) == (s.dx is None)
    assert int(np.argmax([b.similarity for b in batched])) == 5
    padded = PaddedFeatures.stack(refs)
    again = hos.compare(query, padded)
    assert [a.similarity for a in again] == pytest.approx([b.similarity for b in batched])


@pytest.mark.parametrize("neighbours,precision", [(2, "float32"), (1, "float32"), (1, "bfloat16")])
def test_blocks_of_references_give_the_same_results_as_one_block(monkeypatch, neighbours, precision):
    rng = np.random.default_rng(4)
    refs = [random_features(rng, n=int(rng.integers(80, 300))) for _ in range(7)]
    query = shifted(refs[2], -14.0, 5.0, keep=0.7, rng=rng)
    hos = HistogramOfShifts(HosConfig(neighbours=neighbours, precision=precision))
    padded = PaddedFeatures.stack(refs)
    whole = hos.compare(query, padded)
    # blocks of one and of three references (the last block shorter)
    bytes_per_ref = len(query) * padded.valid.shape[1] * hos.dtype.itemsize
    for refs_per_block in (1, 3):
        monkeypatch.setattr(hos_module, "_BLOCK_BYTES", refs_per_block * bytes_per_ref)
        blocked = hos.compare(query, padded)
        assert [b.similarity for b in blocked] == pytest.approx([w.similarity for w in whole], rel=1e-6)
        assert [(b.dx, b.dy) for b in blocked] == [(w.dx, w.dy) for w in whole]
    assert int(np.argmax([w.similarity for w in whole])) == 2


def test_similarity_grows_with_agreeing_matches():
    rng = np.random.default_rng(4)
    ref = random_features(rng, n=400)
    hos = HistogramOfShifts(HosConfig())
    sims = [hos.compare(shifted(ref, 5, 5, keep=k, rng=rng), [ref])[0].similarity for k in (0.2, 0.5, 1.0)]
    assert sims[0] < sims[1] < sims[2]


def test_shift_scaled_to_input_pixels():
    """Bins are in working pixels; a 3x larger input (scale 3) still finds the exact shift in input pixels."""
    rng = np.random.default_rng(5)
    ref = random_features(rng, size=(1008, 1008))
    ref.scale = (3.0, 3.0)
    query = shifted(ref, 150.0, -60.0)
    query.scale = (3.0, 3.0)
    r = HistogramOfShifts(HosConfig()).compare(query, [ref])[0]
    assert r.dx == pytest.approx(150.0, abs=1e-3) and r.dy == pytest.approx(-60.0, abs=1e-3)


def test_empty_and_degenerate_inputs_give_zero_not_nan():
    rng = np.random.default_rng(6)
    ref = random_features(rng)
    empty = Features.empty(64, (336, 336))
    hos = HistogramOfShifts(HosConfig())
    for r in hos.compare(empty, [ref, ref]) + hos.compare(ref, [empty]) + hos.compare(empty, [empty]):
        assert r.similarity == 0.0 and r.dx is None and r.dy is None
    assert hos.compare(ref, []) == []
    few = Features(ref.keypoints[:2], ref.descriptors[:2], ref.scores[:2], ref.image_size)
    r = hos.compare(few, [few])[0]  # below min_matches
    assert r.similarity == 0.0 and r.dx is None
    # a shift beyond the histogram's range is not reported as an in-range shift
    far = shifted(ref, 10_000.0, 0.0)
    r = hos.compare(far, [ref])[0]
    assert r.dx is None and not math.isnan(r.similarity)


def test_mismatched_descriptor_dims_are_an_error():
    rng = np.random.default_rng(7)
    with pytest.raises(ValueError, match="128-D"):
        HistogramOfShifts(HosConfig()).compare(random_features(rng, dim=64), [random_features(rng, dim=128)])


def test_bfloat16_precision_finds_the_same_shift():
    rng = np.random.default_rng(8)
    ref = random_features(rng)
    r = HistogramOfShifts(HosConfig(precision="bfloat16")).compare(shifted(ref, 33.0, 2.0), [ref])[0]
    assert r.dx == pytest.approx(33.0, abs=0.01) and r.dy == pytest.approx(2.0, abs=0.01)


def test_bfloat16_near_ties_stay_one_to_one():
    """Mutual matching: each reference point gets two query points whose descriptors differ below bfloat16's resolution.
    float32 keeps exactly one mutual match per reference point; so must bfloat16, by its exact tie-break."""
    rng = np.random.default_rng(9)
    ref = random_features(rng, n=200)
    twin = ref.descriptors + rng.normal(scale=2e-4, size=ref.descriptors.shape).astype(np.float32)
    twin /= np.linalg.norm(twin, axis=1, keepdims=True)
    query = Features(np.concatenate([ref.keypoints + 20.0, rng.uniform(0, 336, (200, 2)).astype(np.float32)]),
                     np.concatenate([ref.descriptors, twin]), np.full(400, 0.5, np.float32), ref.image_size)
    exact = HistogramOfShifts(HosConfig(precision="float32", neighbours=1)).compare(query, [ref])[0]
    low = HistogramOfShifts(HosConfig(precision="bfloat16", neighbours=1)).compare(query, [ref])[0]
    assert exact.n_matches == 200
    assert low.n_matches == 200
    assert low.dx == pytest.approx(exact.dx, abs=0.5) and low.dy == pytest.approx(exact.dy, abs=0.5)


def test_two_neighbours_vote_for_the_second_best_match_too():
    """A query point whose true match is only its second-nearest reference point (a decoy is nearer) still
    votes the true shift with `neighbours: 2`; with mutual nearest neighbours those votes are lost."""
    rng = np.random.default_rng(10)
    ref = random_features(rng, n=200)
    # decoys: near-copies of the first 150 descriptors at random positions, slightly closer to the query
    query = shifted(ref, 25.0, -6.0)
    noise = rng.normal(scale=0.05, size=(150, 64)).astype(np.float32)
    decoy_desc = query.descriptors[:150] + 0.3 * noise
    decoy_desc /= np.linalg.norm(decoy_desc, axis=1, keepdims=True)
    query.descriptors[:150] = (query.descriptors[:150] + 0.6 * noise) / np.linalg.norm(
        query.descriptors[:150] + 0.6 * noise, axis=1, keepdims=True)
    refs = Features(np.concatenate([ref.keypoints, rng.uniform(0, 336, (150, 2)).astype(np.float32)]),
                    np.concatenate([ref.descriptors, decoy_desc]), np.full(350, 0.5, np.float32), ref.image_size)
    mutual = HistogramOfShifts(HosConfig(neighbours=1, min_similarity=0.0)).compare(query, [refs])[0]
    two = HistogramOfShifts(HosConfig(neighbours=2, min_similarity=0.0)).compare(query, [refs])[0]
    assert two.dx == pytest.approx(25.0, abs=0.5) and two.dy == pytest.approx(-6.0, abs=0.5)
    assert two.peak_votes > 2 * mutual.peak_votes


@pytest.mark.parametrize("cpu_has_bf16", [False, True])
def test_the_default_matching_does_not_depend_on_the_cpu(monkeypatch, cpu_has_bf16):
    """The default configuration computes in float32 whether or not the CPU has native bfloat16, so it gives the
    same votes everywhere (torch's CPU probe is the only thing replaced: it says what this CPU cannot show)."""
    import torch

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: cpu_has_bf16)
    rng = np.random.default_rng(21)
    refs = [random_features(rng, n=200) for _ in range(5)]
    query = shifted(refs[3], 9.0, -4.0, keep=0.8, rng=rng)
    hos = HistogramOfShifts(HosConfig())
    assert hos.dtype == torch.float32
    exact = HistogramOfShifts(HosConfig(precision="float32")).compare(query, refs)
    assert [(r.similarity, r.dx, r.dy) for r in hos.compare(query, refs)] == [(r.similarity, r.dx, r.dy)
                                                                             for r in exact]
    assert int(np.argmax([r.similarity for r in exact])) == 3
    # "auto" follows the CPU: this is what the default no longer does
    auto = HistogramOfShifts(HosConfig(precision="auto"))
    assert auto.dtype == (torch.bfloat16 if cpu_has_bf16 else torch.float32)


def test_onnx_runtime_and_torch_give_the_same_matches(monkeypatch):
    """The default float32 nearest neighbours on a CPU run in ONNX Runtime (`hos.runtime: auto`); torch computes
    the same votes, in blocks of references or in one."""
    pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(8)
    refs = [random_features(rng, n=int(rng.integers(150, 400))) for _ in range(9)]
    query = shifted(refs[6], 23.0, -7.5, keep=0.6, rng=rng)
    onnx = HistogramOfShifts(HosConfig())
    torch_only = HistogramOfShifts(HosConfig(runtime="torch"))
    assert (onnx.runtime, torch_only.runtime) == ("onnxruntime", "torch")
    padded = PaddedFeatures.stack(refs)
    want = torch_only.compare(query, padded)
    for refs_per_block in (2, 9):
        monkeypatch.setattr(hos_module, "_BLOCK_BYTES", refs_per_block * len(query) * padded.valid.shape[1] * 4)
        got = onnx.compare(query, padded)
        assert [g.similarity for g in got] == pytest.approx([w.similarity for w in want], rel=1e-6)
        assert [g.n_matches for g in got] == [w.n_matches for w in want]
        for g, w in zip(got, want):
            assert (g.dx is None) == (w.dx is None)
            if w.dx is not None:
                assert (g.dx, g.dy) == pytest.approx((w.dx, w.dy), abs=1e-3)
    assert int(np.argmax([w.similarity for w in want])) == 6
    assert want[6].dx == pytest.approx(23.0, abs=0.5)
