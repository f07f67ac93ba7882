"""An interrupted command exits non-zero and leaves no output that DVC would take as complete."""

import os
import signal
import subprocess
import sys
import time

import pytest

from helpers.data import write_windows
from libeamsnet.cli.common import EXIT_TERMINATED, run


def test_sigterm_in_a_command_exits_143(capsys):
    def main(argv):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler raises before this ends
        raise AssertionError("not reached")

    before = signal.getsignal(signal.SIGTERM)
    assert run(main, []) == EXIT_TERMINATED == 143
    assert "terminated" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is back


def test_lightnings_sigterm_exception_is_not_exit_0():
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    def main(argv):
        raise SIGTERMException  # what Lightning raises after its own SIGTERM handler ran: code None

    assert SIGTERMException().code is None
    assert run(main, []) == 143


def test_help_still_exits_0():
    from libeamsnet.cli import command_main

    with pytest.raises(SystemExit) as e:
        run(command_main("train"), ["--help"])
    assert e.value.code == 0


@pytest.mark.slow
def test_sigterm_during_training_leaves_no_finished_outputs(tmp_path):
    windows = write_windows(tmp_path / "w", n_train=2000, n_val=100)
    params = tmp_path / "params.yaml"
    params.write_text(
        "model:\n  hidden: [32, 16]\ntrain:\n  epochs: 200\n  patience: 0\n  progress_bar: false\n"
        "  compile_optimizer: false\ntracking:\n  enabled: false\n"
    )
    out, metrics = tmp_path / "models", tmp_path / "train.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "libeamsnet.cli",
            "train",
            "--params",
            str(params),
            "--pattern",
            "missing-2-4",
            "--windows",
            str(windows),
            "--out",
            str(out),
            "--metrics",
            str(metrics),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while not (out / "stack" / "last.ckpt").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)  # until the first epoch has been checkpointed: training is under way
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated" in err
    assert not metrics.exists() and not (out / "missing-2-4" / "model.ckpt").exists()
