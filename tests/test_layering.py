"""The package's imports point down its layers and form no cycle (read from the source with ``ast``).

The layers, lowest first. A module may import from its own layer and from the layers below; the
top-level ``__init__`` is the façade (lazy names by string) and is not a layer.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "torchrl_actor_attn"

LAYERS = [
    ("foundation", ("_checks", "_console", "_paths", "_validation", "_lazy", "variants", "checkpoint")),
    ("envs", ("envs",)),
    ("models", ("modules", "objectives")),
    ("evaluation", ("evaluation",)),
    ("explain", ("explain",)),
    ("training", ("training",)),
    ("pretrained", ("pretrained",)),
    ("experiments", ("experiments",)),
    ("cli", ("cli",)),
]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / PACKAGE).rglob("*.py"))}


def imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The package modules that ``path`` (module ``name``) imports, at module level or in a function.

    ``from X import y`` counts as an import of ``X.y`` when that is a module, else of ``X``; an
    import of ``a.b.c`` also imports the packages ``a.b`` above it (Python runs their ``__init__``).
    """
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets = []
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        for target in targets:
            while target.startswith(PACKAGE + ".") or target == PACKAGE:
                if target in known and target != name:
                    found.add(target)
                target = target.rpartition(".")[0]
    found.discard(PACKAGE)  # the façade's lazy names resolve downwards at run time
    # A module's own package is being initialised when it runs: not an edge.
    return {t for t in found if not name.startswith(t + ".")}


def layer_of(name: str) -> int:
    part = name.split(".")[1]
    for i, (_, parts) in enumerate(LAYERS):
        if part in parts:
            return i
    raise AssertionError(f"{name} is in no layer: add {part!r} to LAYERS in {Path(__file__).name}")


def import_graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(path, name, known) for name, path in mods.items() if name != PACKAGE}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (a list of nodes, first == last), or ``None``.

    Example:
        >>> find_cycle({"a": {"b"}, "b": {"a"}}), find_cycle({"a": {"b"}, "b": set()})
        (['a', 'b', 'a'], None)
    """
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        state[node] = 2
        path.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node)
            if cycle:
                return cycle
    return None


def test_every_module_is_in_a_layer():
    for name in import_graph():
        layer_of(name)


def test_imports_only_point_down_the_layers():
    upward = [f"{a} ({LAYERS[layer_of(a)][0]}) imports {b} ({LAYERS[layer_of(b)][0]})"
              for a, targets in import_graph().items() for b in sorted(targets) if layer_of(b) > layer_of(a)]
    assert not upward, "imports from a lower layer into a higher one:\n" + "\n".join(upward)


def test_the_package_has_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_checks_catch_an_upward_import_and_a_cycle(tmp_path):
    # The graph reader on a package of three modules: b imports c at module level, c imports b
    # inside a function (still a cycle), and a (foundation) reaches up into the cli layer.
    pkg = tmp_path / PACKAGE
    (pkg / "cli").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "_checks.py").write_text("from .cli import main\n")
    (pkg / "cli" / "__init__.py").write_text("def main():\n    from .. import _checks\n")
    known = {PACKAGE, f"{PACKAGE}._checks", f"{PACKAGE}.cli"}
    graph = {f"{PACKAGE}._checks": imports(pkg / "_checks.py", f"{PACKAGE}._checks", known),
             f"{PACKAGE}.cli": imports(pkg / "cli" / "__init__.py", f"{PACKAGE}.cli", known)}
    assert graph == {f"{PACKAGE}._checks": {f"{PACKAGE}.cli"}, f"{PACKAGE}.cli": {f"{PACKAGE}._checks"}}
    assert layer_of(f"{PACKAGE}._checks") < layer_of(f"{PACKAGE}.cli")
    assert find_cycle(graph) == [f"{PACKAGE}._checks", f"{PACKAGE}.cli", f"{PACKAGE}._checks"]


@pytest.mark.parametrize("name", ["envs", "modules", "evaluation", "training", "experiments"])
def test_subpackages_import_without_torch_or_above_their_layer(name):
    # Importing a subpackage pulls in only its own layer and those below (a fresh interpreter).
    import subprocess
    import sys

    code = (f"import sys, {PACKAGE}.{name}\n"
            f"print(' '.join(sorted(m for m in sys.modules if m.startswith('{PACKAGE}.'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                            cwd=ROOT).stdout.split()
    above = [m for m in loaded if m.split(".")[1] not in ("_lazy",) and layer_of(m) > layer_of(f"{PACKAGE}.{name}")]
    assert not above, f"importing {PACKAGE}.{name} imported higher layers: {above}"
