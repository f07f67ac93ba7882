"""The CLI's error boundary: inputs are never outputs, and the operating system's refusals (read-only,
full, a directory in the way, not a database) are one line naming the path and the option, exit 2."""

from __future__ import annotations

import errno
import hashlib
import os

import pytest

from libeamsnet.cli import main
from libeamsnet.cli.common import expected_failure, option_for, run
from libeamsnet.errors import DataError
from libeamsnet.io import atomic_path, check_writable_output


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize(
    "argv",
    [
        ["predict", "--input", "{rec}", "--out", "{rec}"],  # I18
        ["predict", "--input", "{imu}", "--dvl", "{dvl}", "--out", "{dvl}"],  # I18b
        ["predict", "--input", "{rec}", "--out", "{link}"],  # the same file through a hard link
        ["synthesize", "--raw", "{folder}", "--out", "{folder}"],
        ["window", "--raw", "{folder}", "--beams", "{folder}/beams", "--out", "{parent}"],  # a folder above
    ],
)
def test_an_output_that_is_an_input_is_refused_before_any_work(tmp_path, capsys, argv):
    rec, imu, dvl = tmp_path / "rec.npz", tmp_path / "imu.csv", tmp_path / "dvl.csv"
    folder = tmp_path / "data" / "raw"
    folder.mkdir(parents=True)
    (folder / "train.npz").write_bytes(b"keep me")
    for f in (rec, imu, dvl):
        f.write_bytes(os.urandom(64))
    os.link(rec, tmp_path / "link.npz")
    names = {
        "rec": rec,
        "imu": imu,
        "dvl": dvl,
        "folder": folder,
        "parent": folder.parent,
        "link": tmp_path / "link.npz",
    }
    before = {p: _digest(p) for p in (rec, imu, dvl, folder / "train.npz")}
    assert main([a.format(**names) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "the output would overwrite it" in err and len(err.strip().splitlines()) == 1
    assert {p: _digest(p) for p in before} == before


def test_a_read_only_output_is_one_line_naming_the_option(tmp_path, capsys):
    def write(argv):
        with atomic_path(tmp_path / "ro" / "out.json") as tmp:
            tmp.write_text("{}")
            raise OSError(errno.EROFS, "Read-only file system", str(tmp))  # as the rename would fail

    assert run(write, ["--out", str(tmp_path / "ro")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == f"error: {tmp_path / 'ro' / 'out.json'}: read-only file system (chosen by --out)"
    assert not list((tmp_path / "ro").iterdir())  # no temp file left, nothing half-written


def test_a_full_disk_names_the_output_file(tmp_path, capsys):
    def write(argv):
        with atomic_path(tmp_path / "p.csv") as tmp:
            tmp.write_text("a")
            raise OSError(errno.ENOSPC, "No space left on device")  # a write names no file

    assert run(write, ["--set", f"download.cache_dir={tmp_path}"]) == 2
    assert f"error: {tmp_path / 'p.csv'}: no space left on the device (chosen by download.cache_dir)" in (
        capsys.readouterr().err
    )


def test_a_programming_error_keeps_its_traceback(tmp_path):
    def buggy(argv):
        raise KeyError("a bug")

    with pytest.raises(KeyError):
        run(buggy, [])


def test_debug_shows_the_full_chain_of_an_expected_failure(tmp_path):
    def write(argv):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "x"))

    with pytest.raises(PermissionError):
        run(write, ["--debug"])


def test_not_a_database_is_expected(tmp_path):
    class DatabaseError(Exception):
        pass

    e = DatabaseError("(sqlite3.DatabaseError) file is not a database")
    assert expected_failure(RuntimeError("a bug, not a database problem")) is None
    wrapped = RuntimeError("outer")
    wrapped.__cause__ = e
    assert "the tracking store cannot be used: (sqlite3.DatabaseError) file is not a database" == (
        expected_failure(wrapped)
    )


def test_a_garbage_sqlite_store_is_one_line(tmp_path, capsys):
    """F08: --tracking-uri sqlite:///garbage.db gave two sqlalchemy tracebacks."""
    db = tmp_path / "garbage.db"
    db.write_bytes(os.urandom(5000))
    from libeamsnet.mlops.store import TrackingError, check_reachable

    with pytest.raises(TrackingError, match="is not an SQLite database"):
        check_reachable(f"sqlite:///{db}")


def test_option_for_picks_the_longest_matching_value(tmp_path):
    argv = ["--out", str(tmp_path), "--set", f"download.cache_dir={tmp_path / 'c'}"]
    assert option_for(str(tmp_path / "c" / "f.csv"), argv) == "download.cache_dir"
    assert option_for(str(tmp_path / "x"), argv) == "--out"
    assert option_for("/elsewhere", argv) is None


def test_check_writable_output(tmp_path):
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(DataError, match="is a directory"):  # I34: IsADirectoryError from the rename before
        check_writable_output(tmp_path / "dir.csv", "--out")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DataError, match="is a file"):
        check_writable_output(tmp_path / "file" / "p.csv", "--out")
    assert check_writable_output(tmp_path / "new" / "p.csv", "--out") == tmp_path / "new" / "p.csv"


def test_promote_refuses_a_store_that_does_not_exist(tmp_path, capsys, monkeypatch):
    """R01: promote created a new empty 1 MB store and reported "no versions"."""
    import yaml

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    db = tmp_path / "nowhere" / "mlflow.db"
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"patterns": ["missing-2-4"], "tracking": {"uri": f"sqlite:///{db}"}}))
    out = tmp_path / "promotion.json"
    assert main(["promote", "--params", str(params), "--models", str(tmp_path / "models"), "--out", str(out)]) == 2
    assert "no MLflow store at" in capsys.readouterr().err
    assert not db.exists() and not out.exists()


