"""The Python examples of the README, docs/ and the notebooks name code that exists: their libeamsnet
imports run, and every ``module.function(`` they call on an imported libeamsnet module is there."""

import json
import re
import types
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
IMPORT = re.compile(r"^\s*(from libeamsnet[\w.]* import [^#]+|import libeamsnet[\w.]*(?: as \w+)?)")
CALL = re.compile(r"\b([A-Za-z_]\w*)\.([A-Za-z_]\w*)\(")


def python_examples() -> list[tuple[str, str]]:
    """(where, code) of every ```python block of the markdown files and every notebook code cell."""
    out = []
    for md in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for i, block in enumerate(re.findall(r"```python\n(.*?)```", md.read_text(), flags=re.S)):
            out.append((f"{md.name} block {i}", block))
    for nb in sorted((REPO / "notebooks").glob("*.ipynb")):
        for i, cell in enumerate(json.loads(nb.read_text())["cells"]):
            if cell["cell_type"] == "code":
                out.append((f"{nb.name} cell {i}", "".join(cell["source"])))
    return out


def test_the_examples_imports_and_module_calls_exist():
    examples = python_examples()
    assert len(examples) >= 5  # the README/usage/mlflow examples and the notebooks' cells are found
    problems, imported = [], 0
    for where, code in examples:
        ns: dict = {}
        for line in code.splitlines():
            m = IMPORT.match(line)
            if m:
                try:
                    exec(m.group(1).strip(), ns)
                    imported += 1
                except ImportError as e:
                    problems.append(f"{where}: {m.group(1).strip()}: {e}")
        for name, attr in CALL.findall(code):
            mod = ns.get(name)
            if isinstance(mod, types.ModuleType) and mod.__name__.startswith("libeamsnet") and not hasattr(mod, attr):
                problems.append(f"{where}: {name}.{attr} does not exist in {mod.__name__}")
    assert imported >= 10
    assert not problems, "\n".join(problems)
