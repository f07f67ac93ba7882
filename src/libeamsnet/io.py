"""Atomic file output: write to a temp file in the target folder, then rename.

A crash or a validation error therefore never leaves a half-written output behind, and DVC never
caches a truncated file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np


def _umask() -> int:
    mask = os.umask(0o022)  # the only portable way to read it is to set it
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temp path next to ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes the file 0600; the output gets the mode a plain open() would give (umask).
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``np.savez`` (uncompressed: these are float arrays, loading speed matters), atomically."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    with atomic_path(path, suffix=".npy") as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)


def write_json(path: str | os.PathLike, obj) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def load_npz(path: str | os.PathLike, required: dict[str, int] | None = None) -> dict[str, np.ndarray]:
    """Load an ``.npz`` (no pickles) into a dict, checking that each ``required`` key exists with
    the given number of dimensions. Raises DataError naming the file and key."""
    from .errors import DataError

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file", "does not exist (run the earlier pipeline stage first: dvc repro)")
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError, EOFError ...: truncated or not npz
        raise DataError(path, "file", f"cannot be read as .npz ({type(e).__name__}: {e})") from e
    for key, ndim in (required or {}).items():
        if key not in out:
            raise DataError(path, key, f"missing array (file has {sorted(out)})")
        if out[key].ndim != ndim:
            raise DataError(path, key, f"expected {ndim} dimensions, got shape {out[key].shape}")
    return out
