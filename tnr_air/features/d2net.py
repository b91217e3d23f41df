"""D2-Net (Dusmanu et al., CVPR 2019): detect-and-describe on one dense VGG16 feature map.

The test-time network of the original release, re-implemented here: VGG16 up to conv4_3, with pool3 replaced
by a stride-1 2x2 average pool and conv4_1..conv4_3 dilated by 2, so the 512-channel map has output stride 4.
A keypoint is a position that is the maximum over channels, a 3x3 local maximum in its channel and not on an
edge (Hessian test); it is refined to sub-pixel precision by one Newton step. Its descriptor is the
L2-normalised feature vector there, its score the activation.

Weights: the authors' `d2_tf.pth` (https://dusmanu.com/files/d2-net/d2_tf.pth), at the path in
`features.weights`; it is never downloaded at run time.

Positions follow the original code exactly: a feature-map cell i maps to working-image pixel 4 * i + 1.5
(two "x2 + 0.5" steps, one per stride-2 pooling). The stride-1 average pool's half-cell shift is not
counted there, so keypoints sit about 2 px up-left of their receptive-field centres at scale 1; a
constant offset cancels in image-to-image shifts.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from tnr_air.config import FeaturesConfig
from tnr_air.features.base import Extractor, FeatureError, select_device
from tnr_air.features.weights import file_hash

WEIGHTS_URL = "https://dusmanu.com/files/d2-net/d2_tf.pth"
WEIGHTS_NAME = "d2_tf.pth"
KEY_PREFIX = "dense_feature_extraction.model."

# Caffe preprocessing of the released weights: BGR order, 0..255, minus the ImageNet mean (B, G, R).
CAFFE_MEAN_BGR = (103.939, 116.779, 123.68)

MULTISCALE_SCALES = (0.5, 1.0, 2.0)
EDGE_RATIO = 5.0  # principal-curvature ratio above which a maximum counts as an edge
MAX_OFFSET = 0.5  # sub-pixel steps at or beyond half a cell mean the quadratic fit is unreliable
POOLINGS = 2  # stride-2 poolings before the dense map

# (index in nn.Sequential, in channels, out channels, dilation) of each conv, as in D2-Net's model.
CONV_LAYERS = (
    (0, 3, 64, 1), (2, 64, 64, 1),  # conv1_1, conv1_2, then max pool at 4
    (5, 64, 128, 1), (7, 128, 128, 1),  # conv2_1, conv2_2, then max pool at 9
    (10, 128, 256, 1), (12, 256, 256, 1), (14, 256, 256, 1),  # conv3_1..3, then avg pool s1 at 16
    (17, 256, 512, 2), (19, 512, 512, 2), (21, 512, 512, 2),  # conv4_1..3, dilated
)
DESCRIPTOR_DIM = 512


def expected_state_shapes() -> dict[str, tuple[int, ...]]:
    """Key -> tensor shape of every parameter in a D2-Net state dict (under the checkpoint's 'model')."""
    shapes: dict[str, tuple[int, ...]] = {}
    for index, cin, cout, _ in CONV_LAYERS:
        shapes[f"{KEY_PREFIX}{index}.weight"] = (cout, cin, 3, 3)
        shapes[f"{KEY_PREFIX}{index}.bias"] = (cout,)
    return shapes


def build_dense_network():
    """VGG16 trunk of D2-Net's test-time model: (1, 3, H, W) caffe image -> (1, 512, H//4 - 1, W//4 - 1).

    Module indices match the original nn.Sequential, so its state dict loads unchanged (without the prefix).
    """
    from torch import nn

    convs = {index: (cin, cout, dilation) for index, cin, cout, dilation in CONV_LAYERS}
    layers: list = []
    for index in range(CONV_LAYERS[-1][0] + 1):
        if index in convs:
            cin, cout, dilation = convs[index]
            layers.append(nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation))
        elif index in (4, 9):
            layers.append(nn.MaxPool2d(2, stride=2))
        elif index == 16:
            layers.append(nn.AvgPool2d(2, stride=1))
        else:
            layers.append(nn.ReLU(inplace=True))
    layers.append(nn.ReLU(inplace=True))  # the test-time model keeps a ReLU on conv4_3 (use_relu=True)
    return nn.Sequential(*layers)


