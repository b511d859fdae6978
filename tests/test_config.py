import pytest
import yaml

from s2r_cli.config import REPO_CONFIG_DIR, SECTIONS, Config, load_config
from s2r_cli.errors import ConfigError


def test_repo_configs_equal_the_embedded_defaults():
    """configs/*.yaml document the defaults; they must not drift from the code."""
    assert load_config(config_dir=REPO_CONFIG_DIR) == Config()
    assert sorted(p.stem for p in REPO_CONFIG_DIR.glob("*.yaml")) == sorted(SECTIONS)


def test_set_overrides_one_value():
    cfg = load_config(overrides=["executor.max_step_m=0.005", "camera.width=1000"])
    assert cfg.executor.max_step_m == 0.005 and cfg.camera.width == 1000
    assert cfg.executor.kind == "joint"


def test_config_file_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text(
        yaml.safe_dump({"executor": {"kind": "cartesian"}, "lab": {"placement_error_std_m": 0.0}})
    )
    cfg = load_config(f)
    assert cfg.executor.kind == "cartesian" and cfg.lab.placement_error_std_m == 0.0


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["executor.foo=1"], "unknown key 'executor.foo'; valid keys: 'kind', 'max_step_m'"),
        (["nosection.x=1"], "unknown key 'nosection'; valid keys: 'robot', 'executor'"),
        (["executor.max_step_m=-1"], "executor.max_step_m: Input should be greater than 0"),
        (["executor.kind=magic"], "executor.kind"),
        (["executor"], "expected dotted.key=value"),
    ],
)
def test_bad_overrides_name_the_key(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_config(overrides=overrides)


def test_malformed_yaml_names_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("executor: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="missing.yaml: config file not found"):
        load_config(tmp_path / "missing.yaml")
