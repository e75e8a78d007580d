"""Imports point one way: no import cycle between modules, and no package imports a higher layer.

A static scan (``ast``) of every ``import`` in ``src/bilateral_il``, function-level imports
included, so a lazy import cannot hide a cycle. The layers are drawn in docs/ARCHITECTURE.md;
:data:`LAYERS` is the same table, and a new package must be placed in both.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "src" / "bilateral_il"

#: Layer of each top-level package or module (0 = bottom). A module may import its own
#: package and any lower layer, never a higher one.
LAYERS: dict[str, int] = {
    # 0: vocabulary and small utilities
    "__init__": 0, "errors": 0, "io": 0, "registry": 0, "signals": 0, "task": 0, "kinematics": 0,
    "gl": 0, "progress": 0,
    # 1: pure numpy building blocks
    "control": 1, "devices": 1, "evaluation": 1,
    # 2: simulation, operator, data files, figures, tasks (world, demonstrator, judge)
    "sim": 2, "operator": 2, "datasets": 2, "plots": 2, "tasks": 2,
    # 3-4: models and videos of records (render: sim, datasets), then training
    "policies": 3, "render": 3, "training": 4,
    # 5-7: the loops: autonomous execution, the two-rate runtime, teleoperation and collection
    "execution": 5, "runtime": 6, "teleop": 7,
    # 8: experiment orchestration; 9: the command line
    "experiments": 8, "scaling": 8, "commands": 9, "cli": 9,
}  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """Project modules that ``name`` imports (``from pkg import submodule`` counts as the submodule)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def resolve(target: str) -> None:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)

    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("bilateral_il"):
                    resolve(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            if not source.startswith("bilateral_il"):
                continue
            for alias in node.names:
                if f"{source}.{alias.name}" in modules:
                    resolve(f"{source}.{alias.name}")
                else:
                    resolve(source)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _layer_key(module: str) -> str:
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif child not in index:
                index[child] = low[child] = counter
                counter += 1
                stack.append(child)
                on_stack.add(child)
                work.append((child, iter(sorted(graph[child]))))
            elif child in on_stack:
                low[node] = min(low[node], index[child])
    return out


def test_every_package_has_a_layer():
    keys = {_layer_key(m) for m in _modules()}
    missing = sorted(keys - set(LAYERS))
    assert not missing, f"place these in LAYERS and docs/ARCHITECTURE.md: {missing}"


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_no_upward_imports():
    upward = [
        f"{a} (layer {LAYERS[_layer_key(a)]}) imports {b} (layer {LAYERS[_layer_key(b)]})"
        for a, targets in _graph().items()
        for b in sorted(targets)
        if LAYERS.get(_layer_key(b), 0) > LAYERS.get(_layer_key(a), 0)
    ]
    assert not upward, "imports that point up:\n" + "\n".join(upward)


def test_the_scan_sees_cycles_and_upward_imports(tmp_path):
    """The checks can fail: a made-up graph with a cycle and an upward edge is caught."""
    graph = {"bilateral_il.sim.a": {"bilateral_il.sim.b"}, "bilateral_il.sim.b": {"bilateral_il.sim.a"}}
    assert _cycles(graph) == [["bilateral_il.sim.a", "bilateral_il.sim.b"]]
    modules = {"bilateral_il.control.x": PKG / "control" / "x.py", "bilateral_il.experiments.y": PKG}
    src = "def f():\n    from bilateral_il.experiments import y\n"
    probe = tmp_path / "x.py"
    probe.write_text(src)
    assert _imports("bilateral_il.control.x", probe, modules) == {"bilateral_il.experiments.y"}
    up = {"bilateral_il.control.x": {"bilateral_il.experiments.y"}, "bilateral_il.experiments.y": set()}
    assert [a for a, bs in up.items() for b in bs if LAYERS[_layer_key(b)] > LAYERS[_layer_key(a)]]


def test_architecture_doc_lists_the_layers():
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    table = dict(re.findall(r"^\|\s*(\d+)\s*\|\s*([^|]+)\|", doc, flags=re.M))
    documented = {name.strip("` ").rstrip("/"): int(layer) for layer, names in table.items()
                  for name in names.split(",")}  # fmt: skip
    if not documented:
        pytest.fail("docs/ARCHITECTURE.md has no layer table (| layer | packages |)")
    for key, layer in LAYERS.items():
        name = "bilateral_il" if key == "__init__" else key
        assert documented.get(name) == layer, f"docs/ARCHITECTURE.md: {name} should be in layer {layer}"


def test_the_package_data_ships_every_file_the_code_reads_at_run_time():
    """The C sources (compiled at first use) and the MJCF ride along in a non-editable install."""
    import fnmatch
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    data = setuptools["package-data"]["bilateral_il"]
    needed = [p.relative_to(PKG).as_posix() for ext in ("*.c", "*.h", "*.xml") for p in PKG.rglob(ext)]
    assert needed, "no run-time files found"
    missing = [n for n in needed if not any(fnmatch.fnmatch(n, g) for g in data)]
    assert not missing, f"not in [tool.setuptools.package-data]: {missing}"
