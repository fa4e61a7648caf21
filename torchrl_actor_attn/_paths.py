"""Paths in recorded commands: repository-relative, never this machine's absolute location."""

from __future__ import annotations

import os
from pathlib import Path


def portable_arg(arg: str, root: str | Path | None = None) -> str:
    """``arg`` with an absolute path inside ``root`` (default: the working directory) made relative.

    Recorded commands end up in committed results; a path under the repository is kept in the
    form that works from its root (``runs/x``), not as this machine's absolute path. Handles
    ``--opt=PATH`` too; anything else (paths outside ``root`` included) is returned unchanged.

    Examples:
        >>> portable_arg("/repo/runs/a/best.pt", root="/repo"), portable_arg("--out=/repo/r.json", root="/repo")
        ('runs/a/best.pt', '--out=r.json')
        >>> portable_arg("/elsewhere/x", root="/repo"), portable_arg("--episodes", root="/repo")
        ('/elsewhere/x', '--episodes')
    """
    prefix, sep, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    if not os.path.isabs(value):
        return arg
    base = os.path.abspath(os.getcwd() if root is None else root)
    path = os.path.abspath(value)
    if os.path.commonpath([base, path]) != base:
        return arg
    return prefix + sep + Path(os.path.relpath(path, base)).as_posix()
