"""The package's shape: imports run one way (no cycles, no import against the layer order), modules
and functions stay small. The import graph counts every import, also those inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "libeamsnet"
# core -> physics -> simulator -> data -> models -> nav -> evaluation -> mlops -> hpo -> deploy -> cli
LAYERS = {
    "core": 0,
    "physics": 1,
    "simulator": 2,
    "data": 3,
    "models": 4,
    "nav": 5,
    "evaluation": 6,
    "mlops": 7,
    "hpo": 8,
    "deploy": 9,
    "cli": 10,
}
# the layers above data take recordings, never the simulator that writes them; their geometry (C_nb, the
# DVL mounting) comes from physics.rotations, which the simulator uses too
NO_SIMULATOR = ("models", "nav", "evaluation", "mlops", "hpo", "deploy")
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 80


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else "core"


def resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> list[str]:
    """Absolute libeamsnet modules an ``import`` / ``from ... import`` names."""
    if node.level == 0:
        base = node.module or ""
    else:
        parts = module.split(".") if is_pkg else module.split(".")[:-1]
        parts = parts[: len(parts) - (node.level - 1)]
        base = ".".join(parts + ([node.module] if node.module else []))
    out = [base]
    # `from . import registry` names a module too
    out += [f"{base}.{a.name}" for a in node.names]
    return out


def graph() -> dict[str, set[str]]:
    files = {module_name(p): p for p in SRC.rglob("*.py")}
    edges: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom):
                names = resolve(mod, is_pkg, node)
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for n in names:
                if n in files and n != mod:
                    edges[mod].add(n)
    return edges


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(edges[m]):
            # a package's __init__ importing its own submodules is not a cycle of the design
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(edges):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_no_import_cycle():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_follow_the_layer_order():
    wrong = []
    for mod, targets in graph().items():
        for t in targets:
            if LAYERS[layer(t)] > LAYERS[layer(mod)]:
                wrong.append(f"{mod} ({layer(mod)}) imports {t} ({layer(t)})")
    assert not wrong, "imports against the direction core -> ... -> cli:\n" + "\n".join(sorted(wrong))


def test_the_checker_sees_a_planted_cycle_and_a_wrong_direction():
    edges = {"libeamsnet.a": {"libeamsnet.b"}, "libeamsnet.b": {"libeamsnet.a"}}
    assert find_cycle(edges) == ["libeamsnet.a", "libeamsnet.b", "libeamsnet.a"]
    assert LAYERS[layer("libeamsnet.cli.train")] > LAYERS[layer("libeamsnet.physics.beams")]
    assert layer("libeamsnet.io") == "core" and layer("libeamsnet.data") == "data"


def simulator_imports(edges: dict[str, set[str]]) -> list[str]:
    """Imports of the simulator from the packages in NO_SIMULATOR."""
    return sorted(
        f"{mod} imports {t}"
        for mod, targets in edges.items()
        if layer(mod) in NO_SIMULATOR
        for t in targets
        if layer(t) == "simulator"
    )


def test_no_layer_above_data_imports_the_simulator():
    wrong = simulator_imports(graph())
    assert not wrong, "take rotations and mountings from libeamsnet.physics.rotations:\n" + "\n".join(wrong)


def test_the_simulator_rule_sees_a_planted_import():
    edges = {"libeamsnet.nav.ekf": {"libeamsnet.simulator.motion"}, "libeamsnet.data.sources": {"libeamsnet.simulator"}}
    assert simulator_imports(edges) == ["libeamsnet.nav.ekf imports libeamsnet.simulator.motion"]


def test_every_subpackage_has_a_layer():
    subs = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert subs <= set(LAYERS), f"subpackages without a layer: {sorted(subs - set(LAYERS))}"


def test_modules_and_functions_are_small():
    long_modules, long_functions = [], []
    for path in sorted(SRC.rglob("*.py")):
        text = path.read_text()
        n = len(text.splitlines())
        if n > MAX_MODULE_LINES:
            long_modules.append(f"{path.relative_to(SRC)}: {n} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long_functions.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name}: {length} lines")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines: {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"


@pytest.mark.parametrize(
    "module",
    [
        "libeamsnet.config",
        "libeamsnet.models.config",
        "libeamsnet.hpo.config",
        "libeamsnet.simulator.config",
        "libeamsnet.data.sources",
    ],
)
def test_config_modules_do_not_import_torch(module):
    """Loading params must stay cheap: a config section never imports torch, Lightning or MLflow."""
    import subprocess
    import sys

    code = f"import sys, {module}; print(sorted(m for m in ('torch', 'lightning', 'mlflow') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"{module} imports {out}"


def stage_sources(cli_module: str, edges: dict[str, set[str]]) -> set[str]:
    """The source files (paths from the repository root) a stage's CLI module imports, transitively."""
    seen, todo = set(), [cli_module]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += edges.get(m, ())
            todo += [".".join(m.split(".")[:i]) for i in range(1, len(m.split(".")))]  # its packages' __init__ run too
    out = set()
    for m in seen:
        p = SRC.parent.joinpath(*m.split("."))
        p = p.with_suffix(".py") if p.with_suffix(".py").is_file() else p / "__init__.py"
        out.add(p.relative_to(SRC.parents[1]).as_posix())
    return out


def test_every_stage_depends_on_the_code_it_runs_and_only_on_it():
    """dvc.yaml: each stage lists every source file its CLI module imports (else `dvc repro` keeps stale
    results after a change there), and no source folder holding files it does not import (else it reruns
    for nothing: the train stage once retrained all networks when a history module changed)."""
    import re

    import yaml

    edges = graph()
    stages = yaml.safe_load((SRC.parents[1] / "dvc.yaml").read_text())["stages"]
    for name, st in stages.items():
        cli = re.search(r"pipelines/(\w+)\.py", st["cmd"]).group(1)
        need = stage_sources(f"libeamsnet.cli.{cli}", edges)
        deps = [d.rstrip("/") for d in st.get("deps", []) if d.startswith("src/")]
        covered = lambda f: any(f == d or f.startswith(d + "/") for d in deps)  # noqa: B023
        missing = sorted(f for f in need if not covered(f))
        assert not missing, f"stage {name}: add to its deps {missing}"
        for d in deps:
            inside = (
                {p.relative_to(SRC.parents[1]).as_posix() for p in (SRC.parents[1] / d).rglob("*.py")}
                if (SRC.parents[1] / d).is_dir()
                else {d}
            )
            assert inside <= need, f"stage {name}: dep {d} holds {sorted(inside - need)}, which the stage never imports"
