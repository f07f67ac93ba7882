"""docs/architecture.md's package map names every module of src/libeamsnet, and only modules that exist.

The map is the first code block under "## The package": one line per module, its path relative to
src/libeamsnet (``physics/beams.py``) first, then what it does.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ENTRY = re.compile(r"^\s+([\w/]+\.py)\s")  # "  physics/beams.py   DVL beam geometry ..."


def package_map(doc: str) -> list[str]:
    """The module paths the map names, in its order."""
    section = doc.split("\n## The package\n", 1)
    assert len(section) == 2, "docs/architecture.md: no '## The package' section"
    blocks = re.findall(r"```[\w-]*\n(.*?)```", section[1], flags=re.S)
    assert blocks, "docs/architecture.md '## The package': no code block (the package map)"
    return [m.group(1) for line in blocks[0].splitlines() if (m := ENTRY.match(line))]


def package_modules(package: Path) -> set[str]:
    """Every module that needs a line: each .py file but a subpackage's __init__.py (the map may name those)."""
    return {
        p.relative_to(package).as_posix()
        for p in package.rglob("*.py")
        if "__pycache__" not in p.parts and not (p.name == "__init__.py" and p.parent != package)
    }


def map_problems(doc: str, package: Path) -> list[str]:
    named = package_map(doc)
    modules = package_modules(package)
    problems = [f"{m}: a module of src/libeamsnet the package map does not name" for m in sorted(modules - set(named))]
    problems += [f"{m}: named by the package map, no such module" for m in named if not (package / m).is_file()]
    problems += [f"{m}: named twice" for m in sorted({m for m in named if named.count(m) > 1})]
    return problems


def test_the_map_reader_sees_missing_and_extra_modules(tmp_path):
    pkg = tmp_path / "libeamsnet"
    (pkg / "physics").mkdir(parents=True)
    for f in ("__init__.py", "io.py", "physics/__init__.py", "physics/beams.py", "physics/metrics.py"):
        (pkg / f).write_text("")
    doc = "# A\n\n## The package\n\n```text\nsrc/libeamsnet/\n  io.py   files\n  physics/beams.py  geometry\n"
    doc += "  physics/gone.py  removed\n```\n"
    assert package_map(doc) == ["io.py", "physics/beams.py", "physics/gone.py"]
    assert map_problems(doc, pkg) == [
        "__init__.py: a module of src/libeamsnet the package map does not name",
        "physics/metrics.py: a module of src/libeamsnet the package map does not name",
        "physics/gone.py: named by the package map, no such module",
    ]


def test_architecture_md_maps_every_module():
    package = REPO / "src" / "libeamsnet"
    assert len(package_modules(package)) > 80  # the walk finds the package
    problems = map_problems((REPO / "docs" / "architecture.md").read_text(), package)
    assert not problems, "docs/architecture.md, the package map:\n" + "\n".join(problems)
