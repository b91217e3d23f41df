"""`tnr-air eval experiences`: bad input refused with exit 2 and a message naming it; on a part of grief-michigan
(where present) the rows side by side, and learning makes neither the median nor the worst error worse."""

import json

import cv2
import numpy as np
import pytest
import skimage.data

from conftest import SHARED_DATA
from tnr_air.cli import main

MICHIGAN = SHARED_DATA / "grief-michigan"


def _session(folder, n, shifts=None):
    folder.mkdir(parents=True)
    photo = skimage.data.astronaut()
    for k in range(n):
        cv2.imwrite(str(folder / f"{k:03d}.png"), photo[40 * k:40 * k + 200, 60:380])
    if shifts is not None:
        (folder / "displacements.txt").write_text("".join(f"{dx} 0\n" for dx in shifts))


def test_bad_sessions_are_refused_naming_what_is_wrong(tmp_path, capsys):
    _session(tmp_path / "a", 3)
    _session(tmp_path / "b", 2, [0, 0])
    _session(tmp_path / "c", 3)  # no displacements.txt

    def run(*dirs):
        rc = main(["eval", "experiences", "--sessions", *map(str, dirs)])
        return rc, capsys.readouterr().err

    rc, err = run(tmp_path / "a")
    assert rc == 2 and "at least 2" in err
    rc, err = run(tmp_path / "a", tmp_path / "missing")
    assert rc == 2 and "missing" in err and "not a directory" in err
    rc, err = run(tmp_path / "a", tmp_path / "b")
    assert rc == 2 and str(tmp_path / "b") in err and "2 images" in err
    rc, err = run(tmp_path / "a", tmp_path / "c")
    assert rc == 2 and "displacements.txt" in err
    rc = main(["eval", "experiences", "--sessions", str(tmp_path / "a"), str(tmp_path / "c"),
               "--max-per-node", "-1"])
    assert rc == 2 and "--max-per-node" in capsys.readouterr().err


def test_a_part_of_grief_michigan_learns_without_getting_worse(tmp_path, capsys):
    if not (MICHIGAN / "session_10" / "displacements.txt").is_file():
        pytest.skip("grief-michigan evaluation data not present (../shared/data/grief-michigan)")
    sessions = [MICHIGAN / f"session_{s:02d}" for s in (1, 4, 8, 9, 10)]
    out, plot = tmp_path / "rows.json", tmp_path / "experiences.png"
    rc = main(["eval", "experiences", "--sessions", *map(str, sessions), "--json", str(out), "--plot", str(plot)])
    assert rc == 0
    assert "dx max err px" in capsys.readouterr().out
    rows = json.loads(out.read_text())
    assert all({"session", "learn", "dx_within_20", "dx_within_35", "dx_median_err", "dx_max_err"} <= set(r)
               for r in rows)
    by = {(r["session"], r["learn"]): r for r in rows}
    assert {s.name for s in sessions[1:]} | {"all"} == {r["session"] for r in rows}
    # the first later session sees the route before it learned anything: both alike
    first = sessions[1].name
    assert by[(first, True)]["dx_max_err"] == by[(first, False)]["dx_max_err"]
    assert by[(first, True)]["experiences"] == 0
    assert sum(r["added"] for r in rows if r["learn"] and r["session"] != "all") == by[("all", True)]["added"] > 0
    learn, taught = by[("all", True)], by[("all", False)]
    assert learn["dx_median_err"] <= taught["dx_median_err"] + 0.5
    assert learn["dx_max_err"] <= taught["dx_max_err"]
    assert learn["dx_within_20"] >= taught["dx_within_20"]
    assert np.isfinite(learn["dx_max_err"])
    img = cv2.imread(str(plot))
    assert img is not None and img.shape[1] > 600
