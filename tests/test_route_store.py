"""Round trip of the route store: nodes, features, images, descriptors, commands, metadata."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from tnr_air.config import RouteStorageConfig
from tnr_air.route import NodeShift, RouteError, RouteMap, RouteWriter
from tnr_air.route.synthetic import synthetic_features, synthetic_image, synthetic_metadata, write_synthetic_route
from tnr_air.values import Pose, VelocityCommand


def _write(path, storage=None, nodes=5, keypoints=300, seed=1):
    rng = np.random.default_rng(seed)
    meta = synthetic_metadata()
    written = []
    with RouteWriter.create(path, meta, storage) as w:
        for i in range(nodes):
            f = synthetic_features(rng, keypoints)
            img = synthetic_image(rng)
            g = rng.standard_normal(128).astype(np.float32)
            cmd = VelocityCommand(1.0 + i, -0.1, 0.2, 0.3 * i)
            for k in range(3):
                w.add_command(i + 0.1 * k, 2.0 * i + 0.1 * k, VelocityCommand(0.5 * k, 0, 0, 0.1))
            shift = NodeShift(3.0 + i, -1.0, 0.7) if i else None
            w.add_node(distance_m=2.0 * i, time_s=float(i), pose=Pose(i, -i, -1.0, 0.1 * i), command=cmd,
                       image=img, features=f, global_descriptor=g, shift_from_previous=shift)
            written.append((f, img, g, cmd, shift))
    return meta, written


@pytest.mark.parametrize("encoding, min_cosine", [("float16", 0.9999), ("int8", 0.999), ("int4", 0.95)])
def test_round_trip(tmp_path, encoding, min_cosine):
    path = tmp_path / "r.db"
    meta, written = _write(path, RouteStorageConfig(descriptor_encoding=encoding))
    with RouteMap.open(path) as route:
        assert len(route) == 5
        assert route.metadata == meta
        assert route.complete
        assert np.allclose(route.distances, [0, 2, 4, 6, 8])
        assert route.global_descriptors().shape == (5, 128)
        for i, (f, img, g, cmd, shift) in enumerate(written):
            node = route.node(i)
            assert node.index == i and node.time_s == i
            assert node.pose == Pose(i, -i, -1.0, 0.1 * i)
            assert node.command == cmd
            # shift_from_previous of node i+1 is node i's shift to the next
            nxt = written[i + 1][4] if i + 1 < len(written) else None
            assert node.shift_to_next == nxt
            got = route.features(i)
            assert len(got) == len(f) and got.image_size == f.image_size and got.scale == pytest.approx(f.scale)
            assert np.abs(got.keypoints - f.keypoints).max() <= 1 / 16 + 1e-4
            assert np.allclose(np.linalg.norm(got.descriptors, axis=1), 1, atol=1e-5)
            assert (got.descriptors * f.descriptors).sum(1).min() > min_cosine
            assert np.allclose(got.scores, f.scores, atol=1e-3)
            image = route.image(i)
            assert image.shape == (336, 336, 3) and image.dtype == np.uint8
            assert np.abs(image.astype(int) - img.astype(int)).mean() < 12  # JPEG, not bit-exact
            assert np.allclose(route.global_descriptors()[i], g, rtol=1e-3, atol=1e-3)
        c = route.commands()
        assert len(c) == 15
        assert np.allclose(c.time_s[:3], [0, 0.1, 0.2]) and np.allclose(c.velocity[1], [0.5, 0, 0, 0.1])
        assert np.allclose(route.poses()[2], [2, -2, -1, 0.2])


def test_negative_index_and_out_of_range(tmp_path):
    write_synthetic_route(tmp_path / "r.db", nodes=3)
    with RouteMap.open(tmp_path / "r.db") as route:
        assert route.node(-1).index == 2
        with pytest.raises(IndexError, match="out of range"):
            route.node(3)


def test_finished_route_is_one_file(tmp_path):
    write_synthetic_route(tmp_path / "r.db", nodes=3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.db"]


def test_max_keypoints_keeps_the_strongest(tmp_path):
    rng = np.random.default_rng(0)
    f = synthetic_features(rng, 100)
    with RouteWriter.create(tmp_path / "r.db", synthetic_metadata(), RouteStorageConfig(max_keypoints=10)) as w:
        w.add_node(distance_m=0, time_s=0, pose=Pose(), command=VelocityCommand(), image=synthetic_image(rng),
                   features=f, global_descriptor=np.ones(8, np.float32))
    with RouteMap.open(tmp_path / "r.db") as route:
        got = route.features(0)
    assert len(got) == 10
    assert np.allclose(np.sort(got.scores), np.sort(f.scores)[-10:], atol=1e-3)


def test_image_resized_to_working_resolution(tmp_path):
    rng = np.random.default_rng(0)
    with RouteWriter.create(tmp_path / "r.db", synthetic_metadata()) as w:
        w.add_node(distance_m=0, time_s=0, pose=Pose(), command=VelocityCommand(),
                   image=synthetic_image(rng, 960, 720), features=synthetic_features(rng, 20),
                   global_descriptor=np.ones(8, np.float32))
    with RouteMap.open(tmp_path / "r.db") as route:
        assert route.image(0).shape == (336, 336, 3)


def test_node_size_budget_at_default_settings(tmp_path):
    # 1024 keypoints of 64-D descriptors and a 336x336 image: at most 64 KiB per node on disk, besides the
    # file's fixed part (one page per table and index, whatever the route's length)
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=12, keypoints=1024)
    write_synthetic_route(tmp_path / "empty.db", nodes=0)
    with RouteMap.open(path) as route, RouteMap.open(tmp_path / "empty.db") as empty:
        assert empty.size_bytes() <= 16 * 4096
        assert (route.size_bytes() - empty.size_bytes()) / len(route) <= 65536


def test_writer_refuses_bad_input(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "r.db"
    w = RouteWriter.create(path, synthetic_metadata())
    args = dict(time_s=0, pose=Pose(), command=VelocityCommand(), image=synthetic_image(rng),
                global_descriptor=np.ones(8, np.float32))
    w.add_node(distance_m=5.0, features=synthetic_features(rng, 20), **args)
    with pytest.raises(RouteError, match="distances along a route never decrease"):
        w.add_node(distance_m=4.0, features=synthetic_features(rng, 20), **args)
    with pytest.raises(RouteError, match="32-D"):
        w.add_node(distance_m=6.0, features=synthetic_features(rng, 20, dim=32), **args)
    with pytest.raises(RouteError, match="global descriptor has 9 values"):
        w.add_node(distance_m=6.0, features=synthetic_features(rng, 20),
                   **{**args, "global_descriptor": np.ones(9, np.float32)})
    with pytest.raises(RouteError, match="not a finite number"):
        w.add_node(distance_m=float("nan"), features=synthetic_features(rng, 20), **args)
    w.close()
    with pytest.raises(RouteError, match="closed"):
        w.add_node(distance_m=7.0, features=synthetic_features(rng, 20), **args)
    with RouteMap.open(path) as route:
        assert len(route) == 1  # refused nodes left nothing behind
    with pytest.raises(RouteError, match="already exists"):
        RouteWriter.create(path, synthetic_metadata())


def test_commands_committed_with_each_node(tmp_path):
    path = tmp_path / "r.db"
    w = write_synthetic_route(path, nodes=3, close=False)
    # another connection sees the committed nodes and their commands while the writer is still open
    with RouteMap.open(path) as route:
        assert len(route) == 3 and len(route.commands()) == 3
        assert not route.complete
    w.close()


def test_open_is_lazy(tmp_path):
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=4)
    statements = []
    conn = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)
    conn.set_trace_callback(statements.append)
    route = RouteMap._from_connection(path, conn)
    assert len(route) == 4
    assert not [s for s in statements if "node_images" in s or "node_features" in s or "node_global" in s]
    route.close()


def test_set_shift_afterwards(tmp_path):
    path = tmp_path / "r.db"
    w = write_synthetic_route(path, nodes=2, close=False)
    w.set_shift(1, NodeShift(1.5, 2.5, 0.9))
    with pytest.raises(RouteError, match="no node 2"):
        w.set_shift(2, NodeShift(0, 0, 0))
    w.close()
    with RouteMap.open(path) as route:
        assert route.node(1).shift_to_next == NodeShift(1.5, 2.5, 0.9)


def test_real_extractor_round_trip_and_setup_check(tmp_path):
    """Real features of a real photograph through the store, checked against the setup that made them."""
    import dataclasses

    import cv2
    import skimage

    from tnr_air.config import load_config
    from tnr_air.features import create_extractor
    from tnr_air.route import RouteMetadata

    cfg = load_config(overrides={"features": {"extractor": "sift", "max_keypoints": 500}})
    extractor = create_extractor(cfg.features)
    bgr = cv2.imread(str(Path(skimage.__file__).parent / "data" / "astronaut.png"))
    image = cv2.cvtColor(cv2.resize(bgr, (960, 720)), cv2.COLOR_BGR2RGB)
    feats = extractor.extract(image)
    meta = RouteMetadata.from_setup(cfg, extractor, odometry_source="dead_reckoning")
    path = tmp_path / "r.db"
    with RouteWriter.create(path, meta, cfg.route.storage) as w:
        w.add_node(distance_m=0.0, time_s=0.0, pose=Pose(), command=VelocityCommand(), image=image, features=feats,
                   global_descriptor=feats.descriptors.mean(0))
    with RouteMap.open(path, expect=RouteMetadata.from_setup(cfg, extractor)) as route:
        got = route.features(0)
        assert route.metadata.extractor == "sift" and route.metadata.descriptor_dim == 128
        assert len(got) == len(feats) and got.image_size == (960, 720)
        assert np.abs(got.keypoints - feats.keypoints).max() <= 1 / 16 + 1e-4
        assert (got.descriptors * feats.descriptors).sum(1).mean() > 0.97
    other = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, hfov_deg=70.0))
    with pytest.raises(RouteError, match="camera fx"):
        RouteMap.open(path, expect=RouteMetadata.from_setup(other, extractor))


def test_leaving_on_an_exception_keeps_the_nodes_and_marks_the_route_interrupted(tmp_path):
    path = tmp_path / "r.db"
    rng = np.random.default_rng(0)
    with pytest.raises(ZeroDivisionError):
        with RouteWriter.create(path, synthetic_metadata()) as w:
            w.add_node(distance_m=0, time_s=0, pose=Pose(), command=VelocityCommand(), image=synthetic_image(rng),
                       features=synthetic_features(rng, 20), global_descriptor=np.ones(8, np.float32))
            w.add_command(0.5, 0.1, VelocityCommand(1.0))
            1 / 0
    with RouteMap.open(path) as route:
        assert len(route) == 1 and not route.complete
        assert len(route.commands()) == 1  # the command after the last node was written on close
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.db"]


@pytest.mark.parametrize("encoding", ["int4", "int8", "float16"])
@pytest.mark.parametrize("dim", [1, 7, 64, 128])
def test_descriptor_codec_round_trip(encoding, dim):
    from tnr_air.route import codec

    rng = np.random.default_rng(dim)
    d = rng.standard_normal((50, dim)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    blob = codec.encode_descriptors(d, encoding)
    assert len(blob) == codec.descriptor_bytes(50, dim, encoding)
    back = codec.decode_descriptors(blob, 50, dim, encoding)
    assert back.shape == (50, dim) and back.dtype == np.float32
    assert (back * d).sum(1).min() > (0.95 if encoding == "int4" else 0.999)
    with pytest.raises(ValueError, match="expected"):
        codec.decode_descriptors(blob[:-1], 50, dim, encoding)


def test_keypoint_codec_range():
    from tnr_air.route import codec

    kp = np.array([[-1.0, 0.0], [8190.875, 123.456]], np.float32)
    assert np.abs(codec.decode_keypoints(codec.encode_keypoints(kp), 2) - kp).max() <= 1 / 16
    with pytest.raises(ValueError, match="outside the stored range"):
        codec.encode_keypoints(np.array([[9000.0, 1.0]]))
