"""Atomic writes: all or nothing, and the file mode a plain open() would give."""

import os

import numpy as np
import pytest

from libeamsnet.io import atomic_path, load_npz, save_npz, torch_save, write_json


def test_atomic_outputs_get_the_umask_mode_not_mkstemps_0600(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "m.json", {"a": 1})
        save_npz(tmp_path / "w.npz", x=np.zeros(3))
    finally:
        os.umask(old)
    for name in ("m.json", "w.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644, name


def test_a_failed_write_leaves_neither_a_partial_file_nor_a_temp_file(tmp_path):
    target = tmp_path / "out.npz"
    save_npz(target, x=np.arange(3.0))
    with pytest.raises(RuntimeError):
        with atomic_path(target, suffix=".npz") as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed")
    assert [p.name for p in tmp_path.iterdir()] == ["out.npz"]
    np.testing.assert_array_equal(load_npz(target, {"x": 1})["x"], np.arange(3.0))


def test_torch_save_bytes_depend_on_the_object_only(tmp_path):
    """torch.save given a path names the archive after the (random) temp file: equal models must not
    give different files (the registry's bundle digest compares bytes)."""
    import torch

    obj = {"w": torch.arange(6.0).reshape(2, 3), "name": "x"}
    torch_save(obj, tmp_path / "a.pt")
    torch_save(obj, tmp_path / "other-name.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "other-name.pt").read_bytes()
    assert torch.equal(torch.load(tmp_path / "a.pt", weights_only=True)["w"], obj["w"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "other-name.pt"]  # no temp file left


def test_time_order_error_names_the_file_line_with_blank_lines(tmp_path):
    from libeamsnet.errors import DataError
    from libeamsnet.io import read_csv_columns

    p = tmp_path / "dvl.csv"
    p.write_text("Time [s],DVL X [m/s]\n0,1\n\n1,1\n0.5,1\n")  # line 3 blank: the bad time is on line 5
    with pytest.raises(DataError, match=r"line 5: time 0.5 s does not increase") as e:
        read_csv_columns(p, ("Time [s]", "DVL X [m/s]"), increasing="Time [s]")
    assert e.value.field == "Time [s]"


def test_an_output_under_a_file_is_a_clear_error(tmp_path):
    """A file where the output folder should be: a DataError naming that file, nothing written."""
    from libeamsnet.errors import DataError
    from libeamsnet.io import make_dir, write_json

    (tmp_path / "afile").write_text("x")
    with pytest.raises(DataError, match=r"afile: folder: is a file, so the output folder .*afile/sub cannot be made"):
        write_json(tmp_path / "afile" / "sub" / "x.json", {"a": 1})
    with pytest.raises(DataError, match=r"afile: folder: is a file"):
        make_dir(tmp_path / "afile")
    assert (tmp_path / "afile").read_text() == "x" and make_dir(tmp_path / "new" / "dir").is_dir()