def check_state_dict(state) -> dict:
    """Validate a D2-Net state dict strictly: every key present, none extra, every shape right.

    Returns the dict without the `dense_feature_extraction.model.` prefix, as float32 tensors.
    """
    import torch

    if not isinstance(state, dict):
        raise FeatureError(f"D2-Net state dict must be a mapping, got {type(state).__name__}")
    expected = expected_state_shapes()
    missing = [k for k in expected if k not in state]
    if missing:
        raise FeatureError(f"D2-Net weights: missing key {missing[0]!r} (expected shape {expected[missing[0]]})"
                           + (f" and {len(missing) - 1} more" if len(missing) > 1 else ""))
    unexpected = sorted(str(k) for k in state if k not in expected)
    if unexpected:
        raise FeatureError(f"D2-Net weights: unexpected key {unexpected[0]!r}"
                           + (f" and {len(unexpected) - 1} more" if len(unexpected) > 1 else "")
                           + f"; a d2_tf.pth state dict has exactly the {len(expected)} keys {KEY_PREFIX}*")
    out = {}
    for key, shape in expected.items():
        value = state[key]
        if not isinstance(value, torch.Tensor):
            raise FeatureError(f"D2-Net weights: {key!r} must be a tensor, got {type(value).__name__}")
        if tuple(value.shape) != shape:
            raise FeatureError(f"D2-Net weights: {key!r} has shape {tuple(value.shape)}, expected {shape}")
        if not value.is_floating_point():
            raise FeatureError(f"D2-Net weights: {key!r} must be floating point, got {value.dtype}")
        out[key[len(KEY_PREFIX):]] = value.float()
    return out


def load_d2net_weights(path: str | None) -> tuple[Path, dict]:
    """Read and check `d2_tf.pth`; returns its path and the prefix-free state dict (see check_state_dict)."""
    import torch

    how_to_get = (f"download {WEIGHTS_NAME} from the D2-Net authors' release ({WEIGHTS_URL}, see "
                  f"github.com/mihaidusmanu/d2-net) and set features.weights in the platform config to its "
                  f"path; nothing is downloaded at run time")
    if path is None:
        raise FeatureError(f"the d2net extractor needs the weights file {WEIGHTS_NAME}, but features.weights "
                           f"is not set: {how_to_get}")
    p = Path(path).expanduser()
    if not p.is_file():
        raise FeatureError(f"D2-Net weights file {str(p)!r} (features.weights) not found: {how_to_get}")
    try:
        # the authors' checkpoints may carry the training arguments next to the weights
        with torch.serialization.safe_globals([argparse.Namespace]):
            checkpoint = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a bad file
        raise FeatureError(f"{p}: cannot read D2-Net weights ({WEIGHTS_NAME}): {exc}") from exc
    if not isinstance(checkpoint, dict) or "model" not in checkpoint:
        raise FeatureError(f"{p}: not a D2-Net checkpoint: expected a dict with the state dict under 'model' "
                           f"(as in {WEIGHTS_NAME})")
    return p, check_state_dict(checkpoint["model"])


# --- detection on a dense map ---------------------------------------------------------------------------------

def _finite_differences(fmap, points):
    """Derivatives of each point's channel map by central differences, zero outside the map.

    fmap: (C, H, W); points: (N, 3) long (channel, i, j). Returns di, dj, dii, dij, djj, each (N,).
    Zero padding matches the original's padded 3x3 convolutions.
    """
    import torch.nn.functional as F

    padded = F.pad(fmap, (1, 1, 1, 1))
    c, i, j = points[:, 0], points[:, 1] + 1, points[:, 2] + 1

    def at(di: int, dj: int):
        return padded[c, i + di, j + dj]

    centre = at(0, 0)
    di = 0.5 * (at(1, 0) - at(-1, 0))
    dj = 0.5 * (at(0, 1) - at(0, -1))
    dii = at(-1, 0) - 2 * centre + at(1, 0)
    djj = at(0, -1) - 2 * centre + at(0, 1)
    dij = 0.25 * (at(-1, -1) - at(-1, 1) - at(1, -1) + at(1, 1))
    return di, dj, dii, dij, djj


