"""An exclusive lock on a run folder, so that two processes never train the same run.

``RUN_DIR/.lock`` is locked with ``flock`` while a process trains the run, and holds who that is
(pid, host, start time, command line) for the message a second process gets. The operating
system releases an ``flock`` when its holder dies, however it dies, so a lock file left by a
killed process is *stale*: the next process finds it unlocked, takes it over and says so. Within
one process the lock is re-entrant (a sweep worker takes it, then its :class:`Trainer` again).

``flock`` is per host on most network file systems: two hosts sharing a run folder over NFS are
not kept apart by it (the sweep's launchers never start a run twice; do not either).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

LOCK_FILE = ".lock"

# Locks this process holds: resolved folder -> [open lock file, depth] (re-entrant).
_held: dict[Path, list] = {}
_guard = threading.Lock()


class RunLocked(ValueError):
    """Another live process holds the run folder's lock; the message names it."""


def _describe(info: dict[str, Any]) -> str:
    parts = [f"pid {info.get('pid', '?')} on host {info.get('host', '?')}"]
    if info.get("started"):
        parts.append(f"since {info['started']}")
    if info.get("command"):
        parts.append(f"({info['command']})")
    return " ".join(parts)


def _try_lock(f) -> bool:
    """Take ``f``'s exclusive ``flock`` without waiting; ``False`` when another open file holds it."""
    import fcntl

    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def lock_holder(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """What the lock file of ``run_dir`` says about its holder (``None`` without a readable one)."""
    try:
        return json.loads((Path(run_dir) / LOCK_FILE).read_text() or "null")
    except (OSError, ValueError):
        return None


def live_holder(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """Who holds ``run_dir``'s lock now, if a live process does (``{}`` when its file says
    nothing); ``None`` when the folder is free. Takes nothing: the lock is tried and let go at once.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> live_holder(d) is None
        True
        >>> with RunLock(d):  # flock: another open file, in this process too, finds it taken
        ...     live_holder(d)["pid"] == os.getpid()
        True
        >>> live_holder(d) is None
        True
    """
    import fcntl

    path = Path(run_dir) / LOCK_FILE
    try:
        f = open(path)
    except OSError:  # no lock file: never locked
        return None
    with f:
        if not _try_lock(f):
            return lock_holder(run_dir) or {}
        fcntl.flock(f, fcntl.LOCK_UN)
    return None


class RunLock:
    """``with RunLock(run_dir):`` holds ``run_dir/.lock`` exclusively, or raises :class:`RunLocked`.

    Args:
        run_dir: the run folder (created if missing).
        wait: seconds to wait for a live holder to let go before refusing (0: refuse at once).
        command: the command line written into the lock file for the message of a refused process.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> with RunLock(d) as lock:
        ...     lock_holder(d)["pid"] == os.getpid()
        True
        >>> lock_holder(d) is None  # released: the file stays, empty
        True
    """

    def __init__(self, run_dir: str | os.PathLike, *, wait: float = 0.0, command: str | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.wait, self.command = float(wait), command

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    @property
    def _key(self) -> Path:
        return self.run_dir.resolve()

    def acquire(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with _guard:
            if self._key in _held:  # this process holds it already
                _held[self._key][1] += 1
                return
        f = open(self.run_dir / LOCK_FILE, "a+")
        deadline = time.monotonic() + self.wait
        while not _try_lock(f):
            if time.monotonic() >= deadline:
                f.close()
                holder = lock_holder(self.run_dir)
                who = _describe(holder) if holder else "another process"
                raise RunLocked(f"run folder {str(self.run_dir)!r} is in use by {who}; wait for it to finish "
                                f"or stop it (the lock is {str(self.run_dir / LOCK_FILE)!r})")
            time.sleep(min(1.0, max(0.01, deadline - time.monotonic())))
        stale = lock_holder(self.run_dir)
        if stale and stale.get("pid") is not None:  # the holder died without releasing: say what was taken over
            warnings.warn(f"run folder {str(self.run_dir)!r}: took over the stale lock of {_describe(stale)}, "
                          "which no longer holds it (killed?)", RuntimeWarning, stacklevel=3)
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                            "command": self.command or " ".join(["python", *sys.argv])}))
        f.flush()
        with _guard:
            _held[self._key] = [f, 1]

    def release(self) -> None:
        import fcntl

        with _guard:
            entry = _held.get(self._key)
            if entry is None:
                return
            entry[1] -= 1
            if entry[1] > 0:
                return
            del _held[self._key]
        f = entry[0]
        f.seek(0)
        f.truncate()  # an empty file: released cleanly, nothing stale to report
        f.flush()
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()
