"""Learned experiences in the route (schema 3): written crash-safe (a real process killed with SIGKILL), bounded per
node by a policy that keeps the useful ones, pending until a flight's outcome is known, and older routes read with
none. Real SQLite files."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tnr_air.cli import main
from tnr_air.route import RouteError, RouteMap
from tnr_air.route.experiences import MAX_EXPERIENCE_BYTES, Experience, ExperienceWriter
from tnr_air.route.inspection import verify
from tnr_air.route.synthetic import synthetic_features, synthetic_image, write_synthetic_route
from tnr_air.vpr.global_descriptor import global_dim


@pytest.fixture
def route_path(tmp_path):
    path = tmp_path / "route.db"
    write_synthetic_route(path, nodes=8, keypoints=256, global_dim=global_dim(64))
    return path


def add(writer, node, rng, keypoints=256, flight="flight-1", pending=False, dx=3.0):
    return writer.add(node, synthetic_features(rng, keypoints), rng.standard_normal(global_dim(64)),
                      synthetic_image(rng)[:, :, ::-1], dx_px=dx, dy_px=-1.5, lateral_m=0.2, similarity=1.4,
                      brightness=80.0, conditions={"lighting": "dusk"}, flight=flight, pending=pending)


def as_schema_2(path) -> None:
    """What a route written before schema 3 holds: the same tables without experiences."""
    conn = sqlite3.connect(path)
    conn.execute("DROP TABLE experiences")
    conn.execute("UPDATE meta SET value='2' WHERE key='schema_version'")
    conn.execute("PRAGMA user_version=2")
    conn.commit()
    conn.close()


def test_an_experience_is_stored_whole_and_read_back(route_path):
    rng = np.random.default_rng(1)
    feats = synthetic_features(rng, 300)
    vector = rng.standard_normal(global_dim(64)).astype(np.float32)
    with ExperienceWriter.open(route_path) as w:
        exp_id = w.add(3, feats, vector, synthetic_image(rng)[:, :, ::-1], dx_px=12.5, dy_px=-4.0, lateral_m=-0.3,
                       similarity=1.2, brightness=31.0, conditions={"lighting": "night"}, flight="log-a")
    assert exp_id >= 1
    with RouteMap.open(route_path) as route:
        assert route.version == 3
        (e,) = route.experiences()
        assert e == route.experiences(3)[0] and route.experiences(2) == []
        assert isinstance(e, Experience)
        assert (e.id, e.node, e.flight, e.dx_px, e.dy_px, e.lateral_m, e.brightness) == \
            (exp_id, 3, "log-a", 12.5, -4.0, -0.3, 31.0)
        assert e.conditions == {"lighting": "night"} and e.matched == 0 and e.last_matched_utc is None
        got = route.experience_features(exp_id)
        np.testing.assert_allclose(got.keypoints, feats.keypoints, atol=0.07)
        assert (got.descriptors * feats.descriptors).sum(axis=1).min() > 0.9  # int4, as the nodes
        ids, nodes, vectors = route.experience_globals()
        assert ids.tolist() == [exp_id] and nodes.tolist() == [3] and vectors.shape == (1, global_dim(64))
        np.testing.assert_allclose(vectors[0], vector, rtol=1e-2, atol=1e-2)
        assert route.experience_thumbnail(exp_id).shape[1] == 160
        with pytest.raises(KeyError):
            route.experience_features(exp_id + 1)
    assert verify(route_path).ok


def test_each_experience_fits_64_kb(route_path):
    rng = np.random.default_rng(2)
    before = route_path.stat().st_size
    with ExperienceWriter.open(route_path) as w:
        for k in range(16):  # 1024 keypoints, as the default extractor gives, and 4096, beyond the budget
            add(w, k % 8, rng, keypoints=1024 if k < 8 else 4096)
    with RouteMap.open(route_path) as route:
        per_experience = (route.size_bytes() - before) / 16
        assert per_experience <= MAX_EXPERIENCE_BYTES, per_experience
        counts = sorted(len(route.experience_features(e.id)) for e in route.experiences())
        assert counts[:8] == [1024] * 8 and 1024 < counts[-1] < 4096  # the weakest went, to fit


def test_the_bound_keeps_the_useful_ones_and_the_newest(route_path):
    rng = np.random.default_rng(3)
    with ExperienceWriter.open(route_path, max_per_node=2) as w:
        first = add(w, 5, rng)
        second = add(w, 5, rng)
        for _ in range(3):
            w.note_match(first)
        w.flush()
        third = add(w, 5, rng)  # full: the unmatched older one goes, the matched one stays
        other = add(w, 4, rng)  # other nodes are not touched
    with RouteMap.open(route_path) as route:
        assert [e.id for e in route.experiences(5)] == [first, third]
        assert route.experiences(5)[0].matched == 3 and route.experiences(5)[0].last_matched_utc
        assert [e.id for e in route.experiences(4)] == [other]
        assert second not in route.experience_globals()[0]
    with ExperienceWriter.open(route_path, max_per_node=2) as w:
        fourth = add(w, 5, rng)  # both older matched equally often (3 and 0)? no: the unmatched `third` goes
    with RouteMap.open(route_path) as route:
        assert [e.id for e in route.experiences(5)] == [first, fourth]
        assert len(route) == 8  # the taught views are never touched
    with ExperienceWriter.open(route_path, max_per_node=0) as w:
        add(w, 5, rng)
    with RouteMap.open(route_path) as route:
        assert route.experiences(5) == []


def test_ids_are_never_reused(route_path):
    rng = np.random.default_rng(4)
    with ExperienceWriter.open(route_path) as w:
        a = add(w, 1, rng)
        assert w.forget(all_learned=True) == 1
        b = add(w, 1, rng)
    assert b > a


def test_match_counts_are_written_at_close(route_path):
    rng = np.random.default_rng(5)
    with ExperienceWriter.open(route_path) as w:
        exp_id = add(w, 2, rng)
        w.note_match(exp_id)
        w.note_match(0)  # the taught view: nothing to count
        w.note_match(exp_id, "2026-01-01T00:00:00+00:00")
        with RouteMap.open(route_path) as route:
            assert route.experiences(2)[0].matched == 0  # held in memory, not yet written
    with RouteMap.open(route_path) as route:
        e = route.experiences(2)[0]
        assert (e.matched, e.last_matched_utc) == (2, "2026-01-01T00:00:00+00:00")


def test_pending_experiences_are_kept_or_dropped_with_the_flight(route_path):
    rng = np.random.default_rng(6)
    with ExperienceWriter.open(route_path, max_per_node=1) as w:
        kept = add(w, 1, rng)
        mine = add(w, 1, rng, flight="good", pending=True)
        add(w, 2, rng, flight="wrong-place", pending=True)
        with RouteMap.open(route_path) as route:  # readers never see a flight's experiences before its end
            assert [e.id for e in route.experiences()] == [kept]
            assert route.experience_globals()[0].tolist() == [kept]
        assert w.finish_flight("wrong-place", keep=False) == 0
        assert w.finish_flight("good", keep=True) == 1
    with RouteMap.open(route_path) as route:
        assert [e.id for e in route.experiences()] == [mine]  # the bound of 1: the new one replaced the old


def test_a_route_of_schema_2_reads_with_no_experiences_and_is_upgraded(route_path, capsys):
    as_schema_2(route_path)
    with RouteMap.open(route_path) as route:
        assert route.version == 2 and route.experiences() == [] and route.experiences(3) == []
        ids, nodes, vectors = route.experience_globals()
        assert ids.size == nodes.size == vectors.shape[0] == 0
    assert verify(route_path).ok
    assert main(["route", "upgrade", str(route_path)]) == 0
    assert "schema 2 upgraded to 3" in capsys.readouterr().out
    with RouteMap.open(route_path) as route:
        assert route.version == 3 and route.experiences() == []
    assert main(["route", "upgrade", str(route_path)]) == 0
    assert "up to date" in capsys.readouterr().out


def test_learning_into_a_schema_2_route_upgrades_it(route_path):
    as_schema_2(route_path)
    with ExperienceWriter.open(route_path) as w:
        add(w, 0, np.random.default_rng(7))
    with RouteMap.open(route_path) as route:
        assert route.version == 3 and len(route.experiences(0)) == 1


def test_bad_input_is_refused_and_writes_nothing(route_path):
    rng = np.random.default_rng(8)
    with ExperienceWriter.open(route_path) as w:
        with pytest.raises(RouteError, match="no such node"):
            add(w, 8, rng)
        with pytest.raises(RouteError, match="dx_px is nan"):
            add(w, 1, rng, dx=float("nan"))
        with pytest.raises(RouteError, match="global descriptor has 3 values"):
            w.add(1, synthetic_features(rng, 10), np.ones(3), synthetic_image(rng), dx_px=0, dy_px=0,
                  lateral_m=None, similarity=1, brightness=1, conditions={}, flight="x")
        with pytest.raises(ValueError, match="older_than_days"):
            w.forget(older_than_days=-1)
    with RouteMap.open(route_path) as route:
        assert route.experiences() == []


def test_a_reader_open_during_learning_keeps_reading(route_path):
    """Repeat flies by a read-only RouteMap while the writer adds beside it."""
    rng = np.random.default_rng(9)
    with RouteMap.open(route_path) as route:
        before = route.features(4).descriptors.copy()
        with ExperienceWriter.open(route_path) as w:
            add(w, 4, rng)
            np.testing.assert_array_equal(route.features(5 - 1).descriptors, before)
            route.features(6)
        route.image(2)
    with RouteMap.open(route_path) as route:
        assert len(route.experiences()) == 1
    assert verify(route_path).ok


LEARNER = textwrap.dedent("""
    import sys
    import numpy as np
    from tnr_air.route.experiences import ExperienceWriter
    from tnr_air.route.synthetic import synthetic_features, synthetic_image
    from tnr_air.vpr.global_descriptor import global_dim

    rng = np.random.default_rng(0)
    pending = sys.argv[2] == "pending"
    writer = ExperienceWriter.open(sys.argv[1], max_per_node=3)
    i = 0
    while True:  # learn forever; the test kills us
        exp_id = writer.add(i % 8, synthetic_features(rng, 1024), rng.standard_normal(global_dim(64)),
                            synthetic_image(rng), dx_px=float(i), dy_px=0.5, lateral_m=None, similarity=1.0,
                            brightness=50.0, conditions={"i": i}, flight="killed", pending=pending)
        print(exp_id, flush=True)  # committed
        i += 1
