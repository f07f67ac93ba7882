"""The files ``libeamsnet report`` writes or checks: README blocks between markers, and the comparison.

A README block is the text between ``<!-- report:<name> -->`` and ``<!-- /report:<name> -->`` (each
marker on its own line); everything outside the markers is kept byte for byte.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import DataError

MARKER = re.compile(r"^<!-- (/?)report:([\w.-]+) -->$", re.MULTILINE)


def start_marker(name: str) -> str:
    return f"<!-- report:{name} -->"


def end_marker(name: str) -> str:
    return f"<!-- /report:{name} -->"


def replace_blocks(text: str, blocks: dict[str, str], path: str | Path) -> str:
    """``text`` with every block's content replaced; DataError naming the file and the marker when a
    block's pair is missing, doubled or crossed, or when the text holds a block nobody gave results for."""
    found = [(m.group(1) == "/", m.group(2)) for m in MARKER.finditer(text)]
    unknown = sorted({name for _, name in found} - set(blocks))
    if unknown:
        raise DataError(path, start_marker(unknown[0]), "no results for this block (give its folder, e.g. --akit)")
    for name, body in blocks.items():
        start, end = start_marker(name), end_marker(name)
        if found.count((False, name)) != 1 or found.count((True, name)) != 1:
            raise DataError(path, start, f"expected once, with {end} on a later line (put the pair where it goes)")
        i = text.index(start + "\n") + len(start) + 1 if start + "\n" in text else -1
        j = text.index("\n" + end) + 1 if "\n" + end in text else -1
        if i < 0 or j < i - 1:
            raise DataError(path, start, f"must stand on its own line, before {end}")
        text = text[:i] + body.rstrip("\n") + "\n" + text[j:]
    return text


def stale(path: Path, expected: str) -> bool:
    """True when ``path`` is absent or its text differs from ``expected``."""
    try:
        return path.read_text() != expected
    except FileNotFoundError:
        return True