def hard_detection(fmap, edge_ratio: float = EDGE_RATIO):
    """D2-Net's hard detection on one dense map.

    fmap: (C, H, W) float. Returns (N, 3) long (channel, i, j) of the points that are the maximum over
    channels, a 3x3 local maximum in their channel, and not edge-like: det(H) > 0 and
    tr(H)^2 / det(H) <= (r + 1)^2 / r. Ordered like torch.nonzero (channel, then row, then column).
    The Hessian is only evaluated at the candidates, which gives the same set as the dense original.
    """
    import torch
    import torch.nn.functional as F

    if fmap.dim() != 3:
        raise FeatureError(f"hard_detection expects a (C, H, W) map, got shape {tuple(fmap.shape)}")
    is_depth_max = fmap == fmap.amax(dim=0, keepdim=True)
    is_local_max = fmap == F.max_pool2d(fmap[None], 3, stride=1, padding=1)[0]
    candidates = torch.nonzero(is_depth_max & is_local_max)
    if candidates.shape[0] == 0:
        return candidates
    _, _, dii, dij, djj = _finite_differences(fmap, candidates)
    det = dii * djj - dij * dij
    trace = dii + djj
    threshold = (edge_ratio + 1) ** 2 / edge_ratio
    # flat points give 0/0 = nan, which fails the comparison, as in the original
    not_edge = (trace * trace / det <= threshold) & (det > 0)
    return candidates[not_edge]


def subpixel_offsets(fmap, points):
    """One Newton step per point on its channel map: offset = -H^-1 grad.

    fmap: (C, H, W); points: (N, 3) long (channel, i, j). Returns (N, 2) float (di, dj) in map cells.
    """
    import torch

    di, dj, dii, dij, djj = _finite_differences(fmap, points)
    det = dii * djj - dij * dij
    step_i = -(djj * di - dij * dj) / det
    step_j = -(-dij * di + dii * dj) / det
    return torch.stack([step_i, step_j], dim=1)


def bilinear_features(fmap, positions):
    """Sample a dense map at sub-pixel positions.

    fmap: (C, H, W); positions: (N, 2) float (i, j) in map cells. Returns descriptors (N, C) and a (N,) bool
    mask of the positions whose four neighbouring cells all lie inside the map (the others give zeros).
    """
    import torch

    _, h, w = fmap.shape
    i, j = positions[:, 0], positions[:, 1]
    i0, j0 = torch.floor(i).long(), torch.floor(j).long()
    i1, j1 = torch.ceil(i).long(), torch.ceil(j).long()
    valid = (i0 >= 0) & (j0 >= 0) & (i1 < h) & (j1 < w)
    i0, j0, i1, j1 = (t.clamp(0, n - 1) for t, n in ((i0, h), (j0, w), (i1, h), (j1, w)))
    fi, fj = (i - i0.float())[:, None], (j - j0.float())[:, None]
    sampled = ((1 - fi) * (1 - fj) * fmap[:, i0, j0].t() + (1 - fi) * fj * fmap[:, i0, j1].t()
               + fi * (1 - fj) * fmap[:, i1, j0].t() + fi * fj * fmap[:, i1, j1].t())
    return sampled * valid[:, None], valid


def map_to_image(positions, poolings: int = POOLINGS):
    """Feature-map cells -> network-input pixels, as D2-Net's upscale_positions: pos * 2 + 0.5 per pooling."""
    for _ in range(poolings):
        positions = positions * 2 + 0.5
    return positions


