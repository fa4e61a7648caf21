"""Every third-party import of the package is declared in pyproject.toml (read with ``ast``)."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]


def _imported_top_level(folder: Path) -> dict[str, str]:
    """Top-level module name -> one file that imports it, over every ``.py`` file under ``folder``."""
    found: dict[str, str] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], path.relative_to(folder).as_posix())
    return found


def _declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        requirements += extra
    return {_normalise(re.split(r"[<>=!~\[ ;]", r, maxsplit=1)[0]) for r in requirements}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def undeclared(folder: Path) -> dict[str, tuple[list[str], str]]:
    """The third-party modules imported under ``folder`` that no declared requirement provides."""
    providers = importlib.metadata.packages_distributions()
    declared = _declared()
    missing = {}
    for module, where in _imported_top_level(folder).items():
        if module in sys.stdlib_module_names or module in ("torchrl_actor_attn", "__future__"):
            continue
        dists = {_normalise(d) for d in providers.get(module, [module])}
        if not dists & declared:
            missing[module] = (sorted(dists), where)
    return missing


def test_every_third_party_import_of_the_package_is_declared():
    missing = undeclared(ROOT / "torchrl_actor_attn")
    assert not missing, f"imported but not declared in pyproject.toml (module: (distributions, first file)): {missing}"


def test_the_check_finds_an_undeclared_import(tmp_path):
    (tmp_path / "m.py").write_text("import numpy, json\nfrom yaml_nowhere.sub import x\nfrom . import y\n")
    assert list(undeclared(tmp_path)) == ["yaml_nowhere"]
