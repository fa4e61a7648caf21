"""Sphinx configuration of the manual: ``python -m sphinx -W -b html docs docs/_build/html``.

The pages are MyST Markdown; the API reference is autodoc on the installed package (Google-style
docstrings through napoleon). Generated tables in the pages come from ``scripts/readme_tables.py``.
"""

from __future__ import annotations

import sys
import warnings
from importlib import metadata
from pathlib import Path

# torchrl's PettingZoo wrapper says on import that PettingZoo's Atari modules are missing (not used
# here): a UserWarning printed by Python, not a Sphinx warning, so it only clutters the build log.
warnings.filterwarnings("ignore", message="PettingZoo failed to load all modules")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the package from this checkout, installed or not

project = "torchrl_actor_attn"
author = "torchrl_actor_attn contributors"
try:
    release = metadata.version("torchrl-actor-attn")
except metadata.PackageNotFoundError:
    release = "0.1.0"
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

# MyST: `[text](page.md#a-heading)` links (the same anchors GitHub makes) and ```{directive} fences.
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

# autodoc / napoleon: Google-style docstrings, members in source order, signatures without the
# type hints repeated (they are in the signature line).
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"members": True, "show-inheritance": True}

html_theme = "pydata_sphinx_theme"
html_title = "torchrl_actor_attn"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}


# ------------------------------------------------------------------ the top level's public names
# docs/api/toplevel.md lists the names ``import torchrl_actor_attn`` exports, each at the module that
# defines it; the list is made from the package's own export table at build time, so it cannot go
# stale (and an export whose module no longer defines it fails the build).
EXPORTS_MARKER = "<!-- toplevel-exports -->"


def _exports_table() -> str:
    import importlib
    import inspect

    import torchrl_actor_attn

    package = torchrl_actor_attn.__name__
    entries = sorted(torchrl_actor_attn._EXPORTS.items(), key=lambda kv: (kv[1], kv[0]))
    code, data = [], []
    for name, module in entries:
        obj = getattr(importlib.import_module(f"{package}.{module}"), name)
        (code if inspect.isclass(obj) or callable(obj) else data).append(f"{module}.{name}")
    text = ("```{eval-rst}\n.. currentmodule:: " + package + "\n\n.. autosummary::\n\n"
            + "\n".join(f"   {entry}" for entry in code) + "\n```\n")
    if data:  # constants: autosummary would show their type's docstring
        text += "\nAnd the data " + ", ".join(
            f"{{py:data}}`{entry.rpartition('.')[2]} <{package}.{entry}>`" for entry in data) + ".\n"
    return text


def _insert_exports(app, docname, source):
    if EXPORTS_MARKER in source[0]:
        source[0] = source[0].replace(EXPORTS_MARKER, _exports_table())


def setup(app):
    app.connect("source-read", _insert_exports)
