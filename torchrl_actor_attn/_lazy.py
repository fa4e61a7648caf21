"""Names of a package imported on first use (PEP 562), so that importing the package, and
``actor-attn --help``, does not pay for torch and TorchRL until something needs them."""

from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, exports: dict[str, str]):
    """``(__getattr__, __dir__)`` for ``package``, whose public names live in submodules.

    Args:
        package: the package's ``__name__``.
        exports: public name -> module that defines it, relative to ``package`` (``"maac"``;
            ``".checkpoint"`` for a sibling of the package).

    Example:
        >>> getattr_, dir_ = lazy_exports("torchrl_actor_attn", {"get_variant": "variants"})
        >>> getattr_("get_variant").__name__, "get_variant" in dir_()
        ('get_variant', True)
    """
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module("." + module, package), name)
        namespace[name] = value  # later look-ups skip this hook
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
