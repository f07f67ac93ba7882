"""The ``libeamsnet`` command's face: --version, usage and exit codes, quiet third-party output, the train
stage's table, and the served model's named signature."""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys

import numpy as np
import pytest

from helpers.mlflow_store import tiny_model
from helpers.paths import REPO
from libeamsnet import __version__, cli
from libeamsnet.cli.train import train_table
from libeamsnet.mlops import flavor
from libeamsnet.patterns import get_pattern


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out == f"libeamsnet {__version__}\n"


def test_no_command_prints_the_usage_to_stderr_and_exits_2(capsys):
    assert cli.main([]) == 2
    out = capsys.readouterr()
    assert out.out == "" and out.err.startswith("usage: libeamsnet")
    assert cli.main(["bogus"]) == 2 and "unknown command 'bogus'" in capsys.readouterr().err


def test_help_lists_every_command_and_where_serving_lives(capsys):
    for flag in ("-h", "--help"):
        assert cli.main([flag]) == 0
        text = capsys.readouterr().out
        listed = [ln.split()[0] for ln in text.splitlines() if ln.startswith("  ")]
        assert listed == list(cli.COMMANDS)
        assert "mlflow models serve -m models:/libeamsnet-<pattern>@champion" in text
        assert "--version" in text and "--verbose" in text and "train@" not in text
    for name in cli.COMMANDS:  # each has its module (report: the results tables)
        assert importlib.util.find_spec(f"libeamsnet.cli.{name}") is not None, name


def test_main_and_stage_quiet_third_party_unless_verbose(monkeypatch):
    calls = []
    monkeypatch.setattr(cli, "quiet_third_party", lambda: calls.append("quiet"))
    monkeypatch.setattr(cli, "command_main", lambda name: lambda argv: calls.append((name, list(argv))))
    monkeypatch.delenv(cli.VERBOSE_ENV, raising=False)
    assert cli.main(["train", "--out", "m"]) == 0
    assert cli.main(["--verbose", "evaluate"]) == 0
    assert cli.main(["outage", "--verbose"]) == 0  # after the command too: not passed on
    monkeypatch.setattr(sys, "argv", ["pipelines/window.py", "--out", "w"])
    assert cli.stage("window") == 0
    assert calls == [
        "quiet",
        ("train", ["--out", "m"]),
        ("evaluate", []),
        ("outage", []),
        "quiet",
        ("window", ["--out", "w"]),
    ]
    calls.clear()
    monkeypatch.setenv(cli.VERBOSE_ENV, "1")
    assert cli.main(["train"]) == 0
    monkeypatch.setattr(sys, "argv", ["pipelines/window.py", "--out", "w"])  # main set its own
    assert cli.stage("window") == 0
    assert calls == [("train", []), ("window", ["--out", "w"])]


TRAINER = """
import sys
from libeamsnet import cli
if sys.argv[1] == "quiet":
    cli.quiet_third_party()
import importlib.util
if importlib.util.find_spec("pytorch_lightning"):  # some MLflow/Optuna code imports it: it renames the logger
    import pytorch_lightning
import lightning.pytorch as pl
pl.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False, enable_progress_bar=False)
print("trainer built")
"""


