"""Atomic, code-free checkpoints: write to a temp file and rename; load with ``weights_only=True``.

A run folder holds ``config.json``, ``last.pt`` (everything a resumed run needs but the replay
buffer's rows), ``best.pt`` (weights of the best evaluation) and ``buffer/chunk_NNNNNN.pt``: each
``last.pt`` write first appends the rows stored since the previous one as a new chunk file, and
``last.pt`` records which chunks are valid. A resumed run replays them into a fresh buffer (see
:func:`write_buffer_chunk`, :func:`read_buffer_chunk`). Every file is written atomically
(:func:`atomic_write_bytes`), so a kill leaves the previous ``last.pt`` and the chunks it names.

Why not ``torchrl.checkpoint`` (torchrl 0.14.1: ``Checkpoint``, ``CheckpointRotation``,
``DumpLoadCheckpointAdapter`` for replay buffers, ``GlobalRNGState``)? Read and measured
(``benchmarks/bench_checkpoint.py``, ``results/bench_checkpoint.json``):

- size: a replay buffer is a component saved whole (its ``dumps``: 482 MB at 1M transitions of
  3 agents) on *every* save; a chunk here holds only what changed since the last checkpoint (a
  1,000-episode interval: 25k rows, 12 MB, 0.05 s; last.pt itself 2.3 MB, 0.03 s). Its save of
  the full buffer took 0.27 s against 2.1 s for one fsynced torch.save of it (a shared 2-core
  machine, noisy): fast because it never syncs to disk (next point). Rebuilding a 1M-row buffer
  from 40 chunks on resume took 0.9 s.
- a missing guarantee: ``Checkpoint.save`` never fsyncs (after a power cut the renamed file may
  be empty), and publishing over an existing checkpoint is two renames (old one to a hidden
  backup, new one in place): a kill between them leaves no checkpoint at the path, and a kill
  during a save leaves ``.stage-*`` folders behind.
- its ``CheckpointError`` is a ``RuntimeError`` (ours is a ``ValueError``, which the CLI reports
  as a one-line error), and the env-side state (mpe2's spawn RNGs, the lockstep boundary) needs
  custom code either way.

Integrity: ``last.pt`` records the SHA-256 of every buffer chunk it names and of its own model
state (:func:`state_sha256`); a resume verifies both before using anything. Writing a new
``last.pt`` first keeps the one it replaces as ``prev.pt`` (a hard link, so that some good
checkpoint is on disk at every moment), and the chunks either one names stay; a ``last.pt`` that
fails its checks is moved aside and the run resumes from ``prev.pt`` with a warning.

What is kept: ``weights_only`` loading (a file carrying code is refused), truncated or foreign
files raise :class:`CheckpointError`, and format-1 ``last.pt`` files (before the replay buffer
was saved) still load; resuming one warns that it restarts with an empty buffer, so it continues
but not exactly.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 3
# 1: no replay buffer, no env RNG states (loadable, resumes inexactly); 2: no checksums.
SUPPORTED_FORMATS = (1, 2, 3)
_CHUNK_FORMAT = "torchrl_actor_attn.buffer_chunk.1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: truncated, tampered with, or from another configuration."""


def _file_mode() -> int:
    """The mode ``open()`` would give a new file (``0o666`` less the umask); mkstemp's is ``0o600``."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _file_mode()


def atomic_write_bytes(path: str | os.PathLike, write) -> Path:
    """Call ``write(file_object)`` on a temp file beside ``path``, fsync it, then rename it over ``path``.

    A crash at any point leaves either the old file or the new one, never a partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temp file + rename).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.json"
        >>> _ = atomic_write_text(p, "{}")
        >>> p.read_text()
        '{}'
    """
    return atomic_write_bytes(path, lambda f: f.write(text.encode()))


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Save ``state`` (tensors, state dicts, numbers, strings, lists, dicts) atomically.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "ck.pt"
        >>> _ = save_checkpoint(p, {"config": {"variant": "ac-head"}, "w": torch.ones(2)})
        >>> load_checkpoint(p, expect={"variant": "ac-head"})["w"]
        tensor([1., 1.])
    """
    payload = {"format_version": FORMAT_VERSION, **state}
    return atomic_write_bytes(path, lambda f: torch.save(payload, f))


