"""Bytes on disk per route node for several storage settings, and what each keeps of the feature matches.

Writes small routes from real photographs (scikit-image's sample images, resized to the 336x336 working
resolution) with their XFeat features (1024 keypoints, 64-D), measures file size / nodes, and for each
descriptor encoding and keypoint limit counts the mutual-nearest-neighbour matches of a stereo pair
(motorcycle left/right) that survive, against float32 descriptors of all keypoints.

    python bench/route_size.py            # about 10 s on a laptop CPU
"""

from __future__ import annotations

import os
import sqlite3
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tnr_air.config import FeaturesConfig, RouteStorageConfig  # noqa: E402
from tnr_air.odometry import Pose  # noqa: E402
from tnr_air.route import RouteMap, RouteWriter  # noqa: E402
from tnr_air.route.codec import decode_descriptors, encode_descriptors  # noqa: E402
from tnr_air.route.synthetic import synthetic_features, synthetic_metadata  # noqa: E402
from tnr_air.vehicles.base import VelocityCommand  # noqa: E402

IMAGES = ["astronaut.png", "coffee.png", "chelsea.png", "motorcycle_left.png", "motorcycle_right.png",
          "rocket.jpg", "brick.png", "grass.png", "camera.png", "horse.png"]
SETTINGS = [  # (label, storage)
    ("float16, all keypoints", RouteStorageConfig(descriptor_encoding="float16", max_bytes_per_node=None)),
    ("int8, all keypoints", RouteStorageConfig(descriptor_encoding="int8", max_bytes_per_node=None)),
    ("int8, 512 keypoints", RouteStorageConfig(descriptor_encoding="int8", max_keypoints=512,
                                               max_bytes_per_node=None)),
    ("int4, all keypoints, q85 fixed", RouteStorageConfig(descriptor_encoding="int4", max_bytes_per_node=None)),
    ("int4, all keypoints, <= 64 KiB (default)", RouteStorageConfig()),
    ("int4, all keypoints, q75 fixed", RouteStorageConfig(jpeg_quality=75, max_bytes_per_node=None)),
    ("int4, 512 keypoints", RouteStorageConfig(max_keypoints=512, max_bytes_per_node=None)),
]


