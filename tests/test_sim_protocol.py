"""The protocol dataset replica and its CLI command."""

from __future__ import annotations

import json
import math

import cv2
import pytest

from tnr_air.cli import main
from tnr_air.sim.protocol import image_name, read_transforms, synth_dataset


def test_synth_dataset_layout_and_ground_truth(tmp_path):
    calls = []
    out = synth_dataset(tmp_path / "ds", width=96, height=64, conditions=("day", "indoor"), positions=2,
                        progress=lambda d, t, w: calls.append((d, t)))
    assert calls[-1] == (4, 4)
    cam = json.loads((out / "camera.json").read_text())
    assert (cam["width"], cam["height"]) == (96, 64)
    assert cam["fx"] == pytest.approx(48 / math.tan(math.radians(82.6 / 2)))
    index = json.loads((out / "index.json").read_text())
    assert index["conditions"]["indoor"]["positions"] == 2 and index["teach_image"] == image_name(0, 0)
    for cond in ("day", "indoor"):
        for k in range(2):
            folder = out / cond / f"{k:03d}"
            rows = read_transforms(folder)
            assert len(rows) == 9
            assert sum(r["is_teach"] for r in rows) == 1
            assert {(r["lateral_m"], r["yaw_deg"]) for r in rows} == {
                (o, a) for o in (-0.36, 0.0, 0.36) for a in (-15.0, 0.0, 15.0)}
            for r in rows:
                img = cv2.imread(str(folder / r["file"]))
                assert img.shape == (64, 96, 3)
                assert r["dx_infinity_px"] == pytest.approx(-cam["fx"] * math.tan(math.radians(r["yaw_deg"])),
                                                            abs=0.01)
            teach = next(r for r in rows if r["is_teach"])
            side = next(r for r in rows if r["lateral_m"] == 0.36 and r["yaw_deg"] == 0)
            moved = math.hypot(side["x_m"] - teach["x_m"], side["y_m"] - teach["y_m"])
            assert moved == pytest.approx(0.36, abs=1e-3)


def test_unknown_condition_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="fog"):
        synth_dataset(tmp_path, width=32, height=32, conditions=("fog",), positions=1)


def test_cli_dataset_synth(tmp_path, capsys):
    rc = main(["dataset", "synth", "--out", str(tmp_path / "d"), "--width", "64", "--height", "48",
               "--positions", "1", "--conditions", "night"])
    assert rc == 0
    assert len(list((tmp_path / "d" / "night" / "000").glob("*.png"))) == 9
    captured = capsys.readouterr()
    assert "dataset written" in captured.out and "[1/1]" in captured.err