""")


def _learn_then_kill(path: Path, mode: str, kill_after: int) -> list[int]:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", LEARNER, str(path), mode], stdout=subprocess.PIPE, text=True,
                            env=env)
    committed = []
    try:
        deadline = time.monotonic() + 60
        while len(committed) < kill_after:
            line = proc.stdout.readline()
            assert line, f"learner died early with status {proc.poll()}"
            committed.append(int(line))
            assert time.monotonic() < deadline, "learner too slow"
        time.sleep(0.007)  # land somewhere inside a later experience's write
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        committed += [int(line) for line in proc.stdout]  # reported after we read, before the kill landed
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return committed


@pytest.mark.parametrize("kill_after", [2, 30])
def test_sigkill_while_learning_leaves_every_experience_whole_or_absent(route_path, kill_after):
    committed = _learn_then_kill(route_path, "committed", kill_after)
    assert verify(route_path).ok
    with RouteMap.open(route_path) as route:
        stored = route.experiences()
        ids = {e.id for e in stored}
        # every reported one is there unless the bound of 3 per node (oldest first: none is matched) dropped it
        # for a newer one; at most the one being written when killed is beyond them (and pushed one out), whole
        survivors = set(committed[-(3 * 8 - 1):])
        assert survivors <= ids and len(ids - set(committed)) <= 1
        assert all(len(route.experiences(n)) <= 3 for n in range(8))
        for e in stored:
            assert len(route.experience_features(e.id)) == 1024 and e.conditions == {"i": int(e.dx_px)}
        assert route.experience_globals()[2].shape == (len(stored), global_dim(64))
    with ExperienceWriter.open(route_path) as w:  # and learning goes on
        add(w, 0, np.random.default_rng(10))


def test_sigkill_mid_flight_drops_its_pending_experiences(route_path):
    committed = _learn_then_kill(route_path, "pending", 5)
    assert verify(route_path).ok
    with RouteMap.open(route_path) as route:
        assert route.experiences() == []  # a flight that never ended: its outcome is not known
    with ExperienceWriter.open(route_path):
        pass  # the next writer deletes them
    conn = sqlite3.connect(route_path)
    assert conn.execute("SELECT COUNT(*) FROM experiences").fetchone()[0] == 0
    conn.close()
    assert committed


def test_a_damaged_experience_is_reported_by_name(route_path, capsys):
    with ExperienceWriter.open(route_path) as w:
        exp_id = add(w, 6, np.random.default_rng(11))
    conn = sqlite3.connect(route_path)
    blob = bytearray(conn.execute("SELECT descriptors FROM experiences WHERE id=?", (exp_id,)).fetchone()[0])
    blob[10] ^= 0x5A
    conn.execute("UPDATE experiences SET descriptors=? WHERE id=?", (bytes(blob), exp_id))
    conn.commit()
    conn.close()
    with RouteMap.open(route_path) as route:
        with pytest.raises(RouteError, match=f"experience {exp_id}: checksum mismatch"):
            route.experience_features(exp_id)
    report = verify(route_path)
    assert not report.ok and any(f"experience {exp_id}" in p for p in report.problems)
    assert main(["route", "verify", str(route_path)]) == 1


def test_route_experiences_lists_them_per_node(route_path, capsys):
    rng = np.random.default_rng(12)
    assert main(["route", "experiences", str(route_path)]) == 0
    assert "no learned experiences" in capsys.readouterr().out
    with ExperienceWriter.open(route_path) as w:
        a, b = add(w, 3, rng), add(w, 3, rng)
        c = w.add(5, synthetic_features(rng, 64), rng.standard_normal(global_dim(64)), synthetic_image(rng),
                  dx_px=0, dy_px=0, lateral_m=None, similarity=1.9, brightness=20.0,
                  conditions={"lighting": "night", "season": "winter"}, flight="f2")
        w.note_match(a)
    assert main(["route", "experiences", str(route_path)]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line[:1].isdigit() and "learned" not in line}
    assert set(lines) == {"3", "5"}
    assert " 2 " in lines["3"] and "dusk" in lines["3"] and f"{a} {b}" in lines["3"]
    assert "night, winter" in lines["5"] and " 20 " in lines["5"]
    assert "3 learned experience(s) at 2 of 8 nodes; 2 flight(s)" in out
    assert main(["route", "experiences", str(route_path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [a, b, c] and rows[0]["matched"] == 1 and rows[2]["distance_m"] == 5.0


def test_route_forget_by_age_and_all(route_path, capsys):
    rng = np.random.default_rng(13)
    with ExperienceWriter.open(route_path) as w:
        old, new = add(w, 1, rng), add(w, 2, rng)
    conn = sqlite3.connect(route_path)
    conn.execute("UPDATE experiences SET added_utc='2025-01-01T00:00:00+00:00' WHERE id=?", (old,))
    conn.commit()
    conn.close()
    assert main(["route", "forget", str(route_path), "--older-than", "30"]) == 0
    assert "dropped 1" in capsys.readouterr().out
    with RouteMap.open(route_path) as route:
        assert [e.id for e in route.experiences()] == [new]
    assert main(["route", "forget", str(route_path), "--all-learned"]) == 0
    assert "dropped 1" in capsys.readouterr().out
    with RouteMap.open(route_path) as route:
        assert route.experiences() == [] and len(route) == 8
    assert verify(route_path).ok


@pytest.mark.parametrize("argv, message", [
    (["--older-than", "-3"], "--older-than must be a number of days >= 0"),
    (["--older-than", "nan"], "--older-than must be a number of days >= 0"),
    (["--older-than", "soon"], "invalid float value"),
    ([], "one of the arguments --older-than --all-learned is required"),
    (["--older-than", "3", "--all-learned"], "not allowed with argument"),
])
def test_route_forget_refuses_bad_input(route_path, capsys, argv, message):
    try:
        rc = main(["route", "forget", str(route_path), *argv])
    except SystemExit as exc:  # argparse's own usage errors
        rc = exc.code
    assert rc == 2
    assert message in capsys.readouterr().err


def test_route_commands_name_a_missing_route(tmp_path, capsys):
    for action in (["experiences"], ["forget", "--all-learned"]):
        assert main(["route", action[0], str(tmp_path / "nope.db"), *action[1:]]) == 2
        assert "no such route file" in capsys.readouterr().err


def test_reserved_ids_are_used_and_never_reused(route_path):
    rng = np.random.default_rng(14)
    with ExperienceWriter.open(route_path) as w:
        first = w.reserve_id()
        second = w.reserve_id()
        assert add(w, 1, rng) == second + 1  # ids reserved and not (yet) used are not handed out again
        assert w.add(2, synthetic_features(rng, 32), rng.standard_normal(global_dim(64)), synthetic_image(rng),
                     dx_px=0, dy_px=0, lateral_m=None, similarity=2, brightness=9, conditions={}, flight="f",
                     exp_id=first) == first
        w.forget(all_learned=True)
    with ExperienceWriter.open(route_path) as w:
        assert w.reserve_id() > second + 1
