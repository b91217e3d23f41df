"""The route index (schema 2): impostor levels and VLAD made once the route is taught, schema-1 routes upgraded
safely, never misread. Real SQLite files, the real recogniser."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from tnr_air.cli import main
from tnr_air.config import load_config
from tnr_air.route import RouteError, RouteMap, RouteWriter
from tnr_air.route.store import INDEX_TABLES
from tnr_air.route.synthetic import write_synthetic_route
from tnr_air.route.upgrade import ensure_route_index, impostor_settings


def as_schema_1(path) -> None:
    """What a route written before schema 2 holds: the same tables without the route index."""
    conn = sqlite3.connect(path)
    for table in INDEX_TABLES:
        conn.execute(f"DROP TABLE {table}")
    conn.execute("DELETE FROM meta WHERE key IN ('impostor', 'vlad')")
    conn.execute("UPDATE meta SET value='1' WHERE key='schema_version'")
    conn.execute("PRAGMA user_version=1")
    conn.commit()
    conn.close()


@pytest.fixture
def old_route(tmp_path):
    path = tmp_path / "old.db"
    write_synthetic_route(path, nodes=12, keypoints=128)
    as_schema_1(path)
    return path


def test_a_schema_1_route_opens_without_an_index_and_is_upgraded_in_place(old_route, capsys):
    with RouteMap.open(old_route) as route:
        assert route.version == 1 and route.impostor_levels() is None and route.vlad() is None
        features_before = route.features(3)
        distances_before = route.distances.copy()
    assert main(["route", "info", str(old_route)]) == 0
    assert "impostor levels missing" in capsys.readouterr().out

    assert main(["route", "upgrade", str(old_route)]) == 0
    assert "schema 1 upgraded to 3" in capsys.readouterr().out
    with RouteMap.open(old_route) as route:
        assert route.version == 3 and route.metadata.schema_version == 3
        levels = route.impostor_levels(impostor_settings(load_config(), "xfeat"))
        assert levels is not None and levels.shape == (12,) and (levels > 0).all()
        vocabulary, vectors = route.vlad()
        assert vectors.shape == (12, vocabulary.size)
        np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
        # nothing recorded changed
        np.testing.assert_array_equal(route.features(3).descriptors, features_before.descriptors)
        np.testing.assert_array_equal(route.distances, distances_before)
    assert main(["route", "verify", str(old_route)]) == 0
    assert main(["route", "upgrade", str(old_route)]) == 0
    assert "up to date" in capsys.readouterr().out


def test_an_interrupted_upgrade_leaves_the_route_as_it_was(old_route):
    """The whole upgrade is one transaction: a failure half-way through rolls it all back."""
    conn = sqlite3.connect(old_route)
    conn.execute("CREATE TRIGGER fail BEFORE INSERT ON meta WHEN NEW.key = 'vlad' BEGIN "
                 "SELECT RAISE(ABORT, 'disk full'); END")
    conn.commit()
    conn.close()
    with pytest.raises(RouteError, match="disk full.*|unchanged"):
        ensure_route_index(old_route, load_config())
    with RouteMap.open(old_route) as route:
        assert route.version == 1 and route.impostor_levels() is None
    conn = sqlite3.connect(old_route)
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    conn.close()
    assert not tables & set(INDEX_TABLES)


def test_levels_made_with_other_matching_are_not_used(tmp_path):
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=8, keypoints=64)
    cfg = load_config()
    assert "impostor levels" in ensure_route_index(path, cfg)
    other = load_config(overrides={"hos": {"sigma_px": 6.0}})
    with RouteMap.open(path) as route:
        assert route.impostor_levels(impostor_settings(cfg, "xfeat")) is not None
        assert route.impostor_levels(impostor_settings(other, "xfeat")) is None
    assert ensure_route_index(path, cfg) is None
    assert "impostor levels" in ensure_route_index(path, other)


def test_resuming_a_teach_drops_the_index_it_would_make_wrong(tmp_path):
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=6, keypoints=64)
    ensure_route_index(path, load_config())
    writer = RouteWriter.resume(path)
    writer.close()
    with RouteMap.open(path) as route:
        assert route.version == 3 and route.impostor_levels() is None and route.vlad() is None
        assert "impostor" not in route.info and "vlad" not in route.info


def test_damaged_index_values_are_reported(tmp_path):
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=6, keypoints=64)
    ensure_route_index(path, load_config())
    conn = sqlite3.connect(path)
    conn.execute("UPDATE node_impostor SET level = -1 WHERE idx = 2")
    conn.execute("UPDATE node_vlad SET vector = zeroblob(length(vector)) WHERE idx = 4")
    conn.commit()
    conn.close()
    with RouteMap.open(path) as route:
        with pytest.raises(RouteError, match="impostor levels"):
            route.impostor_levels()
        with pytest.raises(RouteError, match="node 4 VLAD vector: checksum"):
            route.vlad()
    assert main(["route", "verify", str(path)]) == 1


def test_the_index_settings_are_stored_with_it(tmp_path):
    path = tmp_path / "r.db"
    write_synthetic_route(path, nodes=6, keypoints=64)
    ensure_route_index(path, load_config())
    conn = sqlite3.connect(path)
    meta = {k: json.loads(v) for k, v in conn.execute("SELECT key, value FROM meta")}
    conn.close()
    assert meta["impostor"]["samples"] == 64 and meta["impostor"]["hos"]["neighbours"] == 2
    assert meta["vlad"] == {"words": 64, "seed": 0}
