"""Torch-free checks of plain Python arguments: ints, positive numbers, seeds, output paths.

Kept apart from :mod:`._validation` (which holds the tensor checks and imports torch) so that the
``actor-attn`` command and :class:`~torchrl_actor_attn.training.TrainConfig` can reject a bad flag
without paying for ``import torch``. Import these from :mod:`._validation`, which re-exports them.
"""

from __future__ import annotations

import math
import numbers
import os
import tempfile
from pathlib import Path

#: Largest seed accepted anywhere: numpy's legacy ``np.random.seed`` (the trainer seeds numpy, torch
#: and python with the same value) takes ``[0, 2**32 - 1]``; mpe2 and torch accept more, but one
#: range for every seed keeps a seed usable in every command.
MAX_SEED = 2**32 - 1
#: Largest episode budget accepted: 10^9 episodes of 25 steps are ~10^4 times the paper's budget and
#: decades of wall-clock at this package's ~10^3 joint steps per second; a larger value is a typo.
MAX_EPISODES = 10**9


class ArgumentTypeError(TypeError, ValueError):
    """An argument of the wrong type. A ``TypeError`` that is also a ``ValueError``, so that code
    written against either of the two exceptions the package used to raise still catches it."""


def check_int(value, name: str, low: int | None = None, high: int | None = None, *, why: str = "") -> int:
    """``value`` as an int, or a clear error: :class:`ArgumentTypeError` if it is not an int (bools
    are not), ``ValueError`` if it lies outside ``[low, high]``. Every argument check of the package
    uses it, so the same mistake gets the same exception and message everywhere:
    ``"<name> must be an int <bounds>[ (<why>)], got <value>"``.

    Example:
        >>> check_int(3, "n_agents", 2, 10)
        3
        >>> check_int(0, "episodes", 1)
        Traceback (most recent call last):
        ...
        ValueError: episodes must be an int >= 1, got 0
        >>> check_int("3", "seed", 0)
        Traceback (most recent call last):
        ...
        torchrl_actor_attn._checks.ArgumentTypeError: seed must be an int >= 0, got '3' (str)
    """
    if low is not None and high is not None:
        bounds = f" in [{low}, {high}]"
    else:
        bounds = f" >= {low}" if low is not None else (f" <= {high}" if high is not None else "")
    expected = f"{name} must be an int{bounds}{f' ({why})' if why else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{expected}, got {value!r} ({type(value).__name__})")
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{expected}, got {value}")
    return value


def check_positive(value, name: str) -> float:
    """``value`` as a float, or a clear error: :class:`ArgumentTypeError` if it is not a real number,
    ``ValueError`` if it is not finite and > 0.

    Example:
        >>> check_positive(0.5, "dt")
        0.5
        >>> check_positive(-1, "dt")
        Traceback (most recent call last):
        ...
        ValueError: dt must be a finite number > 0, got -1
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def check_finite(value, name: str) -> float:
    """``value`` as a float, or a clear error: :class:`ArgumentTypeError` if it is not a real number
    (bools are not), ``ValueError`` if it is NaN or infinite.

    Example:
        >>> check_finite(-0.5, "target_entropy")
        -0.5
        >>> check_finite(float("nan"), "gamma")
        Traceback (most recent call last):
        ...
        ValueError: gamma must be a finite number, got nan
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def check_seed(value, name: str = "seed") -> int:
    """``value`` as a seed in ``[0, MAX_SEED]`` (see :data:`MAX_SEED`), or a clear error.

    Example:
        >>> check_seed(7)
        7
        >>> check_seed(-1, "--seed")
        Traceback (most recent call last):
        ...
        ValueError: --seed must be an int in [0, 4294967295] (numpy's seed range), got -1
    """
    return check_int(value, name, 0, MAX_SEED, why="numpy's seed range")


def _folder_problem(folder: Path) -> tuple[Path, str] | None:
    """Why no file can be made in ``folder`` (existing or to be created): ``(where, why)``, or ``None``.

    Walks up to the nearest existing ancestor: it must be a folder, and a probe file
    (``tempfile.TemporaryFile``: unnamed where the file system allows, always removed) must open in
    it. ``os.access`` is not enough: it says yes to root, also in ``/proc``, where nothing can be made.
    """
    probe = folder
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        return probe, "a file"
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as err:
        return probe, f"not writable: {err.strerror}"
    return None


def check_output_dir(path: str | os.PathLike, name: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` to a folder that can be written (existing or to be made),
    or a ``ValueError`` naming ``name`` and the problem. Nothing is left behind on disk.

    Example:
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> check_output_dir(root / "new" / "run", "--run-dir") == root / "new" / "run"
        True
        >>> _ = (root / "f").write_text("x")
        >>> check_output_dir(root / "f", "--out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: --out '.../f' is a file; expected a folder
        >>> check_output_dir("/proc/run", "--run-dir")
        Traceback (most recent call last):
        ...
        ValueError: --run-dir '/proc/run': cannot create it: '/proc' is not writable: No such file or directory
    """
    path = Path(path)
    problem = _folder_problem(path)
    if problem is not None:
        where, why = problem
        if where == path and why == "a file":
            raise ValueError(f"{name} {str(path)!r} is a file; expected a folder")
        verb = "cannot write into it" if where == path else "cannot create it"
        raise ValueError(f"{name} {str(path)!r}: {verb}: {str(where)!r} is {why}")
    return path


def check_output_file(path: str | os.PathLike, name: str) -> Path:
    """``path`` as a :class:`~pathlib.Path` to a file that can be written (its folder may not exist
    yet), or a ``ValueError`` naming ``name`` and the problem. Nothing is left behind on disk.

    Example:
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> check_output_file(root / "out" / "a.json", "--out").name
        'a.json'
        >>> check_output_file(root, "--out")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: --out '...' is a folder; expected a file path
        >>> check_output_file("/proc/x.json", "--out")
        Traceback (most recent call last):
        ...
        ValueError: --out '/proc/x.json': cannot write it: '/proc' is not writable: No such file or directory
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{name} {str(path)!r} is a folder; expected a file path")
    problem = _folder_problem(path.parent)
    if problem is not None:
        where, why = problem
        raise ValueError(f"{name} {str(path)!r}: cannot write it: {str(where)!r} is {why}")
    return path
