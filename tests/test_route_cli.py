"""`tnr-air route info|verify|export|show` through tnr_air.cli.main on a small route."""

from __future__ import annotations

import csv
import json

import cv2
import pytest

from tnr_air.cli import main
from tnr_air.route.synthetic import write_synthetic_route


@pytest.fixture
def route_path(tmp_path):
    path = tmp_path / "lap.db"
    write_synthetic_route(path, nodes=8, keypoints=64)
    return path


def test_info(route_path, capsys):
    assert main(["route", "info", str(route_path)]) == 0
    out = capsys.readouterr().out
    assert "nodes                  8" in out
    assert "length                 7.00 m" in out
    assert "spacing min/mean/max   1.00 m / 1.00 m / 1.00 m" in out
    assert "xfeat" in out and "KiB per node" in out


def test_info_json(route_path, capsys):
    assert main(["route", "info", "--json", str(route_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["nodes"] == 8 and summary["complete"] is True
    assert summary["bytes_per_node"] == pytest.approx(route_path.stat().st_size / 8)


def test_verify_sound_and_damaged(route_path, capsys):
    assert main(["route", "verify", str(route_path)]) == 0
    assert "sound (8 nodes checked)" in capsys.readouterr().out
    size = route_path.stat().st_size
    with open(route_path, "r+b") as fh:
        fh.seek(size // 2)
        fh.write(b"\xff" * 3000)
    assert main(["route", "verify", str(route_path)]) == 1
    captured = capsys.readouterr()
    assert "problem:" in captured.out and "DAMAGED" in captured.err


def test_verify_not_a_route(tmp_path, capsys):
    path = tmp_path / "notes.txt"
    path.write_text("hello\n")
    assert main(["route", "verify", str(path)]) == 1
    assert "not a route file" in capsys.readouterr().out


def test_info_not_a_route_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "notes.txt"
    path.write_text("hello\n")
    assert main(["route", "info", str(path)]) == 2
    assert f"{path}: not a route file" in capsys.readouterr().err


def test_export(route_path, tmp_path):
    out = tmp_path / "export"
    assert main(["route", "export", str(route_path), "-o", str(out)]) == 0
    with (out / "nodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and float(rows[3]["distance_m"]) == 3.0 and rows[0]["keypoints"] == "64"
    assert rows[0]["shift_dx_px"] != "" and rows[-1]["shift_dx_px"] == ""
    image = cv2.imread(str(out / rows[5]["image"]))
    assert image.shape == (336, 336, 3)
    assert len(list((out / "images").iterdir())) == 8
    with (out / "commands.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 8
    assert json.loads((out / "metadata.json").read_text())["extractor"] == "xfeat"


def test_show(route_path, tmp_path):
    out = tmp_path / "pics" / "lap.png"
    out.parent.mkdir()
    assert main(["route", "show", str(route_path), "-o", str(out), "--max-images", "6"]) == 0
    route_map = cv2.imread(str(out))
    sheet = cv2.imread(str(tmp_path / "pics" / "lap.contact.png"))
    assert route_map is not None and route_map.shape[0] > 300
    assert sheet is not None and sheet.shape[1] == 6 * 160


def test_show_default_paths(route_path):
    assert main(["route", "show", str(route_path)]) == 0
    assert (route_path.parent / "lap.db.map.png").is_file()
    assert (route_path.parent / "lap.db.contact.png").is_file()
