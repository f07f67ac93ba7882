import pytest

from libeamsnet.config import flatten, load_section, read_params
from libeamsnet.errors import ConfigError
from libeamsnet.data.windowing import WindowConfig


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


@pytest.mark.parametrize("text, field", [
    ("window:\n  alignment: sideways\n", "alignment"),
    ("window:\n  lenght: 100\n", "lenght"),
    ("window:\n  length: ten\n", "length"),
    ("windw:\n  length: 10\n", "windw"),
])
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