def load_checkpoint(
    path: str | os.PathLike, expect: dict[str, Any] | None = None, *, map_location: Any = "cpu"
) -> dict[str, Any]:
    """Load a checkpoint without executing code and check it matches ``expect``.

    Args:
        path: the checkpoint file.
        expect: config entries (e.g. ``{"variant": "ac-head", "n_agents": 3}``) that must equal the
            checkpoint's ``config`` entries.
        map_location: where its tensors land (``torch.load``'s ``map_location``). The default,
            host memory, reads a checkpoint written on a GPU on a machine without one; a
            :class:`~torchrl_actor_attn.training.Trainer` then copies the tensors into its device's
            modules (its RNG states must be host tensors anyway).

    Raises:
        CheckpointError: the file is missing or a directory, truncated, not a checkpoint of a
            supported format (the message says which it found), or its config differs from
            ``expect``.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {str(path)!r} is a directory, not a checkpoint file")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises several types for corrupt/unsafe files
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt, truncated or unsafe to load ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''})"
        ) from err
    supported = ", ".join(map(str, SUPPORTED_FORMATS))
    if not isinstance(state, dict) or "config" not in state or "format_version" not in state:
        raise CheckpointError(f"{str(path)!r} is not a torchrl_actor_attn checkpoint (formats {supported})")
    if state["format_version"] not in SUPPORTED_FORMATS:
        raise CheckpointError(
            f"{str(path)!r} is not a torchrl_actor_attn checkpoint this version can read: found format "
            f"{state['format_version']!r}, supported formats {supported}"
        )
    config = state["config"]
    for key, value in (expect or {}).items():
        if config.get(key) != value:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was made with {key}={config.get(key)!r}, expected {key}={value!r}"
            )
    return state


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, read in 1 MiB blocks.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "x"
        >>> _ = p.write_bytes(b"abc")
        >>> file_sha256(p)[:16]
        'ba7816bf8f01cfea'
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def state_sha256(state: Any) -> str:
    """A SHA-256 of nested dicts/lists of tensors and plain values: every tensor's dtype, shape and
    bytes, every key, in a fixed order. Equal states (bit for bit) give equal digests.

    Example:
        >>> a = {"w": torch.ones(2), "step": 3}
        >>> state_sha256(a) == state_sha256({"step": 3, "w": torch.ones(2)}), state_sha256(a) == state_sha256({"w": torch.zeros(2), "step": 3})
        (True, False)
    """
    h = hashlib.sha256()

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=repr):
                h.update(repr(k).encode())
                walk(x[k])
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(b"[")
            for v in x:
                walk(v)
            h.update(b"]")
        else:
            h.update(json.dumps(x, default=repr).encode())

    walk(state)
    return h.hexdigest()


def seal(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` with ``checksums``: the :func:`state_sha256` of what :func:`save_checkpoint` will
    write (the format version included), for :func:`check_seal` on loading."""
    body = {k: v for k, v in state.items() if k not in ("checksums", "format_version")}
    return {**body, "checksums": {"state_sha256": state_sha256({"format_version": FORMAT_VERSION, **body})}}


def check_seal(state: dict[str, Any], path: str | os.PathLike) -> dict[str, Any]:
    """``state`` (as loaded) without its ``checksums``, refusing one whose state is not the one
    sealed; a state without checksums (format 2 and before) passes unchecked.

    Example:
        >>> state = {"format_version": FORMAT_VERSION, **seal({"w": torch.ones(2)})}
        >>> sorted(check_seal(state, "x.pt"))
        ['format_version', 'w']
        >>> state["w"][0] = 2.0
        >>> check_seal(state, "x.pt")
        Traceback (most recent call last):
        ...
        torchrl_actor_attn.checkpoint.CheckpointError: checkpoint 'x.pt' is damaged: its state's SHA-256 is not the one recorded when it was written
    """
    checksums = state.get("checksums")
    body = {k: v for k, v in state.items() if k != "checksums"}
    if checksums is not None and state_sha256(body) != checksums.get("state_sha256"):
        raise CheckpointError(f"checkpoint {str(path)!r} is damaged: its state's SHA-256 is not the one "
                              "recorded when it was written")
    return body


def backup_previous(path: str | os.PathLike, backup: str | os.PathLike) -> Path | None:
    """Make ``backup`` the file now at ``path`` (a hard link, or a copy where links are not
    supported), atomically; ``None`` if there is no file at ``path``."""
    path, backup = Path(path), Path(backup)
    if not path.is_file():
        return None
    tmp = backup.with_name(f".{backup.name}.{os.getpid()}.link.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        import shutil

        shutil.copy2(path, tmp)
    os.replace(tmp, backup)
    return backup


def load_state_dict_checked(module, state: dict[str, Any], path: str | os.PathLike, what: str) -> None:
    """``module.load_state_dict(state)``, refusing a mismatch in one line that names it.

    torch lists every tensor of another shape on its own line; a checkpoint whose config lies
    about its weights (say 4 agents for weights of 3) would give a dozen. This names the
    missing/unexpected keys or the first shape mismatch and how many there are.
    """
    own = module.state_dict()
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} holds no {what} state (got {type(state).__name__})")
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not fit this {what}: {len(missing)} missing key(s)"
            f"{' (e.g. ' + repr(missing[0]) + ')' if missing else ''}, {len(unexpected)} unexpected"
            f"{' (e.g. ' + repr(unexpected[0]) + ')' if unexpected else ''}"
        )
    shapes = [(k, tuple(state[k].shape), tuple(v.shape)) for k, v in own.items()
              if isinstance(v, torch.Tensor) and isinstance(state[k], torch.Tensor) and state[k].shape != v.shape]
    if shapes:
        key, theirs, ours = shapes[0]
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not fit this {what}: {len(shapes)} tensor(s) differ in shape, "
            f"first {key!r}: {list(theirs)} in the checkpoint, {list(ours)} in the model (does its config "
            "match its weights?)"
        )
    try:
        module.load_state_dict(state)
    except (RuntimeError, KeyError, TypeError, ValueError) as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not fit this {what}: {str(err).splitlines()[0]}"
        ) from err


