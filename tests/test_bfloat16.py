"""bfloat16 products in float32 (training/bfloat16.py): the arithmetic of bfloat16 hardware on a CPU without it."""

from __future__ import annotations

import threading

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from torchrl_actor_attn.training.bfloat16 import (
    _KERNELS,
    bfloat16_gemms_in_float32,
    bfloat16_gemms_in_float32_active,
)

BF = torch.bfloat16


def _operands(seed=0):
    g = torch.Generator().manual_seed(seed)

    def r(*shape):
        return torch.randn(*shape, generator=g).to(BF)

    a, b, at, bt, bias = r(24, 16), r(16, 8), r(16, 24), r(8, 16), r(8)
    ba, bb, bbias, x, w = r(3, 24, 16), r(3, 16, 8), r(3, 1, 8), r(5, 3, 16), r(3, 16, 8)
    return [
        ("mm", lambda: a @ b),
        ("mm, transposed operands", lambda: torch.mm(at.t(), bt.t())),
        ("addmm, broadcast bias, beta and alpha", lambda: torch.addmm(bias, a, b, beta=0.5, alpha=2.0)),
        ("bmm", lambda: torch.bmm(ba, bb)),
        ("baddbmm, broadcast bias", lambda: torch.baddbmm(bbias, ba, bb)),
        ("einsum over an agent dim", lambda: torch.einsum("bni,nio->bno", x, w)),
        ("linear", lambda: torch.nn.functional.linear(a, bt, bias)),
    ]


@pytest.mark.parametrize("case", range(7))
def test_products_are_float32_on_the_bfloat16_operands_rounded_once(case):
    name, product = _operands()[case]
    native = product()
    with bfloat16_gemms_in_float32():
        emulated = product()
    # The reference: the same product with every operand upcast (exact), then one rounding.
    reference = _float32_reference(product)
    assert emulated.dtype == BF and emulated.shape == native.shape, name
    assert torch.equal(emulated, reference), name
    # The native bfloat16 kernel differs only by its float32 accumulation order: at most a few entries,
    # by one bfloat16 ulp.
    torch.testing.assert_close(emulated.float(), native.float(), rtol=2 ** -7, atol=1e-2, msg=name)


def _float32_reference(product):
    class Upcast(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func.__name__.split(".")[0] in _KERNELS:
                args = [a.float() if isinstance(a, torch.Tensor) else a for a in args]
                return func(*args, **(kwargs or {})).to(BF)
            return func(*args, **(kwargs or {}))

    with Upcast():
        return product()


def test_other_dtypes_reach_the_native_kernels():
    a, b = torch.randn(6, 5), torch.randn(5, 4)
    with bfloat16_gemms_in_float32():
        same = (a @ b, torch.addmm(torch.randn(4), a, b), torch.bmm(a[None], b[None]))
        integers = torch.mm(torch.arange(6).view(2, 3), torch.arange(6).view(3, 2))
        with pytest.raises(RuntimeError):  # mixed dtypes: the native kernel's own error
            torch.mm(a.to(BF), b)
    assert torch.equal(same[0], a @ b) and same[0].dtype == torch.float32
    assert torch.equal(same[2][0], a @ b)
    assert integers.tolist() == [[10, 13], [28, 40]]


def test_contexts_nest_and_the_native_kernels_are_back_after_the_outermost_also_on_error():
    assert not bfloat16_gemms_in_float32_active()
    with pytest.raises(KeyError):
        with bfloat16_gemms_in_float32():
            with bfloat16_gemms_in_float32():
                assert bfloat16_gemms_in_float32_active()
            assert bfloat16_gemms_in_float32_active()  # the inner exit keeps the outer's kernels
            raise KeyError("inside")
    assert not bfloat16_gemms_in_float32_active()


def test_a_context_opened_in_another_thread_is_counted():
    inside, leave = threading.Event(), threading.Event()

    def hold():
        with bfloat16_gemms_in_float32():
            inside.set()
            leave.wait(10)

    t = threading.Thread(target=hold)
    t.start()
    inside.wait(10)
    with bfloat16_gemms_in_float32():
        pass
    assert bfloat16_gemms_in_float32_active()  # the other thread's context is still open
    leave.set()
    t.join()
    assert not bfloat16_gemms_in_float32_active()