def load_images() -> list[np.ndarray]:
    import skimage

    folder = Path(skimage.__file__).parent / "data"
    out = []
    for name in IMAGES:
        bgr = cv2.imread(str(folder / name), cv2.IMREAD_COLOR)
        if bgr is not None:
            out.append(cv2.cvtColor(cv2.resize(bgr, (336, 336), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB))
    if not out:
        sys.exit("no sample images found (scikit-image's data folder)")
    return out


def extract_all(images):
    try:
        from tnr_air.features import create_extractor

        ex = create_extractor(FeaturesConfig(device="cpu", threads=2, max_keypoints=1024))
        return [ex.extract(im) for im in images], "xfeat"
    except Exception as exc:  # no weights or torch: sizes still hold, match counts do not
        print(f"(XFeat unavailable: {exc}; using random descriptors)")
        rng = np.random.default_rng(0)
        return [synthetic_features(rng, 1024, 64, (336, 336)) for _ in images], "random"


def mutual_matches(a: np.ndarray, b: np.ndarray, min_similarity: float = 0.6) -> set[tuple[int, int]]:
    s = a @ b.T
    i, j = s.argmax(1), s.argmax(0)
    keep = np.where((j[i] == np.arange(len(a))) & (s[np.arange(len(a)), i] > min_similarity))[0]
    return set(zip(keep.tolist(), i[keep].tolist()))


def matches_kept(left, right, storage: RouteStorageConfig) -> tuple[int, float]:
    base = mutual_matches(left.descriptors, right.descriptors)

    def stored(f):
        idx = np.arange(len(f))
        if storage.max_keypoints is not None and len(f) > storage.max_keypoints:
            idx = np.sort(np.argsort(-f.scores, kind="stable")[: storage.max_keypoints])
        blob = encode_descriptors(f.descriptors[idx], storage.descriptor_encoding)
        return idx, decode_descriptors(blob, len(idx), f.dim, storage.descriptor_encoding)

    li, ld = stored(left)
    ri, rd = stored(right)
    got = {(int(li[a]), int(ri[b])) for a, b in mutual_matches(ld, rd)}
    return len(got), len(base & got) / max(1, len(base))


def route_size(images, feats, storage: RouteStorageConfig, repeats: int = 2) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.db"
        with RouteWriter.create(path, synthetic_metadata(), storage) as w:
            k = 0
            for _ in range(repeats):
                for im, f in zip(images, feats):
                    w.add_node(distance_m=float(k), time_s=float(k), pose=Pose(), command=VelocityCommand(1.0),
                               image=im, features=f, global_descriptor=np.ones(256, np.float32))
                    for c in range(10):  # 10 commands per node, as at a 20 Hz loop and 0.5 s per node
                        w.add_command(k + 0.1 * c, float(k), VelocityCommand(1.0))
                    k += 1
        with RouteMap.open(path) as route:
            per_node = route.size_bytes() / len(route)
        conn = sqlite3.connect(path)
        jpeg, quality = conn.execute("SELECT AVG(LENGTH(jpeg)), AVG(quality) FROM node_images").fetchone()
        max_jpeg = conn.execute("SELECT MAX(LENGTH(jpeg)) FROM node_images").fetchone()[0]
        feat = conn.execute("SELECT AVG(LENGTH(keypoints) + LENGTH(descriptors) + LENGTH(scores)) "
                            "FROM node_features").fetchone()[0]
        biggest = conn.execute(
            "SELECT MAX(LENGTH(i.jpeg) + LENGTH(f.keypoints) + LENGTH(f.descriptors) + LENGTH(f.scores) "
            "+ LENGTH(g.vector)) FROM node_images i JOIN node_features f USING (idx) JOIN node_global g USING (idx)"
        ).fetchone()[0]
        conn.close()
    return dict(per_node=per_node, jpeg=jpeg, max_jpeg=max_jpeg, quality=quality, features=feat, biggest=biggest)


def main() -> None:
    images = load_images()
    feats, kind = extract_all(images)
    left = feats[IMAGES.index("motorcycle_left.png")] if kind == "xfeat" else feats[0]
    right = feats[IMAGES.index("motorcycle_right.png")] if kind == "xfeat" else feats[1]
    print(f"{len(images)} images at 336x336, {kind} features, {np.mean([len(f) for f in feats]):.0f} keypoints "
          f"of 64-D; global descriptor 256 x float16; 10 commands per node\n")
    header = (f"{'setting':<42} {'KiB/node':>8} {'max node':>8} {'features':>8} {'JPEG avg':>8} {'JPEG max':>8} {'quality':>7} "
              f"{'matches':>7} {'kept':>6}")
    print(header)
    print("-" * len(header))
    for label, storage in SETTINGS:
        s = route_size(images, feats, storage)
        n, kept = matches_kept(left, right, storage)
        print(f"{label:<42} {s['per_node'] / 1024:8.1f} {s['biggest'] / 1024:8.1f} {s['features'] / 1024:8.1f} {s['jpeg'] / 1024:8.1f} "
              f"{s['max_jpeg'] / 1024:8.1f} {s['quality']:7.1f} {n:7d} {kept:6.1%}")
    print("\nKiB/node: file size / nodes (1 KiB = 1024 bytes); max node: the largest node's blobs (image, features,"
          "\nglobal descriptor) without SQLite's overhead; features: keypoints + descriptors + scores;"
          "\nmatches: mutual nearest neighbours (cosine > 0.6) of the stereo pair; kept: share of the float32,"
          "\nall-keypoint matches that survive the encoding.")


if __name__ == "__main__":
    main()
