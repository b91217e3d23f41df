"""Damaged, foreign and incompatible route files give a RouteError that names the file and the problem."""

from __future__ import annotations

import dataclasses
import os
import sqlite3

import numpy as np
import pytest

from tnr_air.route import CameraIntrinsics, RouteError, RouteMap
from tnr_air.route.inspection import verify
from tnr_air.route.synthetic import synthetic_metadata, write_synthetic_route


@pytest.fixture
def route_path(tmp_path):
    path = tmp_path / "taught.db"
    write_synthetic_route(path, nodes=12, keypoints=512)
    return path


def _read_everything(path):
    with RouteMap.open(path) as route:
        for i in range(len(route)):
            route.node(i)
            route.features(i)
            route.image(i)
        route.global_descriptors()
        route.commands()


def _expect_error(path, match):
    with pytest.raises(RouteError, match=match) as info:
        _read_everything(path)
    assert str(path) in str(info.value)
    report = verify(path)
    assert not report.ok and any(str(path) in p or p.startswith("sqlite integrity check") for p in report.problems)
    return str(info.value)


@pytest.mark.parametrize("keep", [0.5, 0.37])
def test_truncated(route_path, keep):
    size = route_path.stat().st_size
    with open(route_path, "r+b") as fh:
        fh.truncate(int(size * keep))
    _expect_error(route_path, "truncated")


def test_truncated_to_a_few_bytes(route_path):
    with open(route_path, "r+b") as fh:
        fh.truncate(50)
    _expect_error(route_path, "truncated")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.db"
    path.write_bytes(b"")
    _expect_error(path, "not a route file: the file is empty")


def test_header_overwritten(route_path):
    with open(route_path, "r+b") as fh:
        fh.write(os.urandom(100))
    _expect_error(route_path, "not a route file: no SQLite header")


def test_header_fields_overwritten(route_path):
    # keep the magic string, damage page size and counters
    with open(route_path, "r+b") as fh:
        fh.seek(16)
        fh.write(b"\x12\x34" + os.urandom(80))
    _expect_error(route_path, "damaged")


@pytest.mark.parametrize("seed", range(4))
def test_garbage_in_middle_pages(route_path, seed):
    rng = np.random.default_rng(seed)
    size = route_path.stat().st_size
    with open(route_path, "r+b") as fh:
        for _ in range(3):
            fh.seek(int(rng.integers(size // 4, 3 * size // 4)))
            fh.write(rng.integers(0, 256, 2000, dtype=np.uint8).tobytes())
    _expect_error(route_path, "damaged")


def test_single_flipped_byte_in_a_blob_is_caught(route_path):
    # a flip inside image or descriptor data leaves SQLite's structure intact: the checksums catch it
    with open(route_path, "r+b") as fh:
        # past a page's first bytes: the last overflow page of a blob starts with a next-page pointer no reader follows
        fh.seek(route_path.stat().st_size // 2 + 64)
        b = fh.read(1)
        fh.seek(-1, os.SEEK_CUR)
        fh.write(bytes([b[0] ^ 0x5A]))
    _expect_error(route_path, "damaged")


def test_text_file(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("this is not a route\n" * 100)
    _expect_error(path, "not a route file: no SQLite header")


def test_other_sqlite_database(tmp_path):
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE people (name TEXT)")
    conn.commit()
    conn.close()
    msg = _expect_error(path, "not a route file: an SQLite database with tables people")
    assert "tnr-air route mark" in msg


def test_newer_schema(route_path):
    conn = sqlite3.connect(route_path)
    conn.execute("PRAGMA user_version=99")
    conn.commit()
    conn.close()
    _expect_error(route_path, "schema version 99 is newer than this tnr-air reads \\(3\\); upgrade")


def test_missing_file(tmp_path):
    with pytest.raises(RouteError, match="no such route file") as info:
        RouteMap.open(tmp_path / "nope.db")
    assert "nope.db" in str(info.value)


def test_damaged_metadata(route_path):
    conn = sqlite3.connect(route_path)
    conn.execute("DELETE FROM meta WHERE key='extractor'")
    conn.commit()
    conn.close()
    _expect_error(route_path, "metadata is damaged: missing extractor")


def test_verify_passes_a_sound_route(route_path):
    report = verify(route_path)
    assert report.ok and report.nodes_checked == 12
    assert all("no route index" in n for n in report.notes)  # the writer alone does not make it: teaching does


# --- compatibility with the configured setup ------------------------------------------------------------------

def test_same_setup_is_compatible(route_path):
    RouteMap.open(route_path, expect=synthetic_metadata()).close()


@pytest.mark.parametrize("change, match", [
    (dict(extractor="aliked"), "extractor is 'xfeat', configured 'aliked'"),
    (dict(weights_hash="ffff"), "weights hash is 0123456789abcdef, configured ffff"),
    (dict(descriptor_dim=128), "descriptor dimension is 64, configured 128"),
    (dict(working_width=480), "working resolution is 336x336, configured 480x336"),
    (dict(camera=CameraIntrinsics(960, 720, 600.0, 550.0, 479.5, 359.5)), "camera fx is 550.00 px, configured 600.00"),
    (dict(camera=CameraIntrinsics(1280, 720, 550.0, 550.0, 479.5, 359.5)), "camera resolution is 960x720"),
])
def test_incompatible_setup_refused(route_path, change, match):
    expected = dataclasses.replace(synthetic_metadata(), **change)
    with pytest.raises(RouteError, match=match) as info:
        RouteMap.open(route_path, expect=expected)
    assert str(route_path) in str(info.value) and "another setup" in str(info.value)
    with RouteMap.open(route_path) as route:
        with pytest.raises(RouteError, match=match):
            route.check_compatible(expected)
