"""A params file is read strictly: what a user did not mean must not run silently on the defaults."""

from __future__ import annotations

import pytest
import yaml

from libeamsnet.cli import main
from libeamsnet.config import load_section, read_params
from libeamsnet.errors import ConfigError


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "is empty"),
        (b"# only a comment\n", "is empty"),
        (b"- a\n- list\n", "expected a mapping of sections, got a list"),
        (b"train:\n  epochs: 1000000\n  epochs: 2\n", r"epochs: appears twice \(lines 2 and 3\)"),
        (b"train:\n  epochs: 2\ntrain:\n  lr: 0.1\n", r"train: appears twice \(lines 1 and 3\)"),
        ("train:\n  epochs: 2\n".encode("utf-16"), "is UTF-16 text"),
        (b"train:\n  recipe: caf\xe9\n", r"is not UTF-8 text \(byte 0xe9 at offset 20\)"),
        (b"\x7fELF\x02\x01\x01\x00\x00", "is a binary file"),
    ],
)
def test_a_params_file_that_is_not_what_the_user_meant_is_refused(tmp_path, content, message):
    path = tmp_path / "params.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=message) as e:
        read_params(path)
    assert str(path) in str(e.value)


def test_the_cli_says_it_in_one_line_with_exit_code_2(tmp_path, capsys):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert main(["train", "--params", str(path), "--windows", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {path}: file: is empty (expected a mapping of sections, like the repository's params.yaml)"]


def test_a_directory_as_params_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        read_params(tmp_path)


def test_set_of_a_mapping_merges_into_the_files_section(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"synthesize": {"noise_std": 0.02, "bias": 0.001}}))
    raw = read_params(path, ["synthesize={noise_std: 0.03}"])
    assert raw["synthesize"] == {"noise_std": 0.03, "bias": 0.001}  # bias kept, not dropped
    cfg = load_section("synthesize", path, ["synthesize={noise_std: 0.03}"])
    assert (cfg.noise_std, cfg.bias) == (0.03, 0.001)


def test_set_of_a_nested_mapping_merges_at_every_level(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"simulator": {"days": {"train": {"seconds": 240, "missions": 2}}}}))
    raw = read_params(path, ["simulator={days: {train: {seconds: 300}}}"])
    assert raw["simulator"]["days"]["train"] == {"seconds": 300, "missions": 2}


def test_set_of_a_scalar_still_replaces(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"patterns": ["missing-1-2", "missing-2-4"]}))
    assert read_params(path, ["patterns=[missing-2-4]"])["patterns"] == ["missing-2-4"]
