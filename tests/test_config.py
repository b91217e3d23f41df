from pathlib import Path

import pytest

from tnr_air.config import ConfigError, load_config

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_defaults_load():
    cfg = load_config()
    assert cfg.features.extractor == "xfeat"
    assert cfg.camera.focal_x > 0


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_configs_are_valid(path):
    load_config(path)


def test_unknown_key_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"features\.max_keypoint: unknown key"):
        load_config(write(tmp_path, "features:\n  max_keypoint: 100\n"))


def test_unknown_section_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"featurez: unknown key"):
        load_config(write(tmp_path, "featurez: {}\n"))


@pytest.mark.parametrize("text,key", [
    ("features:\n  max_keypoints: -3\n", "features.max_keypoints"),
    ("features:\n  max_keypoints: many\n", "features.max_keypoints"),
    ("features:\n  extractor: surf\n", "features.extractor"),
    ("hos:\n  bin_px: 0\n", "hos.bin_px"),
    ("camera:\n  hfov_deg: 200\n", "camera.hfov_deg"),
    ("features:\n  variant: n16\n", "features.variant"),
    ("features:\n  keep_aspect: 1\n", "features.keep_aspect"),
    ("vpr:\n  top_k: 0\n", "vpr.top_k"),
    ("experiences:\n  max_per_node: -1\n", "experiences.max_per_node"),
    ("experiences:\n  learn: maybe\n", "experiences.learn"),
    ("experiences:\n  novelty_score: 1.0\n", "experiences.novelty_score"),
])
def test_bad_value_is_named(tmp_path, text, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(write(tmp_path, text))


def test_not_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(write(tmp_path, "features: [unclosed\n"))
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")


def test_matching_defaults_follow_the_extractor_unless_set():
    from tnr_air.config import HOS_MATCHING_DEFAULTS, HosConfig

    assert HosConfig().for_extractor("xfeat").neighbours == 2
    aliked = HosConfig().for_extractor("aliked")
    assert (aliked.neighbours, aliked.min_similarity) == HOS_MATCHING_DEFAULTS["aliked"]
    pinned = HosConfig(neighbours=3, min_similarity=0.7).for_extractor("orb")
    assert (pinned.neighbours, pinned.min_similarity) == (3, 0.7)
    with pytest.raises(ConfigError, match="hos.neighbours"):
        load_config(overrides={"hos": {"neighbours": 0}})
