"""`tnr-air eval shift|vpr` end to end on a small teach/repeat set cut from real photos (scikit-image's), so it
runs everywhere: ground truth, JSON rows, and the plots."""

import json

import cv2
import numpy as np
import pytest
import skimage.data

from tnr_air.cli import main

W, H = 320, 224
# (photo, teach crop's top-left corner, true shift dx, dy): a feature at (x, y) in the teach crop is at
# (x + dx, y + dy) in the repeat crop
PLACES = [("astronaut", (100, 120), 24, -9), ("coffee", (150, 80), -31, 6), ("chelsea", (90, 40), 17, 12),
          ("rocket", (120, 60), -12, -14), ("hubble_deep_field", (40, 40), 35, 4),
          ("immunohistochemistry", (80, 100), -22, 18)]


@pytest.fixture(scope="module")
def image_sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("places")
    teach, repeat = root / "teach", root / "repeat"
    teach.mkdir()
    repeat.mkdir()
    lines = []
    for k, (name, (x0, y0), dx, dy) in enumerate(PLACES):
        photo = getattr(skimage.data, name)()
        t = photo[y0:y0 + H, x0:x0 + W]
        r = photo[y0 - dy:y0 - dy + H, x0 - dx:x0 - dx + W]
        r = np.clip(r.astype(np.float32) * 0.8 + 20, 0, 255).astype(np.uint8)  # the repeat is darker
        assert t.shape[:2] == r.shape[:2] == (H, W), name
        for folder, img in ((teach, t), (repeat, r)):
            cv2.imwrite(str(folder / f"{k:03d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        lines.append(f"{dx} {dy}")
    (repeat / "displacements.txt").write_text("\n".join(lines) + "\n")
    return teach, repeat


def _png_size(path):
    img = cv2.imread(str(path))
    assert img is not None, f"{path} is not an image"
    return img.shape[1], img.shape[0]


def test_eval_shift_rows_and_plot(image_sets, tmp_path, capsys):
    teach, repeat = image_sets
    out, plot = tmp_path / "shift.json", tmp_path / "plots" / "shift.png"
    rc = main(["eval", "shift", "--teach", str(teach), "--repeat", str(repeat), "--extractor", "xfeat",
               "--extractor", "orb", "--json", str(out), "--plot", str(plot)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "dx<=20px" in text and f"wrote {plot}" in text
    rows = {r["extractor"]: r for r in json.loads(out.read_text())}
    assert rows["xfeat"]["n_pairs"] == len(PLACES)
    # a pure shift of the same photo: every pair within a few pixels
    assert rows["xfeat"]["dx_within_20"] == 1.0 and rows["xfeat"]["dx_median_err"] < 3
    assert rows["xfeat"]["dy_within_20"] == 1.0
    w, h = _png_size(plot)
    assert w > 600 and h > 300


def test_eval_vpr_rows_and_plot(image_sets, tmp_path, capsys):
    teach, repeat = image_sets
    out, plot = tmp_path / "vpr.json", tmp_path / "vpr.png"
    rc = main(["eval", "vpr", "--teach", str(teach), "--repeat", str(repeat), "--top-k", "3",
               "--json", str(out), "--plot", str(plot)])
    assert rc == 0
    assert "kept by stage 1" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())
    assert set(row) >= {"extractor", "n_queries", "recall_at_1", "recall_pm1", "ms_per_query", "recall_at_5",
                        "stage1_recall"}
    assert row["n_queries"] == len(PLACES)
    # six different photos: each repeat crop finds its own
    assert row["recall_at_1"] == 1.0 and row["stage1_recall"] == 1.0
    assert row["recall_at_5"] >= row["recall_at_1"]
    _png_size(plot)


def test_eval_plot_with_protocol_is_refused(tmp_path, capsys):
    rc = main(["eval", "shift", "--protocol", str(tmp_path), "--plot", str(tmp_path / "p.png")])
    assert rc == 2
    assert "--plot" in capsys.readouterr().err
    assert not (tmp_path / "p.png").exists()
