import pytest

from libeamsnet.config import flatten, load_section, read_params
from libeamsnet.data.windowing import WindowConfig
from libeamsnet.errors import ConfigError


def write(tmp_path, text):
    p = tmp_path / "params.yaml"
    p.write_text(text)
    return p


def test_section_defaults_and_values(tmp_path):
    p = write(tmp_path, "window:\n  alignment: causal\n")
    cfg = load_section("window", p)
    assert isinstance(cfg, WindowConfig) and cfg.alignment == "causal" and cfg.length == 100
    assert load_section("synthesize", p).noise_std == 0.042  # absent section -> dataclass defaults


def test_override_like_dvc_exp_run_set(tmp_path):
    p = write(tmp_path, "window:\n  alignment: causal\n")
    assert load_section("window", p, ["window.alignment=forward"]).alignment == "forward"
    assert load_section("window", p, ["window.length=50"]).length == 50


@pytest.mark.parametrize(
    "text, field",
    [
        ("window:\n  alignment: sideways\n", "alignment"),
        ("window:\n  lenght: 100\n", "lenght"),
        ("window:\n  length: ten\n", "length"),
        ("windw:\n  length: 10\n", "windw"),
    ],
)
def test_bad_values_name_file_section_and_field(tmp_path, text, field):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_section("window", p)
    assert str(p) in str(e.value) and field in str(e.value)


def test_missing_or_invalid_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        read_params(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_params(write(tmp_path, "a: [1,\n"))
    with pytest.raises(ConfigError, match="key=value"):
        load_section("window", write(tmp_path, "{}"), ["window.length"])


def test_flatten():
    assert flatten({"a": {"b": 1, "c": [1, 2]}, "d": "x"}) == {"a.b": 1, "a.c": [1, 2], "d": "x"}
    assert flatten(WindowConfig())["alignment"] == "forward"


def test_small_float_as_dvc_writes_it(tmp_path):
    # `dvc exp run -S synthesize.bias=0.00001` writes `bias: 1e-05`, which PyYAML reads as a string
    p = write(tmp_path, "synthesize:\n  bias: 1e-05\n  noise_std: 4.2E-2\n")
    cfg = load_section("synthesize", p)
    assert cfg.bias == 1e-05 and cfg.noise_std == 0.042
    with pytest.raises(ConfigError, match="expected a number"):
        load_section("synthesize", write(tmp_path, "synthesize:\n  bias: small\n"))


@pytest.mark.parametrize("value", [".nan", ".inf", "-.inf", "1e300"])
def test_non_finite_or_absurd_error_model_is_refused(tmp_path, value):
    p = tmp_path / "params.yaml"
    p.write_text("synthesize:\n  bias: 0.0\n")
    with pytest.raises(ConfigError) as e:
        load_section("synthesize", p, [f"synthesize.bias={value}"])
    assert e.value.field == "bias" and "synthesize" in str(e.value)


def test_override_below_a_value_is_a_clear_error(tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text("synthesize:\n  seed: 1\n")
    with pytest.raises(ConfigError, match=r"synthesize.seed: is a value \(1\), not a section"):
        read_params(p, ["synthesize.seed.x=1"])


@pytest.mark.parametrize("patterns", ["null", "[]", "missing-2-4", "[missing-2-4, missing-2-4]", "[missing-9]"])
def test_bad_pattern_lists_fail_in_every_stage_that_reads_them(tmp_path, patterns, capsys):
    from libeamsnet.cli import command_main
    from libeamsnet.cli.common import run

    p = tmp_path / "params.yaml"
    p.write_text(f"patterns: {patterns}\ntracking:\n  enabled: false\n")
    for command in ("train", "evaluate", "promote"):
        assert run(command_main(command), ["--params", str(p)]) == 2, command
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "pattern" in err, (command, err)


def test_errors_that_quote_a_value_hide_its_password(tmp_path):
    p = write(tmp_path, "tracking:\n  enabled: true\n")
    with pytest.raises(ConfigError) as e:  # the section itself set to a URI (".uri" forgotten)
        load_section("tracking", p, ["tracking=postgresql://u:PLANTED@h/db"])
    assert "PLANTED" not in str(e.value) and "u:***@h/db" in str(e.value)
    with pytest.raises(ConfigError) as e:
        load_section("tracking", p, ["tracking.enabled.uri=postgresql://u:PLANTED@h/db"])
    assert "PLANTED" not in str(e.value) and "tracking.enabled" in str(e.value)


def test_bad_yaml_and_bad_types_never_show_a_uris_password(tmp_path):
    """A config error quotes the value; a tracking/storage URI's password is masked in every one of them."""
    uri = "postgresql://u:s3cretpw@db.example/mlflow"
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text(f'tracking:\n  uri: "{uri}" x\n')
    empty = write(tmp_path, "{}")
    cases = [
        (bad_yaml, []),  # the YAML parser's snippet of the file
        (empty, [f'tracking.uri="{uri}']),  # an override's unclosed quote
        (empty, [f"tracking.uri=[{uri}]"]),  # a list where a string belongs
        (empty, [f"optuna.storage={uri}: 1"]),  # a mapping where a string belongs
    ]
    for params, overrides in cases:
        section = "optuna" if any("optuna" in o for o in overrides) else "tracking"
        with pytest.raises(ConfigError) as e:
            load_section(section, params, overrides)
        text = str(e.value)
        assert "s3cretpw" not in text and "u:***@db.example" in text, text
        assert "\n" not in text  # one line, as the CLI prints it
    with pytest.raises(ConfigError, match=r"override: window.length: the value is not valid YAML"):
        load_section("window", write(tmp_path, "{}"), ["window.length=[1,"])


@pytest.mark.parametrize("section", ["synthesize", "simulator", "outage", "history", "train", "optuna"])
def test_a_negative_seed_is_a_config_error(tmp_path, section):
    """numpy's generators refuse negative seeds deep inside a stage; the config says so first."""
    key = "sampler_seed" if section == "optuna" else "seed"
    with pytest.raises(ConfigError, match=rf"\[{section}\]: {key}: must be a non-negative integer, got -1"):
        load_section(section, write(tmp_path, "{}"), [f"{section}.{key}=-1"])
    assert getattr(load_section(section, write(tmp_path, "{}"), [f"{section}.{key}=0"]), key) == 0


def test_config_section_reports_a_nested_key_as_params_yaml_spells_it():
    from libeamsnet.data.sources import DownloadConfig
    from libeamsnet.errors import config_section

    with pytest.raises(ConfigError) as e, config_section("download", "akit"):
        raise ConfigError("inner", "train", "expected a list of runs")
    assert (e.value.where, e.value.field) == ("download", "akit.train")
    with pytest.raises(ConfigError) as e, config_section(prefix="akit"):
        raise ConfigError("inner", "train", "x")
    assert (e.value.where, e.value.field) == ("inner", "akit.train")  # None keeps the place
    cfg = DownloadConfig()
    cfg.retries = -1
    with pytest.raises(ConfigError, match=r"^download: retries: must be >= 0"):
        from libeamsnet.data.sources import load_source

        load_source(cfg)
