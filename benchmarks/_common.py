"""Shared benchmark helpers: interleaved timing, FLOP counting, matmul-peak measurement, machine info.

Timing protocol (the machines are small and shared): contenders are *interleaved* (every repetition
runs each contender once, in an order that alternates), every call is timed twice — wall clock
(``perf_counter``) and CPU time of this process (``process_time``, which does not count time the
scheduler gives to other processes) — and results are medians over repetitions. Ratios are always
between numbers measured in the same run.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

ROOT = Path(__file__).resolve().parents[1]


def command_line(script: str | None = None, argv: list[str] | None = None) -> str:
    """How a benchmark was run, as a command for the repository root: ``python benchmarks/X.py ARGS``.

    Recorded commands are committed with the results, so neither the interpreter's path nor
    absolute paths inside the repository go in (see ``torchrl_actor_attn._paths.portable_arg``).
    ``script`` defaults to ``sys.argv[0]`` and ``argv`` to ``sys.argv[1:]``.
    """
    from torchrl_actor_attn._paths import portable_arg

    script = str(Path(sys.argv[0] if script is None else script).resolve())
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["python", portable_arg(script, ROOT), *(portable_arg(a, ROOT) for a in args)])


def machine_info(threads: int, script: str | None = None, argv: list[str] | None = None) -> dict:
    import tensordict
    import torchrl

    return {
        "command": command_line(script, argv),
        "threads": threads,
        "platform": platform.platform(),
        "processor": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "load_average_at_start": list(os.getloadavg()),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# -- timing --------------------------------------------------------------------------------------


def time_interleaved(contenders: dict[str, Callable[[], object]], reps: int, warmup: int = 2) -> dict[str, dict]:
    """Run every contender ``warmup`` times, then ``reps`` rounds of one call each (order alternating).

    Returns per contender ``{"cpu_s": [...], "wall_s": [...]}`` plus their medians / minima.
    """
    names = list(contenders)
    for _ in range(warmup):
        for name in names:
            contenders[name]()
    samples = {name: {"cpu_s": [], "wall_s": []} for name in names}
    for r in range(reps):
        order = names if r % 2 == 0 else names[::-1]
        for name in order:
            fn = contenders[name]
            c0, w0 = time.process_time(), time.perf_counter()
            fn()
            w1, c1 = time.perf_counter(), time.process_time()
            samples[name]["cpu_s"].append(c1 - c0)
            samples[name]["wall_s"].append(w1 - w0)
    return {name: summarize(s) for name, s in samples.items()}


def summarize(s: dict[str, list[float]]) -> dict:
    out = {}
    for key in ("cpu_s", "wall_s"):
        xs = sorted(s[key])
        out[f"{key}_median"] = statistics.median(xs)
        out[f"{key}_min"] = xs[0]
        out[f"{key}_q25"] = xs[len(xs) // 4]
        out[f"{key}_q75"] = xs[(3 * len(xs)) // 4]
    out["reps"] = len(s["cpu_s"])
    return out


# -- FLOPs -----------------------------------------------------------------------------------------


class _NoModuleTracker:
    """FlopCounterMode's per-module tracker trips over TensorDict modules (``bool(td)``); count globally."""

    parents = {"Global"}

    def __enter__(self):
        return self

    def __exit__(self, *args):
        return None


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of ``fn`` (forward and backward kernels) counted by ``FlopCounterMode``.

    ``FlopCounterMode`` counts matrix products (mm, bmm, addmm, baddbmm, convolutions, attention
    kernels); elementwise ops are not counted.
    """
    counter = FlopCounterMode(display=False)
    counter.mod_tracker = _NoModuleTracker()
    with counter:
        fn()
    return int(counter.get_total_flops())


_MATMULS = {
    torch.ops.aten.mm.default: "mm",
    torch.ops.aten.addmm.default: "addmm",
    torch.ops.aten.bmm.default: "bmm",
    torch.ops.aten.baddbmm.default: "baddbmm",
}


class MatmulRecorder(TorchDispatchMode):
    """Records the shapes of every matrix product run inside it: ``Counter[(op, a_shape, b_shape)]``."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: Counter = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = _MATMULS.get(func)
        if name is not None:
            a, b = (args[1], args[2]) if name in ("addmm", "baddbmm") else (args[0], args[1])
            self.calls[(name, tuple(a.shape), tuple(b.shape))] += 1
        return func(*args, **(kwargs or {}))


def matmul_flops(a_shape: tuple, b_shape: tuple) -> int:
    *batch, m, k = a_shape
    n = b_shape[-1]
    return 2 * m * k * n * (batch[0] if batch else 1)


def matmul_peak(shapes, reps: int = 15, dtype: torch.dtype = torch.float32) -> dict:
    """Time each ``(op, a_shape, b_shape)`` on fresh contiguous ``dtype`` operands (``mm``/``bmm``), interleaved.

    Returns ``{key: {"s": median seconds, "gflops": rate}}``; ``key`` is ``"op a x b"``.
    """
    contenders, meta = {}, {}
    for op, a_shape, b_shape in shapes:
        a, b = torch.randn(a_shape, dtype=dtype), torch.randn(b_shape, dtype=dtype)
        key = f"{op} {list(a_shape)} x {list(b_shape)}"
        contenders[key] = (lambda a=a, b=b: torch.bmm(a, b)) if len(a_shape) == 3 else (lambda a=a, b=b: a @ b)
        meta[key] = matmul_flops(a_shape, b_shape)
    timed = time_interleaved(contenders, reps=reps, warmup=2)
    return {
        key: {"s": timed[key]["cpu_s_median"], "gflops": meta[key] / timed[key]["cpu_s_median"] / 1e9}
        for key in contenders
    }


def write_json(path: Path, data: dict) -> Path:
    from torchrl_actor_attn.checkpoint import atomic_write_text

    return atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def write_result(path: Path, data: dict) -> Path:
    """Write a benchmark's result atomically, its ``machine`` (from :func:`machine_info`) stamped with the
    load average at the end, so that a reader sees whether the machine stayed quiet for the whole run."""
    data["machine"]["load_average_at_end"] = list(os.getloadavg())
    return write_json(path, data)


def fmt_table(rows: list[list], headers: list[str]) -> str:
    cells = [headers] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths))) for r in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
