"""Keep freed memory in the process: glibc's allocator settings for the training loop.

An update allocates and frees the same few-MB activations hundreds of times a second (ac-local at
N=6: ``[6, 11, 256, 128]`` tokens, 4 MB in bfloat16). glibc serves blocks that large with ``mmap``
and returns them to the kernel on ``free``, or trims them off the heap top, so every new one is
touched page by page again: in a profile of an ac-local update the leaky ReLU over such a block
took ten times as long as over reused memory. Raising the mmap and trim thresholds keeps freed
blocks in the heap for reuse (``benchmarks/bench_variant_update.py`` against ``--allocator glibc``,
``results/bench_variant_update*.json``). The cost is that the process keeps up to its peak working
set of activations (tens of MB here) instead of handing it back between updates.

It acts only on glibc (Linux); elsewhere it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import sys

# mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
#: Blocks up to this size come from the heap (glibc's own dynamic ceiling is 32 MiB).
MMAP_THRESHOLD = 256 * 2**20
#: Freed memory at the heap top is returned to the kernel only past this much.
TRIM_THRESHOLD = 1024 * 2**20


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's mmap/trim thresholds (once per process); ``True`` if they were set.

    Example:
        >>> keep_freed_memory() in (True, False)
        True
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in (
        (_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD), (_M_TOP_PAD, 64 * 2**20)))