def test_lightnings_start_up_notes_are_silenced():
    procs = {
        mode: subprocess.Popen(
            [sys.executable, "-c", TRAINER, mode], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        for mode in ("quiet", "loud")
    }
    out = {mode: p.communicate(timeout=300)[0] for mode, p in procs.items()}
    assert "GPU available" in out["loud"] and "Tip" in out["loud"]  # what Lightning prints by itself
    assert "trainer built" in out["quiet"]
    assert "GPU available" not in out["quiet"] and "TPU" not in out["quiet"] and "Tip" not in out["quiet"]


def test_train_prints_one_row_per_pattern():
    metrics = {
        "missing-2-4": {"epochs_run": 12, "best_epoch": 9, "best_val_loss": 0.0012345, "early_stopped": 1},
        "missing-1-2-3": {"epochs_run": 30, "best_epoch": 0, "best_val_loss": None, "early_stopped": False},
    }
    for m in metrics.values():
        m["wall_time_s"] = 41.04
    lines = train_table(metrics).splitlines()
    assert [c.strip() for c in lines[0].split("|")] == [
        "pattern",
        "epochs run",
        "best epoch",
        "best val loss",
        "early stopped",
        "wall s",
    ]
    assert set(lines[1]) <= {"-", "|"}
    assert [c.strip() for c in lines[2].split("|")] == ["missing-2-4", "12", "9", "0.00123", "yes", "41.0"]
    assert [c.strip() for c in lines[3].split("|")] == ["missing-1-2-3", "30", "0", "-", "no", "41.0"]
    assert len({len(ln) for ln in lines[:2]}) == 1 and len(lines) == 4

    @dataclasses.dataclass
    class Metrics:  # the record may become a dataclass
        epochs_run: int = 3
        best_epoch: int = 2
        best_val_loss: float = 0.5
        early_stopped: bool = False
        wall_time_s: float = 1.0

    assert train_table({"missing-1-3": Metrics()}).splitlines()[2].split("|")[1].strip() == "3"


def test_cli_source_names_no_foreach_stage():
    text = "".join(p.read_text() for p in (REPO / "src" / "libeamsnet" / "cli").glob("*.py"))
    assert "train@" not in text and "evaluate@" not in text


# ------------------------------------------------------------------- the served model's signature
@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A missing-2-4 model saved as an MLflow model folder and loaded back through pyfunc."""
    import mlflow.pyfunc

    serving = flavor.serving_from_model(tiny_model("missing-2-4"), 20.0)
    path = tmp_path_factory.mktemp("model") / "m"
    flavor.save_model(path, serving=serving)
    return serving, mlflow.pyfunc.load_model(str(path))


def test_the_signature_names_the_imu_and_beam_columns(served):
    serving, pf = served
    names = pf.metadata.get_input_schema().input_names()
    assert names == flavor.input_columns(get_pattern("missing-2-4")) and len(names) == 602
    assert names[0] == "acc_x_0" and names[100] == "acc_y_0" and names[300] == "gyro_x_0"
    assert names[-2:] == ["beam_1", "beam_3"]
    assert pf.metadata.get_output_schema().input_names() == ["beam_2", "beam_4", "vx", "vy", "vz"]


def test_a_wrong_request_gets_one_line_naming_the_problem(served):
    from mlflow.exceptions import MlflowException

    serving, pf = served
    frame = flavor.make_input_example(serving, 3)
    assert pf.predict(frame[frame.columns[::-1]]).shape == (3, 5)  # any order

    cases = {
        "missing 1 of the 602 input columns: beam_3": frame.drop(columns=["beam_3"]),
        "missing 1 of the 602 input columns: beam_1": frame.rename(columns={"beam_1": "beam_9"}),
        "missing 3 of the 602 input columns: acc_x_0, acc_x_1, acc_x_2": frame.drop(
            columns=["acc_x_0", "acc_x_1", "acc_x_2"]
        ),
        "no named input column": frame.to_numpy(),  # unnamed rows
    }
    for expected, data in cases.items():
        with pytest.raises(MlflowException) as e:
            pf.predict(data)
        assert e.value.error_code == "INVALID_PARAMETER_VALUE"
        assert "\n" not in e.value.message and len(e.value.message) < 300, e.value.message
        assert e.value.message.startswith("missing-2-4: ") and expected in e.value.message

    text = frame.astype({"beam_3": object})
    text.loc[0, "beam_3"] = "abc"
    with pytest.raises(MlflowException, match="column beam_3 must hold numbers"):
        flavor.LiBeamsNetPyfunc(serving).predict(text)  # past MLflow's own conversion (the server's JSON parse)
    rows = np.asarray(frame.to_numpy())
    with pytest.raises(MlflowException, match=r"expected \(N, 602\) input values, got shape \(3, 601\)"):
        flavor.LiBeamsNetPyfunc(serving).predict(rows[:, :-1])  # a model logged with the unnamed signature