class D2NetExtractor(Extractor):
    """D2-Net with the authors' `d2_tf.pth` weights; single scale, or D2-Net's 0.5/1/2 pyramid."""

    name = "d2net"

    def __init__(self, cfg: FeaturesConfig):
        super().__init__(cfg)
        import torch

        self._torch = torch
        self._weights, state = load_d2net_weights(cfg.weights)
        self.device = select_device(cfg.device)
        network = build_dense_network()
        network.load_state_dict(state, strict=True)
        self.network = network.eval().to(self.device)
        self._mean = torch.tensor(CAFFE_MEAN_BGR, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        self.scales = MULTISCALE_SCALES if cfg.multiscale else (1.0,)
        self.version = "d2net-multiscale" if cfg.multiscale else "d2net"

    @property
    def descriptor_dim(self) -> int:
        return DESCRIPTOR_DIM

    def weights_hash(self) -> str:
        return file_hash(str(self._weights))

    def preprocess(self, rgb: np.ndarray):
        """(H, W, 3) uint8 RGB -> (1, 3, H, W) float32 caffe input (BGR, 0..255, mean subtracted)."""
        torch = self._torch
        x = torch.from_numpy(np.ascontiguousarray(rgb)).to(self.device).permute(2, 0, 1)[None].float()
        return x.flip(1) - self._mean

    def dense_features(self, image):
        """(1, 3, H, W) caffe input -> (1, 512, H//4 - 1, W//4 - 1) dense map (output stride 4)."""
        return self.network(image)

    def _extract(self, rgb: np.ndarray):
        torch = self._torch
        with torch.inference_mode():
            keypoints_ij, descriptors, scores = self._pyramid(self.preprocess(rgb))
        if scores.shape[0] > self.cfg.max_keypoints:
            keep = torch.argsort(scores, descending=True, stable=True)[: self.cfg.max_keypoints]
            keypoints_ij, descriptors, scores = keypoints_ij[keep], descriptors[keep], scores[keep]
        keypoints_xy = keypoints_ij.flip(1)
        return (keypoints_xy.cpu().numpy(), descriptors.cpu().numpy(), scores.cpu().numpy())

    def _pyramid(self, image):
        """D2-Net's process_multiscale on a (1, 3, H, W) caffe image.

        Coarse to fine, each level's map is summed with the previous (summed) map resized to it; points
        detected at a coarser level ban their cells at finer levels. Returns keypoints (N, 2) float (i, j) in
        pixels of `image`, descriptors (N, 512) L2-normalised, scores (N,) = summed activation / levels summed.
        """
        torch = self._torch
        import torch.nn.functional as F

        _, _, h_image, w_image = image.shape
        all_keypoints, all_descriptors, all_scores = [], [], []
        previous = None
        banned = None
        levels = 0
        for scale in self.scales:
            h_level, w_level = math.floor(h_image * scale), math.floor(w_image * scale)
            if min(h_level, w_level) < 4 * (POOLINGS + 1):
                continue  # no dense map worth detecting on: at least two cells per axis are needed
            level_image = image if scale == 1.0 else F.interpolate(
                image, size=(h_level, w_level), mode="bilinear", align_corners=True)
            fmap = self.dense_features(level_image)[0]
            _, h, w = fmap.shape
            if previous is not None:
                fmap = fmap + F.interpolate(previous[None], size=(h, w), mode="bilinear", align_corners=True)[0]
            levels += 1

            points = hard_detection(fmap)
            if banned is not None:
                banned = F.interpolate(banned[None, None].float(), size=(h, w))[0, 0] > 0  # nearest
                points = points[~banned[points[:, 1], points[:, 2]]]
            else:
                banned = torch.zeros((h, w), dtype=torch.bool, device=fmap.device)
            banned[points[:, 1], points[:, 2]] = True  # before the offset check, as the original

            offsets = subpixel_offsets(fmap, points)
            keep = (offsets.abs() < MAX_OFFSET).all(dim=1)
            points, offsets = points[keep], offsets[keep]
            positions = points[:, 1:].float() + offsets
            raw, inside = bilinear_features(fmap, positions)
            points, positions, raw = points[inside], positions[inside], raw[inside]

            keypoints = map_to_image(positions)
            keypoints = keypoints * torch.tensor([h_image / h_level, w_image / w_level], device=fmap.device)
            all_keypoints.append(keypoints)
            all_descriptors.append(F.normalize(raw, dim=1))
            all_scores.append(fmap[points[:, 0], points[:, 1], points[:, 2]] / levels)
            previous = fmap
        if not all_keypoints:
            device = image.device
            return (torch.zeros((0, 2), device=device), torch.zeros((0, DESCRIPTOR_DIM), device=device),
                    torch.zeros((0,), device=device))
        return torch.cat(all_keypoints), torch.cat(all_descriptors), torch.cat(all_scores)
