"""The evaluation commands on real teach/repeat images (grief-seasons: summer map, winter repeat)."""

import json

from tnr_air.cli import main


def test_eval_shift_on_real_seasons(grief_dir, tmp_path, capsys):
    out = tmp_path / "shift.json"
    rc = main(["eval", "shift", "--teach", str(grief_dir / "season_00"), "--repeat", str(grief_dir / "season_01"),
               "--extractor", "xfeat", "--extractor", "sift", "--json", str(out)])
    assert rc == 0
    assert "dx<=35px" in capsys.readouterr().out
    rows = {r["extractor"]: r for r in json.loads(out.read_text())}
    assert set(rows["xfeat"]) >= {"extractor", "n_pairs", "dx_within_20", "dx_within_35", "dx_median_err",
                                  "dy_within_20", "ms_per_image"}
    assert rows["xfeat"]["n_pairs"] == 101
    assert rows["xfeat"]["dx_within_35"] >= 0.88
    assert rows["xfeat"]["dx_within_35"] >= rows["sift"]["dx_within_35"] + 0.2


def test_eval_errors_are_clear(tmp_path, capsys):
    (tmp_path / "t").mkdir()
    rc = main(["eval", "shift", "--teach", str(tmp_path / "t"), "--repeat", str(tmp_path / "t")])
    assert rc == 2
    assert "no images" in capsys.readouterr().err
