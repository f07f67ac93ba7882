"""Atomic file output: write to a temp file in the target folder, then rename.

A crash or a validation error therefore never leaves a half-written output behind, and DVC never
caches a truncated file.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from . import errors


def _umask() -> int:
    mask = os.umask(0o022)  # the only portable way to read it is to set it
    os.umask(mask)
    return mask


def make_dir(path: str | os.PathLike) -> Path:
    """``mkdir -p``, with a clear error where a file is in the way (a traceback before)."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), path)
        raise errors.DataError(
            blocker, "folder", f"is a file, so the output folder {path} cannot be made there"
        ) from None
    return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path next to ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    make_dir(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes the file 0600; the output gets the mode a plain open() would give (umask).
        os.chmod(tmp, 0o666 & ~_umask())
        if path.is_dir():  # os.replace would say IsADirectoryError about the temp file
            raise IsADirectoryError(errno.EISDIR, "is a directory", str(path))
        os.replace(tmp, path)
    except OSError as e:
        if e.filename is None or Path(e.filename) == tmp:  # a full disk names no file: name the output
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    finally:
        if tmp.exists():
            tmp.unlink()


def check_writable_output(path: str | os.PathLike, option: str, inputs: dict | None = None) -> Path:
    """Before any work: ``path`` (an output file) is none of the ``inputs`` ({option: path}, the same file
    also through a link) and its folder can be written. -> ``path``; DataError naming the option."""
    path = Path(path)
    for name, given in (inputs or {}).items():
        if given is not None and Path(given).exists() and path.exists() and os.path.samefile(path, given):
            raise errors.DataError(path, option, f"is the input of {name}: the output would overwrite it")
        if given is not None and Path(given).absolute() == path.absolute():
            raise errors.DataError(path, option, f"is the input of {name}: the output would overwrite it")
    if path.is_dir():
        raise errors.DataError(path, option, "is a directory: give a file name")
    bad = unwritable_folder(path)
    if bad is not None and bad[1] == "file":
        raise errors.DataError(bad[0], option, f"is a file, so {path} cannot be written")
    if bad is not None:
        raise errors.DataError(bad[0], option, f"cannot be written (read-only or no permission), so {path} cannot")
    return path


def unwritable_folder(path: str | os.PathLike) -> tuple[Path, str] | None:
    """Why nothing can be made at ``path`` (a file or folder to be written): (the nearest existing folder
    above it, ``"file"`` when that is a file or ``"read-only"`` when it cannot be written, also on a
    read-only mount), or None when it can."""
    path = Path(path)
    folder = next((p for p in path.parents if p.exists()), Path("."))
    if not folder.is_dir():
        return folder, "file"
    if not os.access(folder, os.W_OK | os.X_OK) or _read_only_fs(folder):
        return folder, "read-only"
    return None


def _read_only_fs(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``np.savez`` (uncompressed: these are float arrays, loading speed matters), atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    with atomic_path(path, suffix=".npy") as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)


def torch_save(obj, path: str | os.PathLike) -> None:
    """``torch.save`` atomically, with bytes that depend on ``obj`` only: given a path, torch names the
    archive's records after the file, here the temp file's random name, so equal models would differ
    (and a registry that compares file hashes would add a version per save); through an open file it
    uses a fixed name."""
    import torch

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(obj, f)


def write_json(path: str | os.PathLike, obj) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def load_json(path: str | os.PathLike):
    """A JSON file's content; DataError naming the file if it is absent or not JSON."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise errors.DataError(
            path, "file", "does not exist (run the earlier pipeline stage first: dvc repro)"
        ) from None
    except (OSError, ValueError) as e:
        raise errors.DataError(path, "file", f"is not valid JSON ({e})") from None


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def load_npz(path: str | os.PathLike, required: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """Load an ``.npz`` (no pickles) into a dict, checking that each ``required`` key exists with
    the given number of dimensions. Raises DataError naming the file and key."""
    path = Path(path)
    if not path.is_file():
        raise errors.DataError(path, "file", "does not exist (run the earlier pipeline stage first: dvc repro)")
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError, EOFError ...: truncated or not npz
        raise errors.DataError(path, "file", f"cannot be read as .npz ({type(e).__name__}: {e})") from e
    for key, ndim in (required or {}).items():
        if key not in out:
            raise errors.DataError(path, key, f"missing array (file has {sorted(out)})")
        if out[key].ndim != ndim:
            raise errors.DataError(path, key, f"expected {ndim} dimensions, got shape {out[key].shape}")
    return out


# ------------------------------------------------------------------------------- reading files
def sha256_file(path: str | os.PathLike, h=None) -> str:
    """Hex sha256 of a file, streamed; with ``h`` (a hashlib object) the file is added to it instead."""
    import hashlib

    own = h is None
    h = hashlib.sha256() if own else h
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_npy(path: str | os.PathLike, name: str, ndim: int, kind: str = "float") -> np.ndarray:
    """One .npy array, never unpickled; ``kind`` "float" or "numeric"; finite. Raises DataError."""
    path = Path(path)
    if not path.is_file():
        raise errors.DataError(path, name, "file does not exist")
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as e:
        if "allow_pickle" in str(e):  # an object array: loading it would run arbitrary pickled code
            raise errors.DataError(
                path, name, "holds Python objects (object dtype); refusing to unpickle, expected a float array"
            ) from None
        raise errors.DataError(path, name, f"cannot be read as .npy, truncated or corrupt ({e})") from None
    except (OSError, EOFError) as e:
        raise errors.DataError(path, name, f"cannot be read as .npy, truncated or corrupt ({e})") from None
    if not isinstance(arr, np.ndarray):  # np.load returns an NpzFile for a zip archive
        arr.close()
        raise errors.DataError(path, name, "is an .npz archive, expected a single .npy array")
    ok = arr.dtype.kind == "f" if kind == "float" else arr.dtype.kind in "fiu"
    if not ok:
        raise errors.DataError(path, name, f"expected a {kind} dtype, got {arr.dtype}")
    if arr.ndim != ndim:
        raise errors.DataError(path, name, f"expected {ndim} dimensions, got shape {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise errors.DataError(path, name, f"holds NaN/inf (first at index {bad}, value {arr[bad]})")
    return arr


# ----------------------------------------------------------------------------- CSV columns
# The one CSV column reader: named columns of a CSV with a header line, as a float64 array.
# Columns are found by name in any order (extra columns are ignored). A name is compared without case,
# spacing and punctuation; its unit in brackets must agree when the caller gives one (``Time [s]`` does
# not match ``Time [ms]``) and is ignored when the caller gives none (``acc_x`` matches ``ACC X
# [m/s^2]``). Errors name the file, the column and the 1-based line.


def _key(name: str) -> tuple[str, str | None]:
    """'ACC X [m/s^2]' -> ('accx', 'm/s^2'), 'beam_1' -> ('beam1', None)."""
    m = re.search(r"\[(.*?)\]", str(name))
    unit = "".join(m.group(1).split()).lower() if m else None
    base = re.sub(r"[^a-z0-9]", "", re.sub(r"\[.*?\]|\(.*?\)", "", str(name).lower()))
    return base, unit


def _matches(wanted: str, header: str) -> bool:
    (wb, wu), (hb, hu) = _key(wanted), _key(header)
    return wb == hb and (wu is None or wu == hu)


def _first_bad_cell(path: Path, columns: tuple[str, ...], idx: list[int], allow_nan: bool) -> errors.DataError | None:
    """Slow, exact scan (only after the fast parser failed): the first missing/non-numeric/non-finite cell."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        next(reader, None)
        for row in reader:
            if not row:
                continue
            for col, j in zip(columns, idx):
                cell = row[j].strip() if j < len(row) else ""
                if cell == "" and not allow_nan:
                    return errors.DataError(
                        path, col, f"line {reader.line_num}: missing value (the row has {len(row)} fields)"
                    )
                if cell == "":
                    continue
                try:
                    x = float(cell)
                except ValueError:
                    return errors.DataError(path, col, f"line {reader.line_num}: non-numeric value {row[j]!r}")
                if not math.isfinite(x) and not (allow_nan and math.isnan(x)):
                    return errors.DataError(path, col, f"line {reader.line_num}: non-finite value {row[j]!r}")
    return None


def _data_line(path: Path, k: int) -> int:
    """The file line of data row ``k`` (0-based; the header and blank lines, which the parser skips, counted)."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        next(reader, None)
        rows = (reader.line_num for row in reader if row)
        return next((n for i, n in enumerate(rows) if i == k), k + 2)


def _column_indices(path: Path, header: list[str], columns: tuple[str, ...]) -> list[int]:
    idx = []
    for col in columns:
        hits = [j for j, h in enumerate(header) if _matches(col, h)]
        if len(hits) != 1:
            problem = "missing column" if not hits else f"column appears {len(hits)} times"
            raise errors.DataError(
                path,
                col,
                f"{problem} in the header (line 1 is {header}; expected the columns {list(columns)}, in any order)",
            )
        idx.append(hits[0])
    return idx


def _header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8-sig") as f:  # -sig: a BOM must not rename column 1
        return next(csv.reader([f.readline()]), [])


def csv_has_columns(path: str | os.PathLike, columns: tuple[str, ...]) -> bool:
    """Whether the CSV's header names each of ``columns`` exactly once, by the rules of
    ``read_csv_columns`` (case, spaces, ``_`` and units in brackets ignored)."""
    path = Path(path)
    if not path.is_file():
        return False
    header = _header(path)
    return all(sum(_matches(col, h) for h in header) == 1 for col in columns)


def _check_units(path: Path, header: list[str], columns: tuple[str, ...], idx: list[int], units: dict) -> None:
    """A header's unit in brackets, where it has one, must be one the caller reads the column in."""
    for col, j in zip(columns, idx):
        unit = _key(header[j])[1]
        allowed = units.get(col)
        if unit is not None and allowed and unit not in {"".join(u.split()).lower() for u in allowed}:
            raise errors.DataError(
                path,
                header[j],
                f"unit [{unit}], but {col} is read in [{allowed[0]}] (convert the "
                "column, or name it without a unit if it already is in that unit)",
            )


def read_csv_columns(
    path: str | os.PathLike,
    columns: tuple[str, ...],
    allow_nan: bool = False,
    increasing: str | None = None,
    units: dict[str, tuple[str, ...]] | None = None,
) -> np.ndarray:
    """(rows, len(columns)) float64. Empty cells and ``nan`` are NaN, allowed only with ``allow_nan``;
    ``increasing``: a column that must increase strictly (a time stamp); ``units``: column -> the unit
    spellings it may carry in its header (a header without a unit is taken as in the first)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise errors.DataError(path, "file", "does not exist")
    header = _header(path)
    idx = _column_indices(path, header, columns)
    _check_units(path, header, columns, idx, units or {})
    try:  # pandas' C parser: ~0.1 s for 40,000 rows
        frame = pd.read_csv(
            path,
            usecols=idx,
            encoding="utf-8-sig",
            dtype=np.float64,
            keep_default_na=False,
            na_values=["", "nan", "NaN"],
            skip_blank_lines=True,
        )
    except (ValueError, pd.errors.ParserError) as e:
        raise (
            _first_bad_cell(path, columns, idx, allow_nan) or errors.DataError(path, "file", f"cannot be parsed: {e}")
        ) from None
    data = frame[[frame.columns[sorted(idx).index(j)] for j in idx]].to_numpy(dtype=np.float64)
    if len(data) == 0:
        raise errors.DataError(path, "file", "has no data rows")
    bad = ~np.isfinite(data) if not allow_nan else np.isinf(data)
    if bad.any():
        raise _first_bad_cell(path, columns, idx, allow_nan) or errors.DataError(path, "file", "holds NaN/inf")
    if increasing is not None:
        j = columns.index(increasing)
        t = data[:, j]
        step = np.diff(t)
        if np.any(~(step > 0)):
            k = int(np.argmax(~(step > 0))) + 1
            raise errors.DataError(
                path, increasing, f"line {_data_line(path, k)}: time {t[k]} s does not increase (previous {t[k - 1]} s)"
            )
    return data
