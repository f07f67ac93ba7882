"""The fuzz suite's harness: run an entry point on a mutated file and check the contract every entry
point keeps whatever the bytes: exit code 0 or 2 with at most a one-line message, never a traceback,
the input unchanged, no temp file left.

Profiles (Hypothesis): ``ci`` (default, a few examples per entry point) and ``long``
(``pytest tests/fuzz --hypothesis-profile=long``: the benchmark run).
"""

from __future__ import annotations

import hashlib
import io
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
from hypothesis import strategies as st


def digest(paths) -> dict[str, str]:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths if Path(p).is_file()}


def temp_files(folder: Path) -> list[Path]:
    return [p for p in Path(folder).rglob("*") if p.name.endswith((".tmp", ".part")) or p.name.startswith(".tmp")]


def run_cli(argv: list[str], inputs: list[Path], folder: Path) -> tuple[int, str]:
    """``libeamsnet <argv>`` in-process; asserts the contract and returns (exit code, stderr). An
    exception escaping ``main`` (a traceback for the user) fails the test as it is."""
    from libeamsnet.cli import main

    before = digest(inputs)
    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's own refusals: usage + one "error:" line, exit 2
            rc = e.code
    text = err.getvalue()
    assert rc in (0, 2), f"exit code {rc}: {text[-2000:]}"
    if rc == 2:
        lines = [x for x in text.strip().splitlines() if x.startswith("error:") or ": error: " in x]
        assert len(lines) == 1, f"expected one error line, got:\n{text[-2000:]}"
        assert "Traceback" not in text
    assert digest(inputs) == before, "an input file was changed"
    assert not temp_files(folder), f"temp files left: {temp_files(folder)}"
    return rc, text


# ---- mutations


def mutate_bytes(data: bytes, draw) -> bytes:
    """Truncation, a flipped byte, a deleted or repeated slice, random bytes, another encoding."""
    kind = draw(st.sampled_from(["truncate", "flip", "delete", "repeat", "random", "utf16", "latin1"]))
    n = len(data)
    if kind == "random":
        return draw(st.binary(max_size=2000))
    if kind == "utf16":
        return data.decode("utf-8", "replace").encode("utf-16")
    if kind == "latin1":
        return data.decode("utf-8", "replace").replace("a", "\xe9").encode("latin-1", "replace")
    if n == 0:
        return data
    i = draw(st.integers(0, n - 1))
    if kind == "truncate":
        return data[:i]
    if kind == "flip":
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :]
    j = draw(st.integers(i, min(n, i + 200)))
    return data[:i] + data[j:] if kind == "delete" else data[:j] + data[i:j] + data[j:]


def mutate_table(rows: list[list[str]], draw) -> list[list[str]]:
    """Dropped, duplicated or shuffled rows and columns, NaN/inf/text cells."""
    rows = [list(r) for r in rows]
    kind = draw(st.sampled_from(["drop_row", "dup_row", "shuffle_rows", "drop_col", "dup_col", "cell", "header"]))
    body = rows[1:]
    if kind == "drop_row" and body:
        del body[draw(st.integers(0, len(body) - 1))]
    elif kind == "dup_row" and body:
        i = draw(st.integers(0, len(body) - 1))
        body.insert(i, list(body[i]))
    elif kind == "shuffle_rows":
        body = draw(st.permutations(body))
    elif kind in ("drop_col", "dup_col"):
        j = draw(st.integers(0, len(rows[0]) - 1))
        for r in [rows[0], *body]:
            if j < len(r):
                r[j : j + 1] = [] if kind == "drop_col" else [r[j], r[j]]
    elif kind == "cell" and body:
        i, j = draw(st.integers(0, len(body) - 1)), draw(st.integers(0, len(rows[0]) - 1))
        if j < len(body[i]):
            body[i][j] = draw(st.sampled_from(["nan", "inf", "-inf", "", "abc", "1e400", "0x10", "1,5"]))
    elif kind == "header":
        j = draw(st.integers(0, len(rows[0]) - 1))
        rows[0][j] = draw(st.sampled_from(["", "time", "acc_x [g]", "beam_9", rows[0][j].upper()]))
    return [rows[0], *body]


def mutate_arrays(arrays: dict[str, np.ndarray], draw) -> dict[str, np.ndarray]:
    """A dropped key, a wrong shape, a wrong dtype, NaN/inf, an empty array."""
    out = dict(arrays)
    key = draw(st.sampled_from(sorted(out)))
    kind = draw(st.sampled_from(["drop", "shape", "dtype", "nan", "inf", "empty", "transpose", "scalar"]))
    a = out[key]
    if kind == "drop":
        del out[key]
    elif kind == "shape":
        out[key] = a.reshape(-1)[: max(1, a.size // 2)]
    elif kind == "dtype":
        out[key] = np.array([str(x) for x in a.reshape(-1)[:50]])
    elif kind in ("nan", "inf") and a.size and a.dtype.kind == "f":
        b = a.copy()
        b.reshape(-1)[draw(st.integers(0, a.size - 1))] = np.nan if kind == "nan" else np.inf
        out[key] = b
    elif kind == "empty":
        out[key] = a[:0]
    elif kind == "transpose":
        out[key] = a.T.copy()
    elif kind == "scalar":
        out[key] = np.array(1.0)
    return out
