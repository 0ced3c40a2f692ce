from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from slamkit.contract.config import load_config
from slamkit.core.errors import ConfigError


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "pipe.yaml"
    p.write_text(text)
    return p


def test_defaults_resolve_and_dump_round_trips(catalog, tmp_path):
    cfg = load_config(None, ["source.type=synthetic"], catalog)
    assert cfg.stage("features").info.name == "sift"
    cfg.dump(tmp_path / "resolved.yaml")
    again = load_config(tmp_path / "resolved.yaml", [], catalog)
    assert again.to_dict() == cfg.to_dict()


def test_file_merges_over_defaults_and_overrides_win(catalog, tmp_path):
    path = _write(tmp_path, "source: {type: synthetic}\nfeatures: {max_features: 300}\n")
    cfg = load_config(path, ["features.max_features=200", "registration.type=irls", "registration.kernel=huber"], catalog)
    assert cfg.stage("features").config.max_features == 200
    assert cfg.stage("features").config.contrast_threshold == 0.02  # kept from the default SIFT section
    reg = cfg.stage("registration")
    assert reg.info.name == "irls" and reg.config.kernel == "huber"


def test_a_change_of_type_keeps_what_applies_to_the_new_plugin(catalog, tmp_path):
    # the defaults' shared ICP settings carry over; their VGICP-only key (method) is the old plugin's and goes
    reg = load_config(None, ["source.type=synthetic", "registration.type=irls"], catalog).stage("registration")
    assert reg.info.name == "irls" and (reg.config.voxel_m, reg.config.pixel_stride, reg.config.max_iterations) == (0.03, 4, 15)
    feat = load_config(None, ["source.type=synthetic", "features.type=orb"], catalog).stage("features")
    assert feat.info.name == "orb" and feat.config.image_scale == 0.5 and not hasattr(feat.config, "contrast_threshold")
    base = _write(tmp_path, "registration:\n  voxel_m: 0.05\n")
    for overrides in (["registration.type=irls"], ["registration.type=gicp"]):
        assert load_config(base, overrides, catalog).stage("registration").config.voxel_m == 0.05
    assert load_config(None, ["registration.voxel_m=0.05", "registration.type=irls"], catalog).stage(
        "registration").config.voxel_m == 0.05
    whole = load_config(None, ["registration.voxel_m=0.05", "registration={type: irls, kernel: huber}"], catalog)
    assert whole.stage("registration").config.voxel_m == 0.05 and whole.stage("registration").config.kernel == "huber"


def test_a_key_the_new_plugin_lacks_is_an_error_naming_it_and_where_it_was_set(catalog, tmp_path):
    base = _write(tmp_path, "registration:\n  type: gicp\n  method: GICP\n")
    with pytest.raises(ConfigError, match=rf"{base}: registration.method does not apply to registration 'irls' "
                                          r"\(set by --set registration.type=irls\)"):
        load_config(base, ["registration.type=irls"], catalog)
    with pytest.raises(ConfigError, match=r"--set registration.kernel=huber: registration.kernel does not apply to "
                                          r"registration 'gicp'"):
        load_config(None, ["registration.type=irls", "registration.kernel=huber", "registration.type=gicp"], catalog)
    with pytest.raises(ConfigError, match=r"preprocess.0.max_m does not apply"):
        load_config(None, ["preprocess.0.max_m=3.0", "preprocess.0.type=bilateral"], catalog)


def test_unknown_key_names_file_key_and_valid_keys(catalog, tmp_path):
    path = _write(tmp_path, "source: {type: synthetic}\nregistration: {type: irls, kernal: huber}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path, [], catalog)
    msg = str(err.value)
    assert str(path) in msg and "registration.kernal: unknown key" in msg and "kernel" in msg


def test_wrong_value_type(catalog, tmp_path):
    path = _write(tmp_path, "source: {type: synthetic}\nfeatures: {max_features: lots}\n")
    with pytest.raises(ConfigError, match=r"features.max_features: .*integer.*'lots'"):
        load_config(path, [], catalog)


def test_unknown_plugin_suggests_closest(catalog):
    with pytest.raises(ConfigError, match=r"registration.type: unknown registration plugin 'gicpp'; did you mean 'gicp'"):
        load_config(None, ["source.type=synthetic", "registration.type=gicpp"], catalog)


def test_unknown_section_and_bad_override(catalog, tmp_path):
    path = _write(tmp_path, "sauce: {type: tum}\n")
    with pytest.raises(ConfigError, match="unknown section 'sauce'; did you mean 'source'"):
        load_config(path, [], catalog)
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(None, ["registration.max_iterations"], catalog)


def test_invalid_yaml_names_line(catalog, tmp_path):
    path = _write(tmp_path, "source:\n  type: [tum\n")
    with pytest.raises(ConfigError, match=r"line \d+: not valid YAML"):
        load_config(path, [], catalog)


def test_pipeline_settings_validated(catalog):
    with pytest.raises(ConfigError, match="pipeline.min_fitness"):
        load_config(None, ["source.type=synthetic", "pipeline.min_fitness=2"], catalog)


def test_stages_can_be_switched_off(catalog):
    cfg = load_config(None, ["source.type=synthetic", "features=null"], catalog)
    assert cfg.stage("features") is None
    with pytest.raises(ConfigError, match="nothing would estimate motion"):
        load_config(None, ["source.type=synthetic", "features=null", "registration=null"], catalog)


def test_every_shipped_config_validates(catalog):
    configs = sorted((Path(__file__).parents[1] / "configs").glob("*.yaml"))
    assert configs, "configs/ has no YAML files"
    for path in configs:
        cfg = load_config(path, ["source.type=synthetic"], catalog)
        assert yaml.safe_load(yaml.safe_dump(cfg.to_dict()))


def test_a_misspelt_key_gets_the_nearest_one(tmp_path, capsys):
    from slamkit.cli import main

    for key, nearest in (("mapping.loop_min_inlier=30", "loop_min_inliers"),
                         ("features.max_feature=500", "max_features"),
                         ("pipeline.min_inlier=5", "min_inliers")):
        assert main(["run", "--set", key, "-q", "-o", str(tmp_path / "r")]) == 2
        assert f"unknown key; did you mean {nearest!r}?" in capsys.readouterr().err