# -- replay-buffer chunks -------------------------------------------------------------------


def write_buffer_chunk(path: str | os.PathLike, start: int, rows) -> Path:
    """Write the rows ``start .. start + len(rows) - 1`` (a flat TensorDict) of a run's buffer atomically.

    Example:
        >>> import tempfile, pathlib
        >>> from tensordict import TensorDict
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "chunk_000000.pt"
        >>> _ = write_buffer_chunk(p, 0, TensorDict({"a": torch.arange(3)}, batch_size=[3]))
        >>> read_buffer_chunk(p, 0, 3)["a"]
        tensor([0, 1, 2])
    """
    # clone: torch.save writes a view's whole storage (a slice of the buffer would save all of it)
    payload = {"format": _CHUNK_FORMAT, "start": int(start), "rows": len(rows), "data": rows.clone().to_dict()}
    return atomic_write_bytes(path, lambda f: torch.save(payload, f))


def check_buffer_chunk(path: str | os.PathLike, sha256: str | None) -> None:
    """Refuse a chunk that is missing or whose bytes are not those ``last.pt`` recorded."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"replay-buffer chunk {str(path)!r} named by last.pt does not exist")
    if sha256 is not None and file_sha256(path) != sha256:
        raise CheckpointError(f"replay-buffer chunk {str(path)!r} is damaged: its SHA-256 is not the one "
                              "the checkpoint recorded")


def read_buffer_chunk(path: str | os.PathLike, start: int, rows: int):
    """Read a chunk written by :func:`write_buffer_chunk`, checking it holds rows ``start`` to
    ``start + rows`` (its bytes are checked against the recorded SHA-256 by :func:`check_buffer_chunk`)."""
    from tensordict import TensorDict

    path = Path(path)
    check_buffer_chunk(path, None)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(
            f"replay-buffer chunk {str(path)!r} is corrupt, truncated or unsafe to load ({type(err).__name__})"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != _CHUNK_FORMAT:
        raise CheckpointError(f"{str(path)!r} is not a replay-buffer chunk ({_CHUNK_FORMAT})")
    if (payload.get("start"), payload.get("rows")) != (start, rows):
        raise CheckpointError(
            f"replay-buffer chunk {str(path)!r} holds rows {payload.get('start')}+{payload.get('rows')}, "
            f"last.pt expects {start}+{rows}"
        )
    return TensorDict(payload["data"], batch_size=[rows])


# -- a run folder's own files ---------------------------------------------------------------

_RUN_FILES = ("config.json", "last.pt", "prev.pt", "best.pt", "summary.json", "command.txt")
_TEMP_NAME = re.compile(
    r"^\.(config\.json|last\.pt|prev\.pt|best\.pt|summary\.json|chunk_\d{6}\.pt|[^/]*\.eval\.json)\..+\.tmp$")


def clean_stale_temporaries(run_dir: str | os.PathLike) -> list[Path]:
    """Remove the temp files a kill during an atomic write left (``.last.pt.<random>.tmp``, ...).

    Only temporaries of the run folder's own files (and of its ``buffer/`` chunks) are removed;
    returns them.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / ".last.pt.abc123.tmp").write_bytes(b"half")
        >>> [p.name for p in clean_stale_temporaries(d)]
        ['.last.pt.abc123.tmp']
    """
    removed = []
    for folder in (Path(run_dir), Path(run_dir) / "buffer"):
        if not folder.is_dir():
            continue
        for p in sorted(folder.iterdir()):
            if p.is_file() and _TEMP_NAME.match(p.name):
                p.unlink()
                removed.append(p)
    return removed


def run_files(run_dir: str | os.PathLike) -> list[Path]:
    """The files and folders of a training run in ``run_dir`` (config, checkpoints, reports, ``tb/``, ``buffer/``)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = [run_dir / n for n in _RUN_FILES if (run_dir / n).exists()]
    found += sorted(run_dir.glob("*.eval.json"))
    found += [run_dir / n for n in ("tb", "buffer") if (run_dir / n).exists()]
    return found


def clear_run_files(run_dir: str | os.PathLike) -> None:
    """Delete a run's own files (see :func:`run_files`) and stale temporaries; other files stay."""
    import shutil

    clean_stale_temporaries(run_dir)
    for p in run_files(run_dir):
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()