def test_a_checkpoint_temp_left_by_a_killed_save_is_removed_by_the_next(tmp_path):
    from libeamsnet.models.checkpoint import atomic_checkpoint_io

    (tmp_path / ".last.ckpt.abc123.tmp").write_bytes(b"")  # what a SIGKILL mid-write leaves
    (tmp_path / ".other.ckpt.x.tmp").write_bytes(b"")  # another file's: not this save's business
    atomic_checkpoint_io().save_checkpoint({"state": 1}, tmp_path / "last.ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.ckpt.x.tmp", "last.ckpt"]


@pytest.mark.parametrize(
    "argv",
    [
        ["download", "--out", "{blocked}/raw"],  # D17: before the download, not after it
        ["synthesize", "--out", "{blocked}/beams"],
        ["window", "--summary", "{blocked}/window_summary.json"],
        ["train", "--out", "{blocked}/models"],
        ["evaluate", "--plots", "{blocked}/speed"],
        ["predict", "--input", "{rec}", "--out", "{blocked}/p.csv"],  # I17 (after 7 s of work before)
        ["export", "--pattern", "missing-2-4", "--out", "{blocked}/exp"],  # E02
        ["report", "--headline", "{blocked}/headline.json"],
    ],
)
def test_an_output_that_cannot_be_made_is_refused_before_any_work(tmp_path, capsys, argv, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no params.yaml: a command that got past the check would fail differently
    (tmp_path / "blocked").write_text("a file where a folder is needed")
    (tmp_path / "rec.npz").write_bytes(b"")
    assert main([a.format(blocked="blocked", rec="rec.npz") for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("error: blocked/") and "is a file, so" in err[0], err
    assert err[0].split(": ")[2].startswith("--"), err  # names the option


def test_a_read_only_place_for_an_output_is_refused(tmp_path, capsys, monkeypatch):
    import libeamsnet.io

    monkeypatch.chdir(tmp_path)
    (tmp_path / "ro").mkdir()
    monkeypatch.setattr(libeamsnet.io, "_read_only_fs", lambda folder: folder == tmp_path / "ro")  # as mount -o ro
    assert main(["download", "--out", "ro/raw"]) == 2
    assert "ro/raw: --out:" in capsys.readouterr().err and not (tmp_path / "ro" / "raw").exists()
