"""D2-Net backend: strict weight loading, the network's geometry, hard detection, and extraction on real images.

The authors' weights cannot be fetched here, so a state dict with exactly their keys and shapes is generated
(Kaiming init, fixed seed). That checks loading, shapes and the detection path, not descriptor quality.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from skimage import data

from tnr_air.config import FeaturesConfig
from tnr_air.features import FeatureError, create_extractor
from tnr_air.features.d2net import (
    DESCRIPTOR_DIM, KEY_PREFIX, build_dense_network, expected_state_shapes, hard_detection, map_to_image,
    subpixel_offsets)

torch.set_num_threads(2)


def make_state_dict(seed: int = 0) -> dict:
    """A d2_tf.pth-shaped state dict: Kaiming-normal conv weights, small biases."""
    generator = torch.Generator().manual_seed(seed)
    state = {}
    for key, shape in expected_state_shapes().items():
        if key.endswith(".weight"):
            fan_in = shape[1] * shape[2] * shape[3]
            state[key] = torch.randn(shape, generator=generator) * math.sqrt(2.0 / fan_in)
        else:
            state[key] = torch.randn(shape, generator=generator) * 0.01
    return state


@pytest.fixture(scope="module")
def state_dict() -> dict:
    return make_state_dict()


@pytest.fixture(scope="module")
def weights_path(tmp_path_factory, state_dict) -> str:
    path = tmp_path_factory.mktemp("d2net") / "d2_tf.pth"
    torch.save({"model": state_dict}, path)
    return str(path)


def config(weights, **overrides) -> FeaturesConfig:
    values = dict(extractor="d2net", weights=weights, working_width=160, working_height=120,
                  max_keypoints=64, device="cpu")
    values.update(overrides)
    return FeaturesConfig(**values)


@pytest.fixture(scope="module")
def extractor(weights_path):
    return create_extractor(config(weights_path))


# --- weights ---------------------------------------------------------------------------------------------------

def test_state_dict_keys_match_the_network():
    network_keys = {KEY_PREFIX + k: tuple(v.shape) for k, v in build_dense_network().state_dict().items()}
    assert network_keys == expected_state_shapes()


def test_loads_and_hashes(extractor, weights_path):
    assert extractor.descriptor_dim == DESCRIPTOR_DIM
    assert len(extractor.weights_hash()) == 16
    conv = extractor.network[21]
    assert conv.dilation == (2, 2) and conv.padding == (2, 2)


@pytest.mark.parametrize("change", ["missing", "misshaped", "extra"])
def test_bad_state_dict_names_the_key(tmp_path, state_dict, change):
    state = dict(state_dict)
    key = f"{KEY_PREFIX}19.weight"
    if change == "missing":
        del state[key]
    elif change == "misshaped":
        state[key] = torch.zeros(512, 256, 3, 3)
    else:
        key = f"{KEY_PREFIX}23.weight"
        state[key] = torch.zeros(512, 512, 3, 3)
    path = tmp_path / "d2_tf.pth"
    torch.save({"model": state}, path)
    with pytest.raises(FeatureError) as info:
        create_extractor(config(str(path)))
    message = str(info.value)
    assert key in message
    if change == "misshaped":
        assert "(512, 256, 3, 3)" in message and "(512, 512, 3, 3)" in message


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "d2_tf.pth"
    path.write_bytes(b"not a torch file")
    with pytest.raises(FeatureError, match="cannot read"):
        create_extractor(config(str(path)))
    torch.save({"state": {}}, path)
    with pytest.raises(FeatureError, match="'model'"):
        create_extractor(config(str(path)))


@pytest.mark.parametrize("weights", [None, "/nonexistent/d2.pth"])
def test_missing_weights_say_where_to_get_them(weights):
    with pytest.raises(FeatureError) as info:
        create_extractor(config(weights))
    message = str(info.value)
    assert "d2_tf.pth" in message and "https://dusmanu.com/files/d2-net/d2_tf.pth" in message
    assert "features.weights" in message


# --- network geometry ------------------------------------------------------------------------------------------

def test_output_stride_is_4(extractor):
    image = extractor.preprocess(np.zeros((120, 160, 3), np.uint8))
    with torch.inference_mode():
        fmap = extractor.dense_features(image)
    # two stride-2 max pools, then the 2x2 stride-1 average pool drops one cell
    assert tuple(fmap.shape) == (1, 512, 120 // 4 - 1, 160 // 4 - 1)
    assert (fmap >= 0).all()  # conv4_3 keeps its ReLU


def test_caffe_preprocessing(extractor):
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0] = 200  # red
    x = extractor.preprocess(rgb)[0, :, 0, 0].tolist()
    assert x == pytest.approx([-103.939, -116.779, 200 - 123.68], abs=1e-4)  # B, G, R


def test_map_to_image_follows_upscale_positions():
    cells = torch.tensor([[0.0, 0.0], [10.0, 2.25]])
    assert map_to_image(cells).tolist() == [[1.5, 1.5], [41.5, 10.5]]


# --- hard detection --------------------------------------------------------------------------------------------

def gaussian(h, w, ci, cj, si, sj):
    i = torch.arange(h, dtype=torch.float64)[:, None]
    j = torch.arange(w, dtype=torch.float64)[None, :]
    return torch.exp(-((i - ci) ** 2) / (2 * si ** 2) - ((j - cj) ** 2) / (2 * sj ** 2))


def test_detects_the_planted_maximum_with_subpixel_offset():
    fmap = torch.zeros(4, 21, 25, dtype=torch.float64)
    fmap[2] = 3 * gaussian(21, 25, 8.2, 14.85, 2.0, 2.0)
    fmap[1] = 0.5 * gaussian(21, 25, 8.0, 15.0, 6.0, 6.0)  # weaker everywhere near the peak
    points = hard_detection(fmap)
    assert points.tolist() == [[2, 8, 15]]
    offsets = subpixel_offsets(fmap, points)[0]
    assert offsets[0].item() == pytest.approx(0.2, abs=0.05)
    assert offsets[1].item() == pytest.approx(-0.15, abs=0.05)


def test_rejects_an_edge_like_ridge():
    fmap = torch.zeros(2, 21, 25, dtype=torch.float64)
    # a ridge along the rows with a faint bump: a strict local maximum, but with curvature ratio > 5
    fmap[0] = gaussian(21, 25, 10, 12, 40.0, 1.2)
    assert hard_detection(fmap).shape[0] == 0
    # the same peak, isotropic, is kept
    fmap[0] = gaussian(21, 25, 10, 12, 2.0, 2.0)
    assert hard_detection(fmap).tolist() == [[0, 10, 12]]


def test_edge_threshold_is_ratio_5():
    fmap = torch.zeros(1, 31, 31, dtype=torch.float64)
    fmap[0] = gaussian(31, 31, 15, 15, 2.0, 2.0 * math.sqrt(2))  # finite-difference ratio ~2: kept
    assert hard_detection(fmap).shape[0] == 1
    fmap[0] = gaussian(31, 31, 15, 15, 1.5, 1.5 * math.sqrt(10))  # ratio ~9: an edge
    assert hard_detection(fmap).shape[0] == 0


def dense_reference(fmap, edge_ratio=5.0):
    """Hard detection written densely, with 3x3 convolutions over every channel."""
    c, h, w = fmap.shape
    flat = fmap[:, None]

    def conv(kernel):
        return F.conv2d(flat, torch.tensor(kernel, dtype=fmap.dtype).view(1, 1, 3, 3), padding=1)[:, 0]

    dii = conv([[0, 1, 0], [0, -2, 0], [0, 1, 0]])
    djj = conv([[0, 0, 0], [1, -2, 1], [0, 0, 0]])
    dij = conv([[0.25, 0, -0.25], [0, 0, 0], [-0.25, 0, 0.25]])
    det = dii * djj - dij ** 2
    not_edge = ((dii + djj) ** 2 / det <= (edge_ratio + 1) ** 2 / edge_ratio) & (det > 0)
    depth_max = fmap == fmap.max(dim=0, keepdim=True).values
    local_max = fmap == F.max_pool2d(fmap[None], 3, stride=1, padding=1)[0]
    return torch.nonzero(depth_max & local_max & not_edge)


def test_sparse_detection_equals_the_dense_formulation():
    generator = torch.Generator().manual_seed(3)
    fmap = F.relu(torch.randn(16, 30, 40, generator=generator, dtype=torch.float64))
    fmap = F.avg_pool2d(fmap[None], 3, stride=1, padding=1)[0]  # smooth a little, like a conv output
    points = hard_detection(fmap)
    assert points.shape[0] > 10
    assert torch.equal(points, dense_reference(fmap))


# --- extraction ------------------------------------------------------------------------------------------------

def check_features(features, width, height, max_keypoints):
    assert features.image_size == (width, height)
    assert features.descriptors.shape == (len(features), DESCRIPTOR_DIM)
    assert len(features) <= max_keypoints
    if len(features):
        assert np.isfinite(features.keypoints).all() and np.isfinite(features.scores).all()
        # pixel centres are integers, so the image spans [-0.5, size - 0.5]
        x, y = features.keypoints[:, 0], features.keypoints[:, 1]
        assert (x >= -0.5).all() and (x <= width - 0.5).all()
        assert (y >= -0.5).all() and (y <= height - 0.5).all()
        np.testing.assert_allclose(np.linalg.norm(features.descriptors, axis=1), 1.0, atol=1e-5)
        assert (features.scores >= 0).all()


def test_extracts_on_a_photo(extractor):
    image = data.astronaut()  # 512x512 RGB, resized to the 160x120 working resolution
    features = extractor.extract(image)
    check_features(features, 512, 512, 64)
    assert len(features) >= 16


@pytest.mark.parametrize("name", ["black", "white", "tiny", "gray"])
def test_degenerate_images_do_not_crash(extractor, name):
    if name == "black":
        image = np.zeros((120, 160, 3), np.uint8)
    elif name == "white":
        image = np.full((120, 160, 3), 255, np.uint8)
    elif name == "tiny":
        image = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    else:
        image = data.camera()  # 2-D grayscale
    features = extractor.extract(image)
    check_features(features, image.shape[1], image.shape[0], 64)


def test_multiscale(weights_path):
    extractor = create_extractor(config(weights_path, multiscale=True, working_width=64, working_height=48,
                                        max_keypoints=32))
    assert extractor.scales == (0.5, 1.0, 2.0)
    features = extractor.extract(data.astronaut())
    check_features(features, 512, 512, 32)
    assert len(features) > 0


@pytest.mark.parametrize("sx,sy", [(24, 10), (-37, 0)])
def test_finds_known_shift_between_crops_with_generated_weights(weights_path, sx, sy):
    """The network and detector are exercised end to end; a pure translation needs no trained weights."""
    import skimage.data

    from tnr_air.config import HosConfig
    from tnr_air.vpr.hos import HistogramOfShifts

    photo = skimage.data.astronaut()
    x0, y0, w, h = 100, 110, 224, 192
    teach = photo[y0:y0 + h, x0:x0 + w]
    repeat = photo[y0 + sy:y0 + sy + h, x0 + sx:x0 + sx + w]
    ext = create_extractor(config(weights_path, working_width=w, working_height=h, keep_aspect=False,
                                  max_keypoints=512))
    r = HistogramOfShifts(HosConfig()).compare(ext.extract(repeat), [ext.extract(teach)])[0]
    assert r.has_shift
    assert abs(r.dx + sx) <= 2.0 and abs(r.dy + sy) <= 2.0, (r.dx, r.dy)
