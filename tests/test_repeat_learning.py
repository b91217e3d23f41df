"""Routes that learn, flown for real in the simulator (the real renderer, route file, loop and flight log): a night
repeat adds what the route looks like at night, a second one matches it, --no-learn adds nothing, and a repeat
killed with SIGKILL mid-flight leaves the route readable with nothing of that flight in it. (The wrong-place rule
is checked in tests/test_repeat_wrong_world.py.)"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tnr_air.cli import main
from tnr_air.config import replace, to_dict
from tnr_air.demo import RepeatCase, repeat_case
from tnr_air.flightlog import read_flight_log
from tnr_air.route import RouteMap
from tnr_air.route.experiences import ExperienceWriter
from tnr_air.route.inspection import verify


@pytest.fixture
def route(short_taught_route, tmp_path):
    """A copy of the shared taught route (this test's repeats write into it), and its scenario, config and path."""
    scenario, cfg, path, xy, _ = short_taught_route
    mine = tmp_path / "route.db"
    shutil.copy(path, mine)
    return scenario, replace(cfg, experiences=replace(cfg.experiences, learn=True)), mine, xy


def _night_scenario_file(scenario, tmp_path) -> Path:
    night = dataclasses.replace(scenario, lighting=dataclasses.replace(scenario.lighting, condition="night"))
    f = tmp_path / "night.yaml"
    f.write_text(yaml.safe_dump(json.loads(json.dumps(to_dict(night)))))
    return f


def test_a_night_repeat_learns_the_night_and_a_second_one_matches_it(route, tmp_path, capsys):
    scenario, cfg, path, xy = route
    log = tmp_path / "night-1.mcap"
    row = repeat_case(scenario, cfg, path, xy, RepeatCase("night", lighting="night"), log_path=log)
    assert row["completed"], row["reason"]
    steps = read_flight_log(log)["steps"]
    added = {s["learned_experience"]: s for s in steps if s["learned"] == "added"}
    tentative = {s["learned_tentative"]: s for s in steps
                 if s["learned"] == "matched" and s["learned_tentative"] is not None}
    scores = [s["learned_score"] for s in steps if s["learned"]]
    # the night as a whole is new against the day (its median score is low): what matched well is kept too
    assert row["learn_median_score"] == pytest.approx(np.median(scores))
    assert row["learn_median_score"] < cfg.experiences.flight_novelty_score, scores
    first_confirmed = next(i for i, s in enumerate(steps) if s["confirmed"])
    with RouteMap.open(path) as r:
        learned = r.experiences()
        assert len(learned) == row["experiences_added"] == len(added) + len(tentative) >= 3
        for e in learned:
            s = added.get(e.id) or tentative[e.id]
            assert s["confirmed"] and s["mode"] == "tracking"
            if e.node != s["node"] or abs(r.distances[e.node] - s["distance_m"]) > 0.3:
                # a frame seen while the fix was provisional, decided once it confirmed: that frame was at the node
                seen = [p for p in steps[:first_confirmed] if p["mode"] == "tracking" and p["node"] == e.node
                        and abs(r.distances[e.node] - p["distance_m"]) <= 0.3
                        and (p["dx_px"], p["dy_px"]) == (e.dx_px, e.dy_px)]
                assert seen, f"experience {e.id} of node {e.node} matches no frame seen at it"
            else:
                assert (e.dx_px, e.dy_px) == (s["dx_px"], s["dy_px"])  # the shift the loop steered by
            assert e.flight == "night-1.mcap" and e.conditions["lighting"] == "night" and e.brightness < 80
            assert len(r.experience_features(e.id)) > 100
        assert len({e.node for e in learned}) == len(learned)  # one per node and flight
    learned_ids = {e.id for e in learned}
    assert verify(path).ok
    capsys.readouterr()
    assert main(["report", str(log), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"experiences: {len(added)} added while flying" in out
    assert f"{len(tentative)} of them written as tentative views" in out
    assert f"median score {np.median(scores):.1f}" in out
    assert main(["route", "experiences", str(path)]) == 0
    assert f"{len(learned)} learned experience(s) at {len(learned)} of " in capsys.readouterr().out

    log2 = tmp_path / "night-2.mcap"
    row2 = repeat_case(scenario, cfg, path, xy, RepeatCase("night", lighting="night"), log_path=log2)
    assert row2["completed"], row2["reason"]
    steps2 = read_flight_log(log2)["steps"]
    matched = [s["learned_experience"] for s in steps2 if s["learned"] == "matched"]
    # the same night again: the views it learned match it; few or no new ones. Its frames that matched were written
    # as tentative views for the flight's verdict; in a light the route knows, the flight is not new as a whole,
    # and they are gone from the route
    assert row2["experiences_added"] <= max(1, len(learned) // 3), row2["experiences_added"]
    assert row2["learn_median_score"] >= cfg.experiences.flight_novelty_score
    tentative2 = [s["learned_tentative"] for s in steps2
                  if s["learned"] == "matched" and s["learned_tentative"] is not None]
    # written until more than half of the route's nodes had scored at or above the threshold, then no more
    with RouteMap.open(path) as r:
        n_nodes = len(r.distances)
    decisions = [s for s in steps2 if s["learned"]]
    for i, s in enumerate(decisions):
        high = sum(d["learned_score"] >= cfg.experiences.flight_novelty_score for d in decisions[:i + 1])
        if s["learned"] == "matched":
            assert (s["learned_tentative"] is not None) == (2 * high <= n_nodes), (i, high, n_nodes)
    assert tentative2
    conn = sqlite3.connect(path)
    still = conn.execute(f"SELECT COUNT(*) FROM experiences WHERE id IN ({','.join(map(str, tentative2))})").fetchone()
    assert still[0] == 0
    assert conn.execute("SELECT COUNT(*) FROM experiences WHERE pending=1").fetchone()[0] == 0
    conn.close()
    assert sum(m in learned_ids for m in matched) >= len(learned) - 1
    with RouteMap.open(path) as r:
        counts = {e.id: e.matched for e in r.experiences()}
        assert sum(counts[i] for i in learned_ids) >= len(learned) - 1
    assert main(["report", str(log2), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "a learned view matched in" in out
    learned_passes = sum(m in learned_ids for m in matched)
    assert f"of them a learned one" in out and f", {learned_passes} of them a learned one" in out


def test_the_start_seen_while_the_fix_was_provisional_is_learned_once_it_confirms(route, tmp_path):
    """The first fix is earned hovering at the start, and confirmed only a metre on: the start was never learned,
    so a later flight in other light had no view of the one place it must find first. (Novelty score 8: the
    night start scores about 6 against the day teach, new by that rule, not by the default 3.)"""
    scenario, cfg, path, xy = route
    cfg = replace(cfg, experiences=replace(cfg.experiences, novelty_score=8.0))
    log = tmp_path / "night.mcap"
    row = repeat_case(scenario, cfg, path, xy, RepeatCase("night", lighting="night"), log_path=log)
    assert row["completed"], row["reason"]
    steps = read_flight_log(log)["steps"]
    first_confirmed = next(i for i, s in enumerate(steps) if s["confirmed"])
    provisional = [s for s in steps[:first_confirmed] if s["mode"] == "tracking"]
    assert provisional and all(s["learned"] is None for s in provisional)  # nothing decided while provisional
    with RouteMap.open(path) as r:
        start = [e for e in r.experiences() if e.node == 0]
        assert len(start) == 1, [e.node for e in r.experiences()]
        # its shift is the one of a frame seen at the start while the fix was provisional
        assert any(s["node"] == 0 and (s["dx_px"], s["dy_px"]) == (start[0].dx_px, start[0].dy_px)
                   for s in provisional)
        assert start[0].conditions["lighting"] == "night"


@pytest.mark.parametrize("switch", ["--no-learn", "experiences.learn: false"])
def test_a_repeat_told_not_to_learn_adds_nothing(route, tmp_path, capsys, switch):
    scenario, _, path, _ = route
    log = tmp_path / "nolearn.mcap"
    extra = ["--no-learn"]
    if switch != "--no-learn":
        config = tmp_path / "off.yaml"
        config.write_text("experiences:\n  learn: false\n")
        extra = ["--config", str(config)]
    rc = main(["repeat", "--vehicle", "sim", "--scenario", str(_night_scenario_file(scenario, tmp_path)), "--route",
               str(path), "--start", "teach", "--log", str(log), "--max-seconds", "15", *extra])
    assert rc in (0, 1)
    assert "learned:" not in capsys.readouterr().out
    steps = read_flight_log(log)["steps"]
    assert any(s["confirmed"] for s in steps)  # it flew at a confirmed fix, where a learning flight adds
    assert not any(s["learned"] for s in steps)
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT COUNT(*) FROM experiences").fetchone()[0] == 0  # not even pending ones
    conn.close()


def test_a_repeat_killed_mid_flight_leaves_a_readable_route_without_its_experiences(route, tmp_path):
    scenario, _, path, _ = route
    with RouteMap.open(path) as r:  # one experience from an earlier flight, which must survive
        feats, image = r.features(2), r.image(2)
        vector = r.global_descriptor(2)
    with ExperienceWriter.open(path) as w:
        earlier = w.add(2, feats, vector, image[:, :, ::-1], dx_px=1.0, dy_px=2.0, lateral_m=None, similarity=2.0,
                        brightness=100.0, conditions={}, flight="earlier")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "tnr_air.cli", "repeat", "--vehicle", "sim", "--scenario",
                             str(_night_scenario_file(scenario, tmp_path)), "--route", str(path), "--log",
                             str(tmp_path / "killed.mcap"), "--start", "teach", "--max-seconds", "200"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    pending = 0
    try:
        deadline = time.monotonic() + 240
        while pending < 2:  # mid-flight: it has learned (pending) experiences of this flight
            assert proc.poll() is None, f"the repeat ended ({proc.returncode}) before learning"
            assert time.monotonic() < deadline, "no experience learned in time"
            time.sleep(0.2)
            try:
                conn = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)
                pending = conn.execute("SELECT COUNT(*) FROM experiences WHERE pending=1").fetchone()[0]
                conn.close()
            except sqlite3.OperationalError:  # locked for a moment by the writer
                pass
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert verify(path).ok
    with RouteMap.open(path) as r:  # readable; the killed flight's outcome is not known: none of it is used
        assert [e.id for e in r.experiences()] == [earlier]
        assert len(r.experience_features(earlier)) == len(feats)
    with ExperienceWriter.open(path):  # the next flight that learns deletes them
        pass
    conn = sqlite3.connect(path)
    assert conn.execute("SELECT COUNT(*) FROM experiences WHERE pending=1").fetchone()[0] == 0
    conn.close()
    np.testing.assert_array_equal(RouteMap.open(path).experience_features(earlier).keypoints.shape,
                                  (len(feats), 2))
