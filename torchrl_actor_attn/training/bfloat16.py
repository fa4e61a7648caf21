"""bfloat16 arithmetic on CPUs without bfloat16 hardware: matrix products in float32, rounded to bfloat16.

PyTorch's CPU bfloat16 matrix products fall back to a slow reference kernel below AVX512 (measured on
an AVX2-only AMD EPYC: 0.8 against 58.9 GFLOP/s in float32, so that ``precision="bfloat16"`` trained at
0.13x float32's speed). The elementwise bfloat16 kernels are vectorised there; only the products are
slow. :func:`bfloat16_gemms_in_float32` replaces the products and nothing else: a bfloat16 ``mm``,
``bmm``, ``addmm`` or ``baddbmm`` is computed in float32 on its bfloat16 operands and rounded to
bfloat16. That is the arithmetic of the hardware kernels (bfloat16 operands, whose products are exact
in float32, accumulated in float32, the result rounded to bfloat16), so it is the same precision
setting, not an approximation of it: only the order of the float32 accumulation differs, as it does
between CPU generations (0.006% of a 768x128 @ 128x256 product's entries differ by one bfloat16 ulp).
"""

from __future__ import annotations

import contextlib
import threading
import warnings
from collections.abc import Iterator

import torch

_BF16 = torch.bfloat16
_aten = torch.ops.aten


def has_fast_bfloat16(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` runs bfloat16 matrix products in hardware.

    CUDA: :func:`torch.cuda.is_bf16_supported`. CPU: an AVX512 (or newer) kernel capability
    (:func:`torch.backends.cpu.get_cpu_capability`; with AMX where the CPU has it), oneDNN's own
    condition for its bfloat16 kernels. Below that (e.g. AVX2) :class:`~torchrl_actor_attn.training.MAACUpdater`
    computes bfloat16 products with :func:`bfloat16_gemms_in_float32`.

    Example:
        >>> has_fast_bfloat16("cpu") == torch.backends.cpu.get_cpu_capability().startswith(("AVX512", "AMX"))
        True
    """
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and torch.backends.cpu.get_cpu_capability().startswith(("AVX512", "AMX"))


def resolve_precision(precision: str, device: str | torch.device = "cpu") -> str:
    """The arithmetic ``precision`` means on ``device``: ``"auto"`` is ``"bfloat16"`` where the
    device has bfloat16 matrix units (:func:`has_fast_bfloat16`: CUDA with bfloat16, AVX512/AMX
    CPUs), else ``"float32"``; an explicit ``"float32"`` or ``"bfloat16"`` is kept.

    Example:
        >>> resolve_precision("float32"), resolve_precision("auto", "cpu") == ("bfloat16" if has_fast_bfloat16() else "float32")
        ('float32', True)
    """
    if precision != "auto":
        return precision
    return "bfloat16" if has_fast_bfloat16(device) else "float32"


def computes_bfloat16_in_float32(precision: str, device: str | torch.device = "cpu") -> bool:
    """Whether training with ``precision`` on ``device`` computes its bfloat16 products in float32:
    ``precision="bfloat16"`` on a CPU without bfloat16 hardware (see :func:`has_fast_bfloat16`).

    Example:
        >>> computes_bfloat16_in_float32("float32", "cpu")
        False
    """
    device = torch.device(device)
    return precision == "bfloat16" and device.type == "cpu" and not has_fast_bfloat16(device)


def _product(op, shape: tuple[int, ...], *operands: torch.Tensor, **scalars):
    """``op.out`` into a fresh ``shape`` tensor: in float32 on bfloat16 operands (then rounded once),
    else on the operands as they are. The ``out=`` overload is not replaced, so it reaches the
    native kernel (same values, same errors)."""
    like = operands[-2]  # the first matrix: its device, and its dtype where not bfloat16
    if all(t.dtype == _BF16 for t in operands):
        upcast = [t.float() for t in operands]
        return op.out(*upcast, **scalars, out=like.new_empty(shape, dtype=torch.float32)).to(_BF16)
    return op.out(*operands, **scalars, out=like.new_empty(shape))


def _mm(a, b):
    return _product(_aten.mm, (a.shape[0], b.shape[1]), a, b)


def _bmm(a, b):
    return _product(_aten.bmm, (a.shape[0], a.shape[1], b.shape[2]), a, b)


def _addmm(c, a, b, *, beta=1, alpha=1):
    return _product(_aten.addmm, (a.shape[0], b.shape[1]), c, a, b, beta=beta, alpha=alpha)


def _baddbmm(c, a, b, *, beta=1, alpha=1):
    return _product(_aten.baddbmm, (a.shape[0], a.shape[1], b.shape[2]), c, a, b, beta=beta, alpha=alpha)


# Every bfloat16 product of an update (forward and backward) is one of these (tested).
_KERNELS = {"mm": _mm, "bmm": _bmm, "addmm": _addmm, "baddbmm": _baddbmm}

_lock = threading.Lock()
_state = {"depth": 0, "library": None}


@contextlib.contextmanager
def bfloat16_gemms_in_float32() -> Iterator[None]:
    """Compute CPU bfloat16 matrix products in float32 on their operands, rounded to bfloat16.

    While the context is open, ``aten::mm``, ``bmm``, ``addmm`` and ``baddbmm`` on the CPU run
    kernels registered with :class:`torch.library.Library`: bfloat16 operands are multiplied in
    float32 and the result is rounded to bfloat16 (the arithmetic of bfloat16 hardware, see the
    module docstring); other dtypes reach the native kernels. Autograd is above the kernels, so the
    backward pass's products are covered too when ``backward()`` runs inside the context. The
    registration is process-wide (every thread's CPU products go through it while it is open);
    contexts nest, and the native kernels are back when the outermost one exits, also on error.

    Example:
        >>> a, b = torch.randn(4, 8).bfloat16(), torch.randn(8, 3).bfloat16()
        >>> with bfloat16_gemms_in_float32():
        ...     c = a @ b
        >>> c.dtype, torch.equal(c, (a.float() @ b.float()).bfloat16())
        (torch.bfloat16, True)
    """
    with _lock:
        if _state["depth"] == 0:
            library = torch.library.Library("aten", "IMPL")
            with warnings.catch_warnings():  # "Overriding a previously registered kernel": intended
                warnings.simplefilter("ignore", UserWarning)
                for name, kernel in _KERNELS.items():
                    library.impl(name, kernel, "CPU")
            _state["library"] = library
        _state["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["depth"] -= 1
            if _state["depth"] == 0:
                _state["library"]._destroy()
                _state["library"] = None


def bfloat16_gemms_in_float32_active() -> bool:
    """Whether a :func:`bfloat16_gemms_in_float32` context is open (in any thread)."""
    return _state["depth"] > 0
