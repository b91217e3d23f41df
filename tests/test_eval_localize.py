"""`tnr-air eval localize` on rendered and real sequences, image formats the evaluation reads, and truth along
looped routes."""

import json

import cv2
import numpy as np
import pytest

from tnr_air.cli import main
from tnr_air.eval.path import PathProgress, PathRef


@pytest.fixture(scope="module")
def corridor(tmp_path_factory):
    """Two traversals of the simulator's corridor at 160 x 120 (a small indoor camera), an image every 2 m: on
    the route by day, and 0.3 m to its right."""
    root = tmp_path_factory.mktemp("corridor")
    for name, extra in (("teach", []), ("repeat", ["--lateral-m", "0.3", "--noise-seed", "1"])):
        assert main(["dataset", "traversal", "--scenario", "corridor", "--width", "160", "--height", "120",
                     "--spacing-m", "2", "--out", str(root / name), *extra]) == 0
    return root


def test_eval_localize_on_a_rendered_corridor(corridor, tmp_path, capsys):
    out, png = tmp_path / "loc.json", tmp_path / "loc.png"
    rc = main(["eval", "localize", "--teach", str(corridor / "teach"), "--repeat", str(corridor / "repeat"),
               "--positions", str(corridor / "teach" / "positions.csv"), "--starts", "0,8", "--seeds", "2",
               "--json", str(out), "--plot", str(png)])
    assert rc == 0
    assert "frames to TRACKING" in capsys.readouterr().out
    row = json.loads(out.read_text())[0]
    assert set(row) >= {"true_place", "within_1", "within_2", "tracking_share", "false_tracking", "lost_share",
                        "frames_to_tracking", "never_tracking_runs", "ms_per_frame"}
    assert row["within_1"] >= 0.85 and row["false_tracking"] <= 0.05
    assert row["never_tracking_runs"] == 0 and row["frames_to_tracking"] <= 15
    assert png.stat().st_size > 10_000


def test_eval_localize_where_the_route_does_not_exist_never_tracks(corridor, tmp_path):
    """The corridor route, repeated along the default outdoor route (the same camera size)."""
    elsewhere = tmp_path / "outdoor"
    assert main(["dataset", "traversal", "--scenario", "default", "--width", "160", "--height", "120",
                 "--spacing-m", "2", "--out", str(elsewhere)]) == 0
    out = tmp_path / "off.json"
    assert main(["eval", "localize", "--teach", str(corridor / "teach"), "--repeat", str(elsewhere), "--off-route",
                 "--spacing-m", "2", "--starts", "0", "--seeds", "2", "--json", str(out)]) == 0
    row = json.loads(out.read_text())[0]
    assert row["tracking_share"] == 0.0 and row["never_tracking_runs"] == 2
    assert row["true_place"] is None


def test_eval_localize_needs_matching_names_unless_off_route(corridor, tmp_path, capsys):
    other = tmp_path / "other"
    other.mkdir()
    img = cv2.imread(str(corridor / "repeat" / "000000.png"))
    cv2.imwrite(str(other / "frame_a.png"), img)
    rc = main(["eval", "localize", "--teach", str(corridor / "teach"), "--repeat", str(other)])
    assert rc == 2
    assert "--off-route" in capsys.readouterr().err


@pytest.mark.parametrize("suffix", [".ppm", ".pgm", ".webp"])
def test_eval_reads_every_format_opencv_reads(corridor, tmp_path, capsys, suffix):
    """GRIEF's own images are binary PPM; grey PGM and WebP are common too."""
    teach, repeat = tmp_path / "teach", tmp_path / "repeat"
    for src, dst in ((corridor / "teach", teach), (corridor / "repeat", repeat)):
        dst.mkdir()
        for k in range(4):
            img = cv2.imread(str(src / f"{k:06d}.png"))
            if suffix == ".pgm":
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            assert cv2.imwrite(str(dst / f"{k:03d}{suffix}"), img)
    out = tmp_path / "vpr.json"
    assert main(["eval", "vpr", "--teach", str(teach), "--repeat", str(repeat), "--json", str(out)]) == 0
    assert json.loads(out.read_text())[0]["n_queries"] == 4


def test_an_image_that_does_not_decode_is_named(tmp_path, capsys):
    teach = tmp_path / "teach"
    teach.mkdir()
    for k in range(3):
        (teach / f"{k:03d}.ppm").write_bytes(b"P6\n640 480\n255\n")  # a header, then nothing
    rc = main(["eval", "vpr", "--teach", str(teach), "--repeat", str(teach)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "000.ppm: cannot decode image" in err


def test_truth_follows_progress_on_a_route_that_loops_back_over_itself():
    """Two laps of a 10 m square: the nearest point of the whole path is always on the first lap, the vehicle's
    progress is not."""
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], float)
    path = np.concatenate([square, square[1:]])  # two laps, 80 m
    ref = PathRef(path)
    progress = PathProgress(ref)
    s_true = np.linspace(0, 79, 400)
    points = np.array([np.interp(s, ref.s, ref.xy[:, 0]) for s in s_true]), \
        np.array([np.interp(s, ref.s, ref.xy[:, 1]) for s in s_true])
    points = np.stack(points, axis=1) + [0.2, -0.1]  # a little off the path
    followed = np.array([progress.update(p) for p in points])
    nearest = np.array([ref.project(p)[1] for p in points])
    assert np.abs(followed - s_true).max() < 0.5
    assert np.abs(nearest - s_true).max() > 30  # the whole-path nearest point jumps back a lap
